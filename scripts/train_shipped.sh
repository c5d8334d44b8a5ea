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
STEPS=${STEPS:-8500}; TRAIN_MIN=${TRAIN_MIN:-4.0}; DEVICE=${DEVICE:-cuda}; TOK_STEPS=${TOK_STEPS:-1000}
t0=$(date +%s)
source scripts/_mapdata_small.sh || exit 1
t2=$(date +%s)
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
