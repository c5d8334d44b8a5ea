#!/usr/bin/env bash
# On the device GPU machine: time the fused step's tile/launch options (benchmarks/fused_step.py,
# with kernel profiles); the compiled prefill on two streams, with the packed context K/V, and
# with per-layer context K/V; then the whole paper-preset sample (benchmarks/inference.py) with
# the fastest option set with and without the two-stream prefill (the default since 2026-12-22),
# and the fastest set of 2026-12-21 without it. Each part has its own time limit, so a slow
# compile loses only its part.
#   bash benchmarks/fused_sweep.sh OUTDIR
set -u
out=${1:?usage: fused_sweep.sh OUTDIR}
mkdir -p "$out"
source scripts/device_env.sh
nvidia-smi --query-gpu=name --format=csv,noheader
all=fuse_attn=1,split_all=1,prefetch=2
timeout "${FIRST_S:-240}" python3 benchmarks/fused_step.py --iters 30 --profile \
  --blocks pdl=1 --blocks bn=64,atomic=1,pdl=1 --blocks bn=64,atomic=1,$all,pdl=1 \
  --blocks bn=64,atomic=1,pdl=1,io=0 \
  --prefill streams --prefill packed --prefill compiled --out "$out/first.json"
timeout "${SWEEP_S:-110}" python3 benchmarks/fused_step.py --iters 30 --profile \
  --blocks prefetch=2,pdl=1 --blocks split_all=1,pdl=1 --blocks fuse_attn=1,pdl=1 \
  --blocks $all,pdl=1 --blocks bn=64,$all,pdl=1 --blocks prefetch=1,pdl=1 --out "$out/sweep.json"
best=$(python3 - "$out"/first.json "$out"/sweep.json <<'PY'
import json, os, sys
rows = [r for f in sys.argv[1:] if os.path.exists(f) for r in json.load(open(f))["fused"]
        if "median_ms" in r and r["max_abs_diff_vs_eager_step"] < 0.1]
rows.sort(key=lambda r: r["median_ms"])
print(",".join(i for i in rows[0]["blocks"].split(",") if i not in ("pdl=1", "io=0", "io=1"))
      if rows else "bn=64,atomic=1")
PY
)
echo "fastest step spec: [$best]"
modes="fused+cudagraph[$best,streams=1],fused+cudagraph[bn=64,atomic=1,streams=0]"
[ "$best" != "bn=64,atomic=1" ] && modes="$modes,fused+cudagraph[$best,streams=0]"
timeout "${CALL_S:-230}" python3 benchmarks/inference.py --presets paper --no-train --iters 20 \
  --modes "$modes" --budget-s 170 --out "$out/call.json"
