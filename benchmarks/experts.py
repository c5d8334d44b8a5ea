"""Scripted-expert success per task over seeded trials (goal: >= 90% of 40 per task).

Trial ``k`` of a task resets with seed ``SeedSequence([seed, k])`` (the same seeds as
``uniwam-sim demos --seed``), runs the task's scripted expert (navigation expert first on mobile
tasks) without rendering, and records ``info["success"]`` at the end. Mobile-manipulation tasks
also report E_pos / E_head latched when the base stopped. Writes ``benchmarks/results/experts.json``
(merged per task, so tasks can be run separately). ``--jobs N`` runs N tasks at a time, each in
its own process (one core each).

    python benchmarks/experts.py [--tasks a,b] [--trials 40] [--seed 0] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from ik import machine  # noqa: E402

from uniwam_sim.datagen.demos import episode_seed, make_expert  # noqa: E402
from uniwam_sim.registry import _tasks, make  # noqa: E402


def run_task(task_id: str, trials: int, seed: int) -> dict:
    mobile = _tasks()[task_id]["category"] == "mobile_manipulation"
    env = make(task_id, image_size=(64, 48), cameras=(), privileged=mobile)
    rows = []
    t0 = time.perf_counter()
    for k in range(trials):
        obs, info = env.reset(seed=episode_seed(seed, k))
        ex = make_expert(env)
        ex.reset()
        err = None
        try:
            while env.ticks < env.max_ticks:
                obs, _, _, trunc, info = env.step(ex.infer(obs))
                if ex.done or trunc:
                    break
        except Exception as e:  # an expert crash counts as a failure, with its reason
            err = f"{type(e).__name__}: {e}"
        row = {"trial": k, "success": bool(info.get("success")) and err is None, "ticks": env.ticks}
        if err:
            row["error"] = err
        for key in ("e_pos_at_stop", "e_head_at_stop"):
            if key in info:
                row[key] = info[key]
        rows.append(row)
        print(f"{task_id} trial {k}: {'ok' if row['success'] else 'FAIL'} ({env.ticks} ticks)", flush=True)
    env.close()
    out = {"trials": trials, "successes": int(sum(r["success"] for r in rows)),
           "success_rate": float(np.mean([r["success"] for r in rows])), "wall_s": time.perf_counter() - t0,
           "category": _tasks()[task_id]["category"], "embodiment": _tasks()[task_id]["embodiments"][0]}
    if mobile:
        e = [r["e_pos_at_stop"] for r in rows if r.get("e_pos_at_stop") is not None]
        h = [r["e_head_at_stop"] for r in rows if r.get("e_head_at_stop") is not None]
        out["mean_e_pos_at_stop_m"] = float(np.mean(e)) if e else None
        out["mean_e_head_at_stop_rad"] = float(np.mean(h)) if h else None
    out["failed_trials"] = [r for r in rows if not r["success"]]
    return out


NOTES = ("no rendering; grasps are friction grasps (condim 4, torsional friction 0.05, props' contact priority "
         "over the fingers), no welds; trial k resets with SeedSequence([seed, k]); mobile tasks latch "
         "E_pos/E_head when the base stops")


def _task_job(tid: str, trials: int, seed: int) -> tuple[str, dict]:
    out = run_task(tid, trials, seed)
    out["load_average_1min_at_end"] = os.getloadavg()[0]
    return tid, out | {"seed": seed}


def main(argv=None) -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", default=None, help="comma-separated task ids (default: every manipulation task)")
    p.add_argument("--trials", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1, help="tasks run at a time, one process each")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "experts.json"))
    a = p.parse_args(argv)
    if a.jobs < 1:
        p.error(f"--jobs must be >= 1, got {a.jobs}")
    ids = a.tasks.split(",") if a.tasks else sorted(t for t, v in _tasks().items()
                                                     if v["category"] in ("manipulation", "mobile_manipulation"))
    path = Path(a.out)
    res = json.loads(path.read_text()) if path.exists() else {}
    res.setdefault("tasks", {})
    t0 = time.perf_counter()

    def record(tid: str, out: dict) -> None:
        res["tasks"][tid] = out
        res["machine"] = {**machine(), "load_average_1min": os.getloadavg()[0]}
        res["goal"] = ">= 90% success over 40 seeded trials per task"
        res["notes"] = NOTES
        res["last_run"] = {"tasks": ids, "trials": a.trials, "jobs": a.jobs, "wall_s": time.perf_counter() - t0}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(res, indent=1))

    if a.jobs == 1:
        for tid in ids:
            record(*_task_job(tid, a.trials, a.seed))
    else:
        with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("spawn")) as pool:
            futs = [pool.submit(_task_job, tid, a.trials, a.seed) for tid in ids]
            for f in as_completed(futs):
                record(*f.result())
    res["summary"] = {tid: f"{r['successes']}/{r['trials']}" for tid, r in sorted(res["tasks"].items())}
    path.write_text(json.dumps(res, indent=1))
    for tid in ids:
        r = res["tasks"][tid]
        print(f"{tid:<24} {r['successes']}/{r['trials']} = {100 * r['success_rate']:.0f}%")
    print(f"wall {time.perf_counter() - t0:.0f} s ({a.jobs} job(s))")


if __name__ == "__main__":
    main()
