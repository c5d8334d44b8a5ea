#!/usr/bin/env bash
# The paper-preset latency trials of policy/README.md ("Next trials"), one after another in a
# single device call, each beside the baseline measured on the same card in the same call:
#
#   source scripts/device_env.sh && bash scripts/latency_trials.sh            # every trial
#   TRIALS="base nosplitk" bash scripts/latency_trials.sh                      # a subset, in order
#   TRIALS="base@paper-noax combo@paper-noax" bash scripts/latency_trials.sh   # trial@preset
#
# `combo` is nosplitk and pdl together. A trial without @preset runs PRESET (default paper).
# Each trial is its own process (the cuBLAS variables are read once per process) and writes
# $OUT/lat_<trial>.json and .log; a trial that would overrun DEADLINE_S (seconds since start; the
# device allows 600 a call) is skipped, and $OUT/lat_summary.json gives every trial's median with
# its ratio to `base`. Run `base` first: the inductor cache it fills makes `nosplitk` cheap.
set -uo pipefail
OUT=${OUT:-/tmp/latency_trials}; mkdir -p "$OUT"
PY=${PY:-python3}
TRIALS=${TRIALS-"base nosplitk pdl combo flex tritongemm"}  # empty: only the summary
DEADLINE_S=${DEADLINE_S:-560}
PRESET=${PRESET:-paper}
t0=$(date +%s)
VALID="base nosplitk pdl combo tritongemm flex"
for spec in $TRIALS; do  # every name checked before the first (minutes-long) trial runs
  if [[ " $VALID " != *" ${spec%@*} "* ]]; then
    echo "unknown trial ${spec%@*} in $spec; valid: $VALID (optionally @preset)" >&2; exit 2
  fi
done
# no cuBLASLt / cuBLAS workspace, so no split-K GEMMs (recent torch can share one workspace)
NO_SPLITK=(CUBLASLT_WORKSPACE_SIZE=0 CUBLAS_WORKSPACE_CONFIG=:0:1)

for spec in $TRIALS; do
  trial=${spec%@*}; preset=$PRESET; [[ $spec == *@* ]] && preset=${spec#*@}
  name=$trial; [[ $preset != "$PRESET" ]] && name=${trial}_$preset
  # cap: the longest this trial took (or is expected to take) from a cold inductor cache
  case $trial in
    base)       cap=220; env=(); args=(--modes compilefull+cudagraph --pdl off --profile) ;;
    nosplitk)   cap=130; env=("${NO_SPLITK[@]}"); args=(--modes compilefull+cudagraph --pdl off) ;;
    pdl)        cap=200; env=(); args=(--modes compilefull+cudagraph --pdl on) ;;
    combo)      cap=200; env=("${NO_SPLITK[@]}"); args=(--modes compilefull+cudagraph --pdl on --profile) ;;
    tritongemm) cap=240; env=(); args=(--modes autotune+cudagraph --pdl off --inductor max_autotune_gemm_backends=TRITON) ;;
    flex)       cap=220; env=(); args=(--modes flex+cudagraph --pdl off) ;;
  esac
  left=$(( DEADLINE_S - ($(date +%s) - t0) ))
  if (( left < 60 )); then echo "skip $spec: ${left} s left"; continue; fi
  (( cap > left )) && cap=$left
  s=$(date +%s)
  env "${env[@]}" timeout "$cap" $PY benchmarks/inference.py --presets "$preset" --no-train "${args[@]}" \
    --out "$OUT/lat_$name.json" > "$OUT/lat_$name.log" 2>&1
  echo "$spec: rc $? in $(( $(date +%s) - s )) s (cap $cap s)"
done

# the summary covers every lat_*.json in $OUT, so a folder that gathers several calls' results is
# summarised again by `TRIALS= OUT=<folder> bash scripts/latency_trials.sh`
$PY - "$OUT" <<'EOF'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
rows = {}
for f in sorted(out.glob("lat_*.json")):
    if f.stem == "lat_summary":
        continue
    d = json.loads(f.read_text())
    lat = d["latency"][0] if d["latency"] else {}
    modes = {m: {k: v.get(k) for k in ("median_ms", "min_ms", "setup_s", "max_abs_diff_vs_eager")}
             for m, v in lat.get("modes", {}).items()}
    best = min((m["median_ms"] for m in modes.values() if m["median_ms"]), default=None)
    rows[f.stem[4:]] = {"device": d["device"], "preset": lat.get("preset"), "time": d.get("time"),
                        "inductor_config": d.get("inductor_config"), "modes": modes,
                        "best_phases": lat.get("best_phases"), "best_median_ms": best}
for name, r in rows.items():  # against the baseline of the same preset: base, base_<preset>
    _, _, preset = name.partition("_")
    base = rows.get("base" + (f"_{preset}" if preset else ""))
    ok = bool(base and base["best_median_ms"] and r["best_median_ms"])
    r["vs_base"] = r["best_median_ms"] / base["best_median_ms"] if ok else None
    best = r["best_median_ms"]
    print(f"{name:>22}: {best and round(best, 2)} ms" + (f" ({r['vs_base']:.3f} x base)" if ok else ""))
(out / "lat_summary.json").write_text(json.dumps(rows, indent=1))
EOF
