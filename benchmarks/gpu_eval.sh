#!/usr/bin/env bash
# Closed-loop evaluation on a GPU machine, headless through NVIDIA EGL, with a UniWAM policy in
# the loop. Run on the device machine from the repo root with the wheels in .whl, the GL
# libraries in .gl and generated MAP-Data MCAPs in .mdata (see docs in benchmarks/README.md).
# Writes $OUT/gpu_eval.json (+ logs). Steps: export MAP-Data to npz, train the small preset on the
# GPU for a short budget, then evaluate it and the scripted expert closed loop, timing episodes/hour.
set -uo pipefail
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
source scripts/device_env.sh || exit 1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$OUT/gpu.txt"
STEPS=${STEPS:-600}
EPISODES=${EPISODES:-8}
python3 - <<'PY' 2>&1 | tee "$OUT/log.txt"
import json, os, subprocess, sys, time
t0 = time.time()
from uniwam_sim.mapdata.dataset import export_npz
paths = export_npz(".mdata", "/tmp/npz")
t_export = time.time() - t0
from uniwam_policy.train import main as train_main
t1 = time.time()
rc = train_main(["--preset", os.environ.get("PRESET", "medium"), "--data", "/tmp/npz", "--steps", os.environ.get("STEPS", "600"), "--seed", "0",
                 "--out", "/tmp/ckpt", "--device", "cuda", "--tokenizer-steps", "300", "--no-progress"])
t_train = time.time() - t1
from uniwam_sim.evaluate import EvalConfig, evaluate
import torch
res = {"gpu": open(os.environ["OUT"] + "/gpu.txt").read().strip(), "torch": torch.__version__,
       "export_s": t_export, "episodes_exported": len(paths), "train_rc": rc, "train_s": t_train,
       "train_steps": int(os.environ.get("STEPS", "600")), "runs": {}}
import mujoco
res["gl_vendor"] = None
n = int(os.environ.get("EPISODES", "8"))
for name, pol in (("uniwam-small", "/tmp/ckpt"), ("expert", "expert"), ("zero", "zero")):
    t = time.time()
    r = evaluate(EvalConfig(policy=pol, episodes=n, seed=0, video_episodes=(), device="cuda"), f"/tmp/eval_{name}", progress=False)
    wall = time.time() - t
    eps = r["episodes"]
    res["runs"][name] = {"episodes": n, "wall_s": wall, "episodes_per_hour": 3600 * n / wall,
                         "ticks": sum(e["steps"] for e in eps), "sim_ticks_per_s": sum(e["steps"] for e in eps) / wall,
                         "infer_s": sum(e["infer_s"] for e in eps), "summary": r["summary"],
                         "stop_reasons": [e["stop_reason"] for e in eps]}
    print(name, json.dumps(res["runs"][name]["summary"]["E_pos_cm"]), res["runs"][name]["episodes_per_hour"], flush=True)
try:
    from OpenGL import GL
    from mujoco.egl import GLContext
    ctx = GLContext(64, 64); ctx.make_current()
    res["gl_vendor"] = GL.glGetString(GL.GL_VENDOR).decode() + " / " + GL.glGetString(GL.GL_RENDERER).decode()
except Exception as e:
    res["gl_vendor"] = f"unknown: {e}"
json.dump(res, open(os.environ["OUT"] + "/gpu_eval.json", "w"), indent=1)
print(json.dumps({k: v for k, v in res.items() if k != "runs"}, indent=1))
PY
cp /tmp/ckpt/train_log.jsonl "$OUT/" 2>/dev/null || true
