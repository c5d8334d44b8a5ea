"""Honest learning check of the ``tiny`` preset on real simulated data of both streams (CPU).

Generates a few MAP-Data episodes (navigation) and scripted ``single-tray`` demos
(manipulation) at the tiny canvas, trains the tiny preset on both for ``--steps`` steps, and
scores it closed loop against the stand-still baseline: E_pos / E_head on ``map-nav`` and SR on
``single-tray``. Writes ``--out``/learning_tiny.json (loss curve included) and prints a summary.

    python benchmarks/learning_tiny.py --steps 600 --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from _machine import describe

CLI = [sys.executable, "-m", "uniwam_sim.cli"]


def sh(args: list[str]) -> None:
    subprocess.run(args, check=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--demos", type=int, default=12)
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--episodes", type=int, default=10, help="closed-loop episodes per task")
    p.add_argument("--work", default="runs/learning_tiny")
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args(argv)
    work = Path(a.work)
    t0 = time.time()
    sh([*CLI, "mapdata", "--preset", "debug", "--scenes", str(a.scenes), "--targets-per-scene", "3",
        "--episodes-per-target", "2", "--image-size", "192x160", "--seed", "11", "--out", str(work / "mapdata"), "--quiet"])
    sh([*CLI, "demos", "--task", "single-tray", "--episodes", str(a.demos), "--seed", "11", "--success-only",
        "--width", "192", "--height", "160", "--out", str(work / "demos"), "--quiet"])
    sh([*CLI, "label-eef", "--data", str(work / "demos"), "--quiet"])
    sh([*CLI, "export", "npz", "--data", str(work / "demos"), "--out", str(work / "npz" / "demos")])
    from uniwam_sim.mapdata.dataset import export_npz

    export_npz(work / "mapdata", work / "npz" / "mapdata")
    t_data = time.time() - t0
    from uniwam_policy.train import main as train

    t1 = time.time()
    train(["--preset", "tiny", "--data", str(work / "npz"), "--steps", str(a.steps), "--seed", "0",
           "--out", str(work / "ckpt"), "--no-progress"])
    t_train = time.time() - t1
    log = [json.loads(x) for x in open(work / "ckpt" / "train_log.jsonl")]
    from uniwam_sim.evaluate import EvalConfig, evaluate
    from uniwam_sim.registry import task_table

    robot = {t["id"]: t["embodiment"] for t in task_table()}

    runs = {}
    for task in ("map-nav", "single-tray"):
        for name, pol in (("uniwam-tiny", str(work / "ckpt")), ("zero", "zero")):
            if task != "map-nav" and name == "zero":
                continue  # a stand-still arm scores 0 % on a manipulation task by construction
            r = evaluate(EvalConfig(task=task, embodiment=robot[task], policy=pol, episodes=a.episodes, seed=0, video_episodes=()),
                         work / "eval" / f"{task}_{name}", progress=False)
            runs[f"{task}/{name}"] = r["summary"]
            print(task, name, json.dumps(r["summary"]), flush=True)
    # train_s from the log: a rerun resumes a finished run at once and would report ~0
    res = {"machine": describe(), "steps": a.steps, "data_s_this_run": t_data,
           "train_s": log[-1].get("time_s", t_train),
           "data": {"mapdata_episodes": len(list((work / "npz" / "mapdata").glob("*.npz"))),
                    "demo_episodes": len(list((work / "npz" / "demos").glob("*.manip.npz")))},
           "loss_first": log[0], "loss_last": log[-1],
           "loss_curve": [{k: r[k] for k in ("step", "loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux")} for r in log],
           "closed_loop": runs}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "learning_tiny.json").write_text(json.dumps(res, indent=1))
    print(json.dumps({k: v for k, v in res.items() if k != "loss_curve"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
