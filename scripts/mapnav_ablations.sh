#!/usr/bin/env bash
# The report's MAP-Bench ablations of UniWAM-Base, at the shipped checkpoint's scale, on one GPU
# machine (docs/results.md, issue 6). Every arm trains the `small` preset on the same data (the
# shipped checkpoint's MAP-Data recipe, scripts/_mapdata_small.sh) for the same number of steps,
# with the shipped checkpoint's frozen tokenizer (--tokenizer-from), all arms side by side on the
# one GPU; then each is scored closed loop on `map-nav` from the same seeded starts.
#
#   PHASE=train bash scripts/mapnav_ablations.sh   # data (skipped once $WORK/npz is complete) + training
#   PHASE=eval  bash scripts/mapnav_ablations.sh   # EPISODES closed-loop episodes per arm + stand-still
#
# Writes $OUT/ablation_train.json and $OUT/ablations_mapnav.json (rows: arm, variant, steps, loss,
# E_pos / E_head by range, stops, wall). Knobs: ARMS, STEPS, TRAIN_MIN (per-arm wall-clock cap),
# EPISODES, EVAL_WORKERS, WORK, DEVICE, STANDSTILL (0 skips the stand-still row). An arm is a
# variant name of uniwam_policy.variants, `base`, `seedN` (UniWAM-Base trained with seed N), or
# `fracNN`: UniWAM-Base on NN % of the MAP-Data targets (experiments.mapdata_subset; nested, same
# steps and batch). A toy local run:
#   PHASE=train SCENES=1 EPT=1 ARMS="base no_bbox" STEPS=2 DEVICE=cpu PY=.venv/bin/python bash scripts/mapnav_ablations.sh
set -uo pipefail
OUT=${OUT:-/tmp/abl_out}; mkdir -p "$OUT"
source scripts/device_env.sh || exit 1
export WORK=${WORK:-/tmp/abl} OUT; mkdir -p "$WORK"
export ARMS=${ARMS:-"base velocity_actions no_causal_mask no_bbox no_map no_bbox_no_map learnable_0 learnable_8"}
export STEPS=${STEPS:-2000} TRAIN_MIN=${TRAIN_MIN:-6.0} DEVICE=${DEVICE:-cuda}
export EPISODES=${EPISODES:-100} EVAL_WORKERS=${EVAL_WORKERS:-12}
TOK=${TOK:-checkpoints/uniwam-small-mapnav}
case "${PHASE:-}" in
train)
  t0=$(date +%s)
  [ -f "$WORK/npz/.done" ] || { source scripts/_mapdata_small.sh || exit 1; }
  t1=$(date +%s)
  for arm in $ARMS; do
    v=(); data="$WORK/npz"; seed=0
    case "$arm" in
    base) ;;
    seed[0-9]*) seed=${arm#seed} ;;  # UniWAM-Base with another training seed: the seed-to-seed spread
    frac[0-9]*)  # MAP-Data scaling arm: the first NN % of the targets (nested subsets), same budget
      data=$($PY -c "import sys; from uniwam_policy.experiments import mapdata_subset as m; \
print(m([sys.argv[1]], int(sys.argv[2]) / 100, sys.argv[3])['dir'])" "$WORK/npz" "${arm#frac}" "$WORK/frac") \
        || { echo "$arm: no data subset" >&2; continue; }
      [ "$data" != None ] || { echo "$arm: the subset is empty (navigation-only data)" >&2; continue; } ;;
    *) v=(--variant "$arm") ;;
    esac
    # two CPU threads each: the arms share the host's cores and the one GPU
    OMP_NUM_THREADS=2 $PY -m uniwam_policy.train --preset small --data "$data" --steps "$STEPS" \
      --seed "$seed" "${v[@]}" --out "$WORK/arm_$arm" --device "$DEVICE" --tokenizer-from "$TOK" \
      --no-progress --max-minutes "$TRAIN_MIN" > "$WORK/train_$arm.log" 2>&1 &
  done
  wait
  echo "train ($(echo $ARMS | wc -w) arms side by side): $(( $(date +%s) - t1 )) s"
  $PY - <<'PY'
import glob, json, os
work, rows = os.environ["WORK"], {}
for arm in os.environ["ARMS"].split():
    d = os.path.join(work, f"arm_{arm}")
    try:
        state = json.load(open(os.path.join(d, "train_state.json")))
        log = [json.loads(x) for x in open(os.path.join(d, "train_log.jsonl"))]
        if not log:
            raise OSError("no training steps logged")
    except OSError as e:
        rows[arm] = {"error": str(e), "log_tail": open(os.path.join(work, f"train_{arm}.log")).read()[-800:]}
        continue
    last = log[-5:]
    n_files = len(glob.glob(os.path.join(work, "frac", f"frac{arm[4:].zfill(3)}-*", "*.npz"))) if arm.startswith("frac") else None
    rows[arm] = {"steps": state["step"], "variants": state.get("variants", []), "npz_files": n_files,
                 "loss_first": log[0], "loss_last": {k: sum(r[k] for r in last) / len(last)
                                                    for k in last[0] if k != "step"}}
json.dump(rows, open(os.path.join(os.environ["OUT"], "ablation_train.json"), "w"), indent=1)
print(json.dumps({a: r.get("steps", r.get("error")) for a, r in rows.items()}))
PY
  echo "total: $(( $(date +%s) - t0 )) s"
  ;;
eval)
  # -c, not stdin: the evaluator's spawn workers re-import __main__ by path
  $PY -c "$(cat <<'PY'
import json, os, time
from uniwam_sim.evaluate import EvalConfig, evaluate

work, out = os.environ["WORK"], os.environ["OUT"]
n, workers, dev = int(os.environ["EPISODES"]), int(os.environ["EVAL_WORKERS"]), os.environ["DEVICE"]
res = {"task": "map-nav", "embodiment": "cobot_magic", "episodes": n, "seed": 0, "rows": {}}
path = os.path.join(out, "ablations_mapnav.json")
arms = [(a, os.path.join(work, f"arm_{a}")) for a in os.environ["ARMS"].split()]
if os.environ.get("STANDSTILL", "1") == "1":  # STANDSTILL=0: the reference row is already scored
    arms.append(("stand-still", "zero"))
for arm, pol in arms:
    t = time.time()
    try:
        r = evaluate(EvalConfig(policy=pol, episodes=n, seed=0, workers=workers, video_episodes=(),
                                device=dev), os.path.join(work, f"eval_{arm}"), progress=False)
    except Exception as e:  # one broken arm must not lose the others' rows
        res["rows"][arm] = {"error": f"{type(e).__name__}: {e}"[:500]}
        continue
    res["rows"][arm] = {"policy": pol, "summary": r["summary"], "wall_s": time.time() - t,
                        "stops": sum(e["stop_reason"] == "stop_rule" for e in r["episodes"])}
    print(arm, json.dumps(r["summary"]["E_pos_cm"]), flush=True)
    tmp = path + ".tmp"
    json.dump(res, open(tmp, "w"), indent=1)
    os.replace(tmp, path)
PY
)"
  ;;
*) echo "set PHASE=train or PHASE=eval" >&2; exit 2 ;;
esac
