#!/usr/bin/env bash
# The paper-preset latency trials of policy/README.md ("Next trials"), one after another in a
# single device call, each beside the baseline measured on the same card in the same call:
#
#   source scripts/device_env.sh && bash scripts/latency_trials.sh            # every trial
#   TRIALS="base nosplitk" bash scripts/latency_trials.sh                      # a subset, in order
#
# Each trial is its own process (the cuBLAS variables are read once per process) and writes
# $OUT/lat_<trial>.json and .log; a trial that would overrun DEADLINE_S (seconds since start; the
# device allows 600 a call) is skipped, and $OUT/lat_summary.json gives every trial's median with
# its ratio to `base`. Run `base` first: the inductor cache it fills makes `nosplitk` cheap.
set -uo pipefail
OUT=${OUT:-/tmp/latency_trials}; mkdir -p "$OUT"
PY=${PY:-python3}
TRIALS=${TRIALS:-"base nosplitk pdl tritongemm flex"}
DEADLINE_S=${DEADLINE_S:-560}
PRESET=${PRESET:-paper}
t0=$(date +%s)
B=(benchmarks/inference.py --presets "$PRESET" --no-train)
for trial in $TRIALS; do  # every name checked before the first (minutes-long) trial runs
  case $trial in base|nosplitk|pdl|tritongemm|flex) ;;
    *) echo "unknown trial $trial; valid: base nosplitk pdl tritongemm flex" >&2; exit 2 ;; esac
done

for trial in $TRIALS; do
  # cap: the longest this trial took (or is expected to take) from a cold inductor cache
  case $trial in
    base)       cap=220; env=(); args=(--modes compilefull+cudagraph) ;;
    nosplitk)   cap=130; env=(CUBLASLT_WORKSPACE_SIZE=0 CUBLAS_WORKSPACE_CONFIG=:0:1); args=(--modes compilefull+cudagraph) ;;
    pdl)        cap=200; env=(); args=(--modes compilefull+cudagraph --inductor triton.enable_pdl=True) ;;
    tritongemm) cap=240; env=(); args=(--modes autotune+cudagraph --inductor max_autotune_gemm_backends=TRITON) ;;
    flex)       cap=220; env=(); args=(--modes flex+cudagraph) ;;
  esac
  left=$(( DEADLINE_S - ($(date +%s) - t0) ))
  if (( left < 60 )); then echo "skip $trial: ${left} s left"; continue; fi
  (( cap > left )) && cap=$left
  s=$(date +%s)
  env "${env[@]}" timeout "$cap" $PY "${B[@]}" "${args[@]}" --out "$OUT/lat_$trial.json" > "$OUT/lat_$trial.log" 2>&1
  echo "$trial: rc $? in $(( $(date +%s) - s )) s (cap $cap s)"
done

$PY - "$OUT" $TRIALS <<'EOF'
import json, sys
from pathlib import Path
out, trials = Path(sys.argv[1]), sys.argv[2:]
rows = {}
for t in trials:
    f = out / f"lat_{t}.json"
    if not f.is_file():
        rows[t] = None
        continue
    d = json.loads(f.read_text())
    lat = d["latency"][0] if d["latency"] else {}
    rows[t] = {"device": d["device"], "inductor_config": d.get("inductor_config"),
               "modes": {m: {k: v.get(k) for k in ("median_ms", "min_ms", "setup_s", "max_abs_diff_vs_eager")}
                         for m, v in lat.get("modes", {}).items()},
               "best_phases": lat.get("best_phases")}
base = rows.get("base")
base_ms = base and min((m["median_ms"] for m in base["modes"].values() if m["median_ms"]), default=None)
for t, r in rows.items():
    if r:
        best = min((m["median_ms"] for m in r["modes"].values() if m["median_ms"]), default=None)
        r["best_median_ms"] = best
        r["vs_base"] = best / base_ms if best and base_ms else None
        print(f"{t:>10}: {best and round(best, 2)} ms" + (f" ({r['vs_base']:.3f} x base)" if r["vs_base"] else ""))
    else:
        print(f"{t:>10}: no result")
(out / "lat_summary.json").write_text(json.dumps(rows, indent=1))
EOF
