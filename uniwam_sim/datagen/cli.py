"""CLI verbs: ``demos``, ``label-eef``, ``export {npz,lerobot}`` (a plugin of :mod:`uniwam_sim.cli`)."""

from __future__ import annotations

__all__ = ["register"]


def _demos(args) -> int:
    from .demos import DemoConfig, generate

    cfg = DemoConfig(task=args.task, episodes=args.episodes, seed=args.seed, workers=args.workers, out=args.out,
                     success_only=args.success_only, image_size=(args.width, args.height), image_format=args.image_format,
                     max_ticks=args.max_ticks, range=args.range, render_quality=args.render_quality)
    rows = generate(cfg, progress=not args.quiet)
    ok = sum(r["success"] for r in rows)
    print(f"{len(rows)} episodes in {args.out}/manifest.jsonl, {ok} successful")
    return 0


def _label(args) -> int:
    from .labels import LabelParams, label_dataset

    params = LabelParams(stride=args.stride, eta_in=args.eta_in, eta_out=args.eta_out, n_gap=args.n_gap, n_run=args.n_run)
    s = label_dataset(args.data, params, workers=args.workers, progress=not args.quiet)
    print(f"labelled {s['episodes']} episodes; complete")
    return 0


def _export(args) -> int:
    from .export import ExportError, export_lerobot, export_npz

    if args.format == "lerobot":
        out = export_lerobot(args.data, args.out)
        print(f"wrote LeRobotDataset v3 at {out}")
    else:
        hw = None
        if args.canvas_height or args.canvas_width:
            if not (args.canvas_height and args.canvas_width):
                raise ExportError("give both --canvas-height and --canvas-width (the model's tokenizer canvas_hw)")
            hw = (args.canvas_height, args.canvas_width)
        paths = export_npz(args.data, args.out, canvas_hw=hw, workers=args.workers)
        nav = sum(p.name.endswith(".nav.npz") for p in paths)
        print(f"wrote {len(paths)} npz episodes to {args.out} ({len(paths) - nav} manip, {nav} nav)")
    return 0


def register(sub) -> None:
    from ..render import RENDER_QUALITY, RENDER_QUALITY_HELP

    d = sub.add_parser("demos", help="scripted-expert demonstrations: one MCAP per episode + manifest.jsonl")
    d.add_argument("--task", required=True)
    d.add_argument("--episodes", type=int, default=10)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--workers", type=int, default=1)
    d.add_argument("--out", default="runs/demos")
    d.add_argument("--success-only", action="store_true", help="keep successful episodes only (retries other seeds)")
    d.add_argument("--width", type=int, default=384)
    d.add_argument("--height", type=int, default=320)
    d.add_argument("--image-format", choices=["jpeg", "png"], default="jpeg",
                   help="codec of every camera image (png: lossless, several times larger)")
    d.add_argument("--max-ticks", type=int, default=None, help="end each episode after this many ticks (smoke runs)")
    d.add_argument("--range", choices=["short", "mid", "long"], default=None,
                   help="mobile tasks: start-distance range of the navigation part (default: any)")
    d.add_argument("--render-quality", default="fast", choices=list(RENDER_QUALITY),
                   help=RENDER_QUALITY_HELP)
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(fn=_demos)

    lab = sub.add_parser("label-eef", help="EEF image-track labels (report Alg. 1-3)")
    lab.add_argument("--data", required=True)
    lab.add_argument("--workers", type=int, default=1)
    lab.add_argument("--stride", type=int, default=1)
    lab.add_argument("--eta-in", type=float, default=0.3)
    lab.add_argument("--eta-out", type=float, default=0.1)
    lab.add_argument("--n-gap", type=int, default=3)
    lab.add_argument("--n-run", type=int, default=3)
    lab.add_argument("--quiet", action="store_true")
    lab.set_defaults(fn=_label)

    e = sub.add_parser("export", help="export labelled demos")
    e.add_argument("format", choices=["lerobot", "npz"])
    e.add_argument("--data", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--canvas-height", type=int, default=0,
                   help="npz: canvas height (default: the recorded image height); match the model's canvas_hw")
    e.add_argument("--canvas-width", type=int, default=0, help="npz: canvas width (default: the recorded image width)")
    e.add_argument("--workers", type=int, default=1, help="npz: episodes exported in this many processes")
    e.set_defaults(fn=_export)
