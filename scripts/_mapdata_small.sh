# Sourced by scripts/train_shipped.sh and scripts/mapnav_ablations.sh: the shipped checkpoint's
# MAP-Data (four `uniwam-sim mapdata` runs, multi-room and single-room procedural scenes, seeds
# 1000-4000, disjoint from the map-nav evaluation split), exported to npz at the small preset's
# canvas with a rest at the MAP after each episode. Needs WORK, OUT and PY; writes $WORK/md_*,
# $WORK/npz/md_* (and $WORK/npz/.done once complete) and $OUT/data_summary.json. Knobs: SCENES, EPT, WORKERS, GEN_S, STOP_TAIL.
SCENES=${SCENES:-}          # scenes per generator run (default: 14, 14, 20, 20 as shipped)
EPT=${EPT:-4}               # episodes per target (3 targets per scene)
WORKERS=${WORKERS:-4}       # per generator run (four runs side by side)
GEN_S=${GEN_S:-190}         # generation wall-clock cap (finished episodes are kept, resumable)
t_gen0=$(date +%s)
# name:seed:scenes:extra flags -- multi-room and single-room procedural scenes, two seeds each
for spec in "multi:1000:14:" "single:2000:14:--rooms 1" "multi2:3000:20:" "single2:4000:20:--rooms 1"; do
  IFS=: read name seed sc extra <<< "$spec"
  timeout -s INT "$GEN_S" $PY -m uniwam_sim.cli mapdata --scenes "${SCENES:-$sc}" --targets-per-scene 3 \
    --episodes-per-target "$EPT" --seed "$seed" --workers "$WORKERS" $extra --out "$WORK/md_$name" --quiet \
    > "$WORK/gen_$name.log" 2>&1 &
done
wait
echo "generation: $(( $(date +%s) - t_gen0 )) s"; t_exp0=$(date +%s)
# run with -c, not from stdin: the export's spawn workers re-import __main__ by path
$PY -c "$(cat <<'PY'
import json, os
from pathlib import Path
from uniwam_policy.config import get_preset
from uniwam_sim.mapdata.dataset import export_npz

work = Path(os.environ["WORK"])
hw = get_preset("small").tokenizer.canvas_hw
rest = int(os.environ.get("STOP_TAIL", "24"))  # frames of rest at the MAP after each episode
by_source = {}
for d in sorted(work.glob("md_*")):
    if (d / "manifest.jsonl").is_file():
        by_source[d.name] = len(export_npz(d, work / "npz" / d.name, canvas_hw=hw, rest_frames=rest,
                                           workers=min(16, os.cpu_count())))
summary = {"episodes": sum(by_source.values()), "by_source": by_source, "rest_frames": rest}
json.dump(summary, open(os.path.join(os.environ["OUT"], "data_summary.json"), "w"), indent=1)
print("exported", summary)
PY
)" || exit 1
touch "$WORK/npz/.done"  # a cut-short export is redone, not taken as data
echo "export: $(( $(date +%s) - t_exp0 )) s"
