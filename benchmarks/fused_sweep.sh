#!/usr/bin/env bash
# On the device GPU machine: time the fused step's tile/launch options (benchmarks/fused_step.py,
# with kernel profiles), then the whole paper-preset sample (benchmarks/inference.py): the
# fastest step options of 2026-12-22 against the same with the first Euler step overlapped with
# the prefill (a third stream; at the highest and at the default priority), and with the fastest
# step spec of this sweep. Each part has its own time limit, so a slow compile loses only its
# part.
#   bash benchmarks/fused_sweep.sh OUTDIR
set -u
out=${1:?usage: fused_sweep.sh OUTDIR}
mkdir -p "$out"
source scripts/device_env.sh
nvidia-smi --query-gpu=name --format=csv,noheader
base=bn=64,atomic=1
# prefetch=3: each kernel's own weights / keys into L2 before its PDL wait; num_stages=2 halves
# the GEMMs' shared memory so that a GEMM's successor can be resident while it runs; bkv: the
# attention's key block (one block for all 156 keys at 256)
timeout "${STEP_S:-200}" python3 benchmarks/fused_step.py --iters 30 --profile \
  --blocks $base,pdl=1 --blocks $base,prefetch=3,pdl=1 --blocks $base,prefetch=3,num_stages=2,pdl=1 \
  --blocks $base,num_stages=2,pdl=1 --blocks $base,bkv=128,pdl=1 --blocks $base,bkv=256,pdl=1 \
  --blocks prefetch=3,pdl=1 --blocks $base,prefetch=3,split_all=1,pdl=1 --out "$out/step.json"
best=$(python3 - "$out"/step.json <<'PY'
import json, os, sys
rows = [r for f in sys.argv[1:] if os.path.exists(f) for r in json.load(open(f))["fused"]
        if "median_ms" in r and r["max_abs_diff_vs_eager_step"] < 0.1]
rows.sort(key=lambda r: r["median_ms"])
print(",".join(i for i in rows[0]["blocks"].split(",") if i not in ("pdl=1", "io=0", "io=1"))
      if rows else "bn=64,atomic=1")
PY
)
echo "fastest step spec: [$best]"
modes="fused+cudagraph[$base],fused+cudagraph[$base,overlap=1],fused+cudagraph[$base,overlap=1,prio=0]"
[ "$best" != "$base" ] && modes="$modes,fused+cudagraph[$best,overlap=1],fused+cudagraph[$best]"
timeout "${CALL_S:-330}" python3 benchmarks/inference.py --presets paper --no-train --iters 20 \
  --modes "$modes" --budget-s 270 --out "$out/call.json"
