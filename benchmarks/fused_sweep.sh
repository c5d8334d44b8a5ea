#!/usr/bin/env bash
# On the device GPU machine: the paper preset's fused step (benchmarks/fused_step.py, with kernel
# profiles) at the defaults and at the fastest tiles, the two-stream prefill with its kernel
# table, then the whole sample (benchmarks/inference.py) with the sampler's defaults (two-stream
# prefill, first Euler step beside it) against each of the two turned off. Each part has its
# own time limit, so a slow compile loses only its part.
#   bash benchmarks/fused_sweep.sh OUTDIR
set -u
out=${1:?usage: fused_sweep.sh OUTDIR}
mkdir -p "$out"
source scripts/device_env.sh
nvidia-smi --query-gpu=name --format=csv,noheader
base=bn=64,atomic=1
timeout "${STEP_S:-150}" python3 benchmarks/fused_step.py --iters 30 --profile \
  --blocks pdl=1 --blocks $base,pdl=1 --prefill streams --out "$out/step.json"
modes="fused+cudagraph[$base],fused+cudagraph[$base,overlap=0],fused+cudagraph[$base,streams=0]"
timeout "${CALL_S:-240}" python3 benchmarks/inference.py --presets paper --no-train --iters 20 \
  --modes "$modes" --budget-s 200 --out "$out/call.json"
