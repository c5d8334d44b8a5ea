#!/usr/bin/env bash
# Score trained stream-study arms on the device machine cell by cell under a deadline, so that
# every finished cell comes back even when the call's time runs out (the device allows 600 s a
# call); the VM scores what is left from the packs (scripts/_stream_score_packs.py skips a cell
# that already holds results.json).
#
#   R=$OUT; export OUT=/tmp/sout WORK=/tmp/stream; source scripts/device_env.sh
#   ARMS="a_unified b_separate c_concat d_mixed_joint d_mixed_independent" DEADLINE_S=500 \
#     bash scripts/stream_score_device.sh $R
#
# The arms sample through one CUDA graph per call (POLICY_MODE, default cudagraph: the eager
# sampler's kernels, replayed without the per-kernel launch cost that made every policy call of
# 18 workers queue on the one GPU in the 2026-12-14 run, about 40 s an episode).
# One process per arm (EVAL_WORKERS episode workers each, default 3), task by task in the order
# of EVAL_TASKS; each finished cell is copied at once to /tmp/cells/<arm>/<task>/results.json
# (the layout _stream_score_packs.py reads), and RESULTS/cells.tar.xz holds them all at the end.
# A cell cut off by the deadline is dropped whole: the VM scores it again from the start.
set -uo pipefail
RESULTS=${1:?usage: bash scripts/stream_score_device.sh RESULTS_DIR}
: "${WORK:?WORK must name the work folder of the stream study, whose cache holds the trained arms}"
PY=${PY:-python3}
ARMS=${ARMS:?ARMS must name the arms to score}
EVAL_TASKS_ALL=${EVAL_TASKS:-"mm-storage-box mm-sort-cubes mm-clear-cups mm-pour"}
DEADLINE_S=${DEADLINE_S:-500}
export POLICY_MODE=${POLICY_MODE:-cudagraph}
CELLS=${CELLS:-/tmp/cells}
mkdir -p "$RESULTS" "$CELLS"
for arm in $ARMS; do  # scoring an arm whose training is unfinished would train it here
  $PY - "$OUT/parts/train_$arm/results.json" "${STEPS:-1500}" <<'PYEOF' || exit 1
import json, sys
from pathlib import Path
p, steps = Path(sys.argv[1]), int(sys.argv[2])
row = json.loads(p.read_text())["rows"][0] if p.is_file() else {}
if row.get("steps_done") != steps:
    sys.exit(f"{p}: training reached {row.get('steps_done')} of {steps} steps; finish PHASE=train first")
PYEOF
done
end=$(( $(date +%s) + DEADLINE_S ))
for arm in $ARMS; do
  (
    for T in $EVAL_TASKS_ALL; do
      left=$(( end - $(date +%s) ))
      (( left < 30 )) && { echo "$arm $T: deadline"; break; }
      s=$(date +%s)
      EVAL_TASKS=$T OMP_NUM_THREADS=1 timeout "$left" $PY scripts/_stream_study.py eval "$arm" \
        || { echo "$arm $T: stopped (rc $?)"; break; }
      ARMS=$arm $PY scripts/_stream_study.py cells "$CELLS"
      echo "$arm $T: $(( $(date +%s) - s )) s"
    done
  ) > "$WORK/score_$arm.log" 2>&1 &
done
wait
cat "$WORK"/score_*.log
tar cJf "$RESULTS/cells.tar.xz" -C "$CELLS" .
echo "cells: $(find "$CELLS" -name results.json | wc -l) in $RESULTS/cells.tar.xz"
