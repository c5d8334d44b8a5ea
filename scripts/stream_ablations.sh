#!/usr/bin/env bash
# The report's comparison of unified architectures (a)-(d) on the four mobile-manipulation tasks
# (and its camera- vs base-frame EEF-target ablation on UniWAM-Base),
# at the shipped checkpoint's scale, in one device session (docs/results.md, issue 6). Every arm
# trains the `small` preset on the same data -- the shipped checkpoint's MAP-Data recipe
# (scripts/_mapdata_small.sh) plus DEMOS scripted demonstrations per task -- for the same number of
# steps with the shipped frozen tokenizer, all arms side by side on the one GPU (one process per arm
# sharing the uniwam_policy.experiments cache); then each is scored closed loop on every task from
# the same seeded starts, and the table is assembled from the cache (scripts/_stream_study.py).
#
#   PHASE=data  bash scripts/stream_ablations.sh   # MAP-Data (skipped once $WORK/npz is complete) + demos
#   PHASE=train bash scripts/stream_ablations.sh   # all arms side by side (resumes)
#   PHASE=eval  bash scripts/stream_ablations.sh   # EPT episodes per task per arm + stand still, expert
#
# Writes $OUT/stream_ablations/results.{json,md} and $OUT/data_summary.json. Knobs: ARMS, STEPS,
# TRAIN_MIN (per-arm wall-clock cap; rerun train to go on), DEMOS (per task), EPT, EVAL_WORKERS
# (per arm), TASKS, WORK, DEVICE, SKIP_MAPDATA=1 (demos only: another job makes $WORK/npz). A toy
# local run:
#   PHASE=data SCENES=1 EPT_MD=1 DEMOS=1 TASKS=mm-storage-box PY=.venv/bin/python bash scripts/stream_ablations.sh
set -uo pipefail
OUT=${OUT:-/tmp/stream_out}; mkdir -p "$OUT"
source scripts/device_env.sh || exit 1
export WORK=${WORK:-/tmp/stream} OUT; mkdir -p "$WORK"
export ARMS=${ARMS:-"a_unified b_separate c_concat d_mixed_joint d_mixed_independent eef_base base_seed1"}
export TASKS=${TASKS:-"mm-storage-box mm-sort-cubes mm-clear-cups mm-pour"}
export STEPS=${STEPS:-1500} TRAIN_MIN=${TRAIN_MIN:-6.0} DEVICE=${DEVICE:-cuda}
export EPT=${EPT:-25} EVAL_WORKERS=${EVAL_WORKERS:-3} TOK=${TOK:-checkpoints/uniwam-small-mapnav}
DEMOS=${DEMOS:-25}
case "${PHASE:-}" in
data)
  t0=$(date +%s)
  # the demos run beside the MAP-Data generators (so those get a longer cap, GEN_S=300)
  export GEN_S=${GEN_S:-300}
  for T in $TASKS; do
    [ -f "$WORK/demos_npz/$T/.done" ] && continue
    ( $PY -m uniwam_sim.cli demos --task "$T" --episodes "$DEMOS" --seed 0 --workers "${DEMO_WORKERS:-3}" \
        --success-only --out "$WORK/demos/$T" --quiet \
      && $PY -m uniwam_sim.cli label-eef --data "$WORK/demos/$T" --workers 2 --quiet \
      && $PY -m uniwam_sim.cli export npz --data "$WORK/demos/$T" --out "$WORK/demos_npz/$T" \
           --canvas-height 160 --canvas-width 192 --workers 4 \
      && touch "$WORK/demos_npz/$T/.done" ) > "$WORK/demos_$T.log" 2>&1 &
  done
  if [ "${SKIP_MAPDATA:-0}" != 1 ] && [ ! -f "$WORK/npz/.done" ]; then  # _mapdata_small.sh reads EPT as MAP-Data episodes per target
    ept_eval=$EPT; EPT=${EPT_MD:-4}
    source scripts/_mapdata_small.sh || exit 1
    EPT=$ept_eval
  fi
  wait
  for T in $TASKS; do
    [ -f "$WORK/demos_npz/$T/.done" ] || { echo "demos of $T failed:"; tail -n 5 "$WORK/demos_$T.log"; }
  done
  echo "data: $(( $(date +%s) - t0 )) s; demo npz files: $(ls "$WORK"/demos_npz/*/*.npz 2>/dev/null | wc -l)"
  ;;
train)
  t0=$(date +%s)
  for arm in $ARMS; do
    # two CPU threads each: the arms share the host's cores and the one GPU
    OMP_NUM_THREADS=2 $PY scripts/_stream_study.py train "$arm" > "$WORK/train_$arm.log" 2>&1 &
  done
  wait
  echo "train ($(echo $ARMS | wc -w) arms side by side): $(( $(date +%s) - t0 )) s"
  grep -h "trained\|Error" "$OUT"/parts/train_*/results.md 2>/dev/null | head -20
  ;;
eval)
  t0=$(date +%s)
  for arm in $ARMS ref; do
    OMP_NUM_THREADS=1 $PY scripts/_stream_study.py eval "$arm" > "$WORK/eval_$arm.log" 2>&1 &
  done
  wait
  echo "eval: $(( $(date +%s) - t0 )) s"
  $PY scripts/_stream_study.py table
  ;;
*) echo "set PHASE=data, train or eval" >&2; exit 2 ;;
esac
