"""Does casting a checkpoint's weights to bf16 (``uniwam_policy.checkpoint.export_checkpoint``,
used for the shipped checkpoint and for the stream study's packs) change its closed-loop scores?

Trains the ``tiny`` preset on CPU on a few generated MAP-Data episodes (fp32 weights), exports
it with bf16 weights, and scores both on ``map-nav`` from the same seeded starts. Reports both
Overall E_pos / E_head with the paired difference (bf16 - fp32) and its 95 % bootstrap interval,
how many episodes end at a different base pose, and the per-start pose differences: the size of
the numerical path difference beside the episode-sampling spread that the study tables quote.

    python benchmarks/export_precision.py --steps 600 --episodes 50 --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from _machine import describe


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=600, help="tiny-preset training steps (fp32, CPU)")
    p.add_argument("--episodes", type=int, default=50, help="closed-loop map-nav episodes per weight type")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--work", default="runs/export_precision")
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args(argv)
    if a.steps < 1 or a.episodes < 2:
        p.error(f"need --steps >= 1 and --episodes >= 2; got {a.steps}, {a.episodes}")
    work = Path(a.work)
    machine = describe()
    t0 = time.time()

    from uniwam_sim.mapdata.dataset import export_npz
    from uniwam_sim.mapdata.generate import PRESETS, generate

    if not (work / "npz" / ".done").is_file():  # a cut-short export is redone, not trained on
        import dataclasses as dc

        cfg = dc.replace(PRESETS["debug"], scenes=4, targets_per_scene=3, episodes_per_target=2,
                         image_size=(192, 160), seed=11)
        generate(cfg, work / "mapdata", workers=a.workers, progress=False)
        export_npz(work / "mapdata", work / "npz")
        (work / "npz" / ".done").touch()
    t_data = time.time() - t0

    from uniwam_policy.checkpoint import export_checkpoint, has_checkpoint
    from uniwam_policy.train import main as train

    t1 = time.time()
    train(["--preset", "tiny", "--data", str(work / "npz"), "--steps", str(a.steps), "--seed", "0",
           "--out", str(work / "fp32"), "--no-progress"])
    log = [json.loads(x) for x in open(work / "fp32" / "train_log.jsonl")]
    t_train = log[-1].get("time_s", time.time() - t1)  # a rerun finds the run done: take the log's
    if not has_checkpoint(str(work / "bf16")):
        export_checkpoint(str(work / "fp32"), str(work / "bf16"))

    from uniwam_sim import metrics
    from uniwam_sim.evaluate import EvalConfig, evaluate

    runs, t_eval = {}, {}
    for name in ("fp32", "bf16"):
        t2 = time.time()
        runs[name] = evaluate(EvalConfig(task="map-nav", embodiment="cobot_magic", policy=str(work / name),
                                         episodes=a.episodes, seed=0, workers=a.workers, video_episodes=()),
                              work / "eval" / name, progress=False)
        t_eval[name] = time.time() - t2
    e32, e16 = runs["fp32"]["episodes"], runs["bf16"]["episodes"]
    cmp = {m: metrics.overall_bootstrap(e16, e32, metric=m) for m in ("E_pos", "E_head")}
    # per start: how far apart the two runs' final errors are (cm, deg), and how often they differ
    d_pos = sorted(abs(x["pos_error_m"] - y["pos_error_m"]) * 100 for x, y in zip(e16, e32, strict=True))
    d_head = sorted(abs(x["head_error_rad"] - y["head_error_rad"]) * 180 / math.pi
                    for x, y in zip(e16, e32, strict=True))
    res = {
        "machine": machine, "steps": a.steps, "episodes": a.episodes,
        "data_s": round(t_data, 1),  # ~0 when an earlier run's data was reused
        "train_s": round(t_train, 1), "eval_s": {k: round(v, 1) for k, v in t_eval.items()},
        "fp32": runs["fp32"]["summary"], "bf16": runs["bf16"]["summary"],
        "paired_bf16_minus_fp32": {m: {"diff": c["diff"], "diff_ci": c["diff_ci"]} for m, c in cmp.items()},
        "per_start_abs_diff": {
            "E_pos_cm": {"median": d_pos[len(d_pos) // 2], "max": d_pos[-1],
                         "starts_over_1cm": sum(d > 1.0 for d in d_pos)},
            "E_head_deg": {"median": d_head[len(d_head) // 2], "max": d_head[-1],
                           "starts_over_1deg": sum(d > 1.0 for d in d_head)}},
        "same_stop_reason": sum(x["stop_reason"] == y["stop_reason"] for x, y in zip(e16, e32, strict=True)),
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from uniwam_sim.fileio import write_text_atomic

    write_text_atomic(out / "export_precision_cpu.json", json.dumps(res, indent=1))
    print(json.dumps({k: v for k, v in res.items() if k not in ("machine", "fp32", "bf16")}, indent=1))
    for name in ("fp32", "bf16"):
        s = res[name]
        print(f"{name}: Overall E_pos {s['E_pos_cm']['overall']:.1f} cm, E_head {s['E_head_deg']['overall']:.1f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
