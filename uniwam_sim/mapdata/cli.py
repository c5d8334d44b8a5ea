"""``uniwam-sim mapdata`` and ``uniwam-sim bench build``: registered by :mod:`uniwam_sim.cli`.

Usage::

    # 4 procedural scenes x 3 targets x 4 episodes, 2 local worker processes, with pictures
    uniwam-sim mapdata --scenes 4 --targets-per-scene 3 --episodes-per-target 4 --seed 0 \
        --workers 2 --out runs/mapdata --plots
    # killed? rerun the same command: finished episodes are kept (sha256), the rest redone
    # your own meshes: one JSON per scene (see uniwam_sim.mapdata.importer)
    uniwam-sim mapdata --scenes 1 --scene-file my_flat.json --out runs/flat
    # a Ray cluster instead of local processes (the output directory must be shared)
    uniwam-sim mapdata ... --ray ray://head:10001
    # MAP-Bench splits
    uniwam-sim bench build --data runs/mapdata --out runs/bench --seed 0 --bench-targets 8
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["register"]


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like 384x320; got {text!r}") from None
    return w, h


def _mapdata(args) -> int:
    import dataclasses

    from ..errors import check_name
    from .generate import PRESETS, generate

    base = PRESETS[check_name("mapdata preset", args.preset, PRESETS)]
    given = {"scenes": args.scenes, "targets_per_scene": args.targets_per_scene,
             "episodes_per_target": args.episodes_per_target, "seed": args.seed, "embodiment": args.embodiment,
             "image_size": args.image_size, "cameras": tuple(args.cameras.split(",")) if args.cameras else None,
             "render_quality": args.render_quality, "feasibility": args.feasibility, "n_rooms": args.rooms,
             "scene_files": tuple(str(Path(f).resolve()) for f in args.scene_file) if args.scene_file else None}
    cfg = dataclasses.replace(base, **{k: v for k, v in given.items() if v is not None})
    summary = generate(cfg, args.out, workers=args.workers, progress=not args.quiet, ray_address=args.ray)
    if args.plots:
        from .plots import plot_dataset

        summary["plots"] = plot_dataset(args.out)
    print(json.dumps({k: v for k, v in summary.items() if k != "timers"}))
    return 0


def _bench_build(args) -> int:
    from .bench import BenchConfig, build_bench

    cfg = BenchConfig(seed=args.seed, r_p=args.r_p, r_theta=args.r_theta, eval_fraction=args.eval_fraction,
                      bench_targets=args.bench_targets)
    meta = build_bench(args.data, args.out, cfg)
    print(json.dumps(meta["counts"]))
    return 0


def register(sub) -> None:
    from ..render import RENDER_QUALITY, RENDER_QUALITY_HELP
    from .feasibility import BACKENDS, DEFAULT_BACKEND

    m = sub.add_parser("mapdata", help="generate MAP-Data episodes (S1-S3), resumable and deterministic")
    m.add_argument("--preset", default="default", help="named GenConfig preset (default, debug); flags override it")
    m.add_argument("--scenes", type=int, default=None, help="default 4")
    m.add_argument("--targets-per-scene", type=int, default=None, help="default 3")
    m.add_argument("--episodes-per-target", type=int, default=None, help="default 4")
    m.add_argument("--seed", type=int, default=None, help="default 0")
    m.add_argument("--workers", type=int, default=1, help="local processes (spawn)")
    m.add_argument("--ray", default=None, metavar="ADDRESS", help="run scenes on a Ray cluster (needs ray)")
    m.add_argument("--out", required=True)
    m.add_argument("--embodiment", default=None, help="default cobot_magic")
    m.add_argument("--image-size", type=_size, default=None, help="WIDTHxHEIGHT (default 384x320)")
    m.add_argument("--cameras", default=None, help="comma-separated roles to record, nav included (default nav)")
    m.add_argument("--render-quality", default=None, choices=list(RENDER_QUALITY),
                   help=RENDER_QUALITY_HELP + " (default fast)")
    m.add_argument("--feasibility", default=None, choices=BACKENDS,
                   help=f"batched tracking check backend (default {DEFAULT_BACKEND})")
    m.add_argument("--rooms", type=int, default=None, help="rooms per procedural scene (default: 2-3)")
    m.add_argument("--scene-file", action="append", help="importer JSON (repeat); replaces procedural scenes")
    m.add_argument("--plots", action="store_true", help="write top-down and overlay pictures under OUT/plots")
    m.add_argument("--quiet", action="store_true")
    m.set_defaults(fn=_mapdata)

    b = sub.add_parser("bench", help="MAP-Bench tools")
    bsub = b.add_subparsers(dest="bench_verb", required=True)
    bb = bsub.add_parser("build", help="split episodes into MAP-Bench train/eval by SE(2) pose clusters")
    bb.add_argument("--data", required=True, help="a mapdata output directory (manifest.jsonl)")
    bb.add_argument("--out", required=True)
    bb.add_argument("--seed", type=int, default=0)
    bb.add_argument("--r-p", type=float, default=0.5, help="spatial clustering scale r_p, metres")
    bb.add_argument("--r-theta", type=float, default=0.5236, help="angular clustering scale r_theta, radians")
    bb.add_argument("--eval-fraction", type=float, default=0.3)
    bb.add_argument("--bench-targets", type=int, default=None,
                    help="how many targets form the benchmark (default: all); the others are 'rest'")
    bb.set_defaults(fn=_bench_build)
