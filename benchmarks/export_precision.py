"""Does casting a checkpoint's weights to bf16 (``uniwam_policy.checkpoint.export_checkpoint``,
used for the shipped checkpoint and for the stream study's packs) change its closed-loop scores?

Trains the ``tiny`` preset on CPU on a few generated MAP-Data episodes (fp32 weights), exports
it with bf16 weights, and scores both on ``map-nav`` from the same seeded starts. Reports both
Overall E_pos / E_head with the paired difference (bf16 - fp32) and its 95 % bootstrap interval,
how many episodes end at a different base pose, and the per-start pose differences: the size of
the numerical path difference beside the episode-sampling spread that the study tables quote.
With ``--retrain-seed S`` it also trains the same policy under seed S (fp32) and scores it from
the same starts: how far one retraining moves a row, the other yardstick the study tables need.

    python benchmarks/export_precision.py --steps 600 --episodes 30 --retrain-seed 1 --out benchmarks/results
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
    p.add_argument("--retrain-seed", type=int, default=None,
                   help="also train under this seed and compare it with seed 0 (fp32 both)")
    p.add_argument("--work", default="runs/export_precision")
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args(argv)
    if a.steps < 1 or a.episodes < 2:
        p.error(f"need --steps >= 1 and --episodes >= 2; got {a.steps}, {a.episodes}")
    if a.retrain_seed == 0:
        p.error("--retrain-seed must differ from the reference run's seed 0")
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

    seeds = {"fp32": 0} | ({f"seed{a.retrain_seed}": a.retrain_seed} if a.retrain_seed is not None else {})
    t_train = {}
    for name, seed in seeds.items():
        t1 = time.time()
        train(["--preset", "tiny", "--data", str(work / "npz"), "--steps", str(a.steps), "--seed", str(seed),
               "--out", str(work / name), "--no-progress"])
        log = [json.loads(x) for x in open(work / name / "train_log.jsonl")]
        t_train[name] = log[-1].get("time_s", time.time() - t1)  # a rerun finds the run done: take the log's
    if not has_checkpoint(str(work / "bf16")):
        export_checkpoint(str(work / "fp32"), str(work / "bf16"))

    from uniwam_sim.evaluate import EvalConfig, evaluate

    runs, t_eval = {}, {}
    for name in ("fp32", "bf16", *list(seeds)[1:]):
        t2 = time.time()
        runs[name] = evaluate(EvalConfig(task="map-nav", embodiment="cobot_magic", policy=str(work / name),
                                         episodes=a.episodes, seed=0, workers=a.workers, video_episodes=()),
                              work / "eval" / name, progress=False)
        t_eval[name] = time.time() - t2
    res = {
        "machine": machine, "steps": a.steps, "episodes": a.episodes,
        "data_s": round(t_data, 1),  # ~0 when an earlier run's data was reused
        "train_s": round(t_train["fp32"], 1), "eval_s": {k: round(v, 1) for k, v in t_eval.items()},
        "fp32": runs["fp32"]["summary"], "bf16": runs["bf16"]["summary"],
    } | _paired(runs["bf16"]["episodes"], runs["fp32"]["episodes"], "bf16_minus_fp32")
    for name in list(seeds)[1:]:
        res[name] = runs[name]["summary"] | {"train_s": round(t_train[name], 1)}
        res["retrain"] = _paired(runs[name]["episodes"], runs["fp32"]["episodes"], f"{name}_minus_seed0")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from uniwam_sim.fileio import write_text_atomic

    write_text_atomic(out / "export_precision_cpu.json", json.dumps(res, indent=1))
    print(json.dumps({k: v for k, v in res.items() if k not in ("machine", *runs)}, indent=1))
    for name in runs:
        s = res[name]
        print(f"{name}: Overall E_pos {s['E_pos_cm']['overall']:.1f} cm, E_head {s['E_head_deg']['overall']:.1f} deg")
    return 0


def _paired(eps_b: list[dict], eps_a: list[dict], label: str) -> dict:
    """Run b against run a from the same starts: the paired Overall difference (b - a) with its
    95 % bootstrap interval, how far apart single episodes end (cm, deg), same stop reasons."""
    from uniwam_sim import metrics

    cmp = {m: metrics.overall_bootstrap(eps_b, eps_a, metric=m) for m in ("E_pos", "E_head")}
    pairs = list(zip(eps_b, eps_a, strict=True))
    d_pos = sorted(abs(x["pos_error_m"] - y["pos_error_m"]) * 100 for x, y in pairs)
    d_head = sorted(abs(x["head_error_rad"] - y["head_error_rad"]) * 180 / math.pi for x, y in pairs)
    return {
        f"paired_{label}": {m: {"diff": c["diff"], "diff_ci": c["diff_ci"]} for m, c in cmp.items()},
        "per_start_abs_diff": {
            "E_pos_cm": {"median": d_pos[len(d_pos) // 2], "max": d_pos[-1],
                         "starts_over_1cm": sum(d > 1.0 for d in d_pos)},
            "E_head_deg": {"median": d_head[len(d_head) // 2], "max": d_head[-1],
                           "starts_over_1deg": sum(d > 1.0 for d in d_head)}},
        "same_stop_reason": sum(x["stop_reason"] == y["stop_reason"] for x, y in pairs),
    }


if __name__ == "__main__":
    sys.exit(main())
