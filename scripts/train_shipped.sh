#!/usr/bin/env bash
# Recipe of the shipped UniWAM checkpoint (checkpoints/uniwam-small-mapnav, see its README.md).
# Runs on one GPU machine in about 7.5 minutes (H100: 99 s generation, 22 s export, 4 min training): MAP-Data generation on the CPUs (multi-room and
# single-room procedural scenes, seeds disjoint from the map-nav evaluation split), export to npz
# at the small preset's canvas, UniWAM `small` training on the GPU for a fixed wall-clock
# budget, and a bf16 export of the weights to $OUT/ckpt. Knobs are environment variables (below);
# a toy-sized local run: SCENES=1 EPT=1 STEPS=4 TRAIN_MIN=1 DEVICE=cpu TOK_STEPS=2 PY=.venv/bin/python
set -uo pipefail
OUT=${OUT:-/tmp/ship_out}; mkdir -p "$OUT"
source scripts/device_env.sh || exit 1
export WORK=${WORK:-/tmp/ship} OUT; mkdir -p "$WORK"
SCENES=${SCENES:-}          # scenes per generator run (default: 14, 14, 20, 20 as shipped)
EPT=${EPT:-4}               # episodes per target (3 targets per scene)
WORKERS=${WORKERS:-4}       # per generator run (four runs side by side)
GEN_S=${GEN_S:-190}         # generation wall-clock cap (finished episodes are kept, resumable)
STEPS=${STEPS:-8500}; TRAIN_MIN=${TRAIN_MIN:-4.0}; DEVICE=${DEVICE:-cuda}; TOK_STEPS=${TOK_STEPS:-1000}
t0=$(date +%s)
# name:seed:scenes:extra flags -- multi-room and single-room procedural scenes, two seeds each
for spec in "multi:1000:14:" "single:2000:14:--rooms 1" "multi2:3000:20:" "single2:4000:20:--rooms 1"; do
  IFS=: read name seed sc extra <<< "$spec"
  timeout -s INT "$GEN_S" $PY -m uniwam_sim.cli mapdata --scenes "${SCENES:-$sc}" --targets-per-scene 3 \
    --episodes-per-target "$EPT" --seed "$seed" --workers "$WORKERS" $extra --out "$WORK/md_$name" --quiet \
    > "$WORK/gen_$name.log" 2>&1 &
done
wait
echo "generation: $(( $(date +%s) - t0 )) s"; t1=$(date +%s)
$PY - <<'PY' || exit 1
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
echo "export: $(( $(date +%s) - t1 )) s"; t2=$(date +%s)
$PY -m uniwam_policy.train --preset small --data "$WORK/npz" --steps "$STEPS" --seed 0 \
  --out "$WORK/ckpt" --device "$DEVICE" --tokenizer-steps "$TOK_STEPS" --no-progress \
  --max-minutes "$TRAIN_MIN" 2>&1 | tail -5 || exit 1
echo "train: $(( $(date +%s) - t2 )) s"
$PY - <<'PY'
import json, os
from uniwam_policy.checkpoint import export_checkpoint
work = os.environ.get("WORK", "/tmp/ship")
info = export_checkpoint(os.path.join(work, "ckpt"), os.path.join(os.environ["OUT"], "ckpt"))
print("shipped", info)
PY
echo "total: $(( $(date +%s) - t0 )) s"
