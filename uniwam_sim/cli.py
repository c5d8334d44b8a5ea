"""``uniwam-sim <verb>``: the one command-line entry point."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main"]

# Modules that add their own verbs: each defines ``register(subparsers)`` and sets ``fn`` on its
# parsers (``fn(args) -> int``). A plugin whose module does not exist is skipped.
PLUGINS = ("uniwam_sim.mapdata.cli", "uniwam_sim.reports", "uniwam_sim.datagen.cli")


def _eval(args) -> int:
    from . import embodiments
    from .errors import check_name
    from .evaluate import EvalConfig, evaluate, results_table
    from .policies import resolve
    from .registry import task_ids

    # Fail fast on bad names, before any work starts.
    check_name("task", args.task, task_ids())
    embodiments.load(args.embodiment)
    if args.policy != "expert":  # task experts are built with their env by the evaluator
        resolve(args.policy, task=args.task, mode=args.policy_mode)
    video = tuple(range(args.videos))
    cfg = EvalConfig(task=args.task, embodiment=args.embodiment, policy=args.policy, episodes=args.episodes,
                     seed=args.seed, workers=args.workers, render_quality=args.render_quality,
                     execute_steps=args.execute_steps, video_episodes=video, record=args.record, device=args.device,
                     policy_mode=args.policy_mode, ray=args.ray)
    initial_configs = None
    if args.replay:
        from .reports import load_run

        eps = load_run(args.replay)["episodes"]
        if len(eps) < args.episodes:
            raise ValueError(f"--replay {args.replay} holds {len(eps)} episodes; asked for --episodes {args.episodes}")
        initial_configs = [e["initial_config"] for e in eps[: args.episodes]]
    results = evaluate(cfg, args.out, progress=not args.quiet, initial_configs=initial_configs)
    print()
    print(results_table([(args.policy, results["summary"])]))
    print(f"\nwrote {args.out}/results.json, results.md, trajectories.png" + (", episode_0000_nav.mp4" if video else ""))
    return 0


def _tasks(args) -> int:
    from .registry import task_table

    rows = task_table()
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            print(f"{r['id']:<24} {r['embodiment']:<20} {r['category']}")
    return 0


def _serve(args) -> int:
    from .policies import resolve
    from .remote import PolicyServer

    resolve(args.policy)  # fail fast
    server = PolicyServer(lambda: resolve(args.policy, device=args.device), host=args.host, port=args.port,
                          max_message_bytes=args.max_message_mb * 1024 * 1024)
    server.start()
    print(f"serving policy {args.policy!r} on ws://{server.host}:{server.port} (GET /healthz); Ctrl-C stops", flush=True)
    try:
        server._thread.join()
    except KeyboardInterrupt:
        server.stop()
    return 0


def _train(argv: list[str]) -> int:
    try:
        from uniwam_policy.train import main as train_main
    except ImportError as e:
        print(f"uniwam-sim train needs the policy package and torch: {e}", file=sys.stderr)
        return 2
    return int(train_main(argv) or 0)


def build_parser() -> argparse.ArgumentParser:
    from .render import RENDER_QUALITY, RENDER_QUALITY_HELP

    p = argparse.ArgumentParser(prog="uniwam-sim", description="MuJoCo testbed for UniWAM and MAP navigation")
    sub = p.add_subparsers(dest="verb", required=True)

    e = sub.add_parser("eval", help="closed-loop evaluation with the MAP-Bench protocol")
    e.add_argument("--task", default="map-nav")
    e.add_argument("--embodiment", default="cobot_magic")
    e.add_argument("--policy", default="expert", help="expert | zero | <checkpoint dir> | ws://host:port")
    e.add_argument("--episodes", type=int, default=30)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--workers", type=int, default=1, help="local processes (or Ray actors with --ray)")
    e.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="spread episodes over a Ray cluster (ADDRESS as for ray.init; 'local' starts one)")
    e.add_argument("--out", default="runs/eval")
    e.add_argument("--render-quality", default="fast", choices=list(RENDER_QUALITY),
                   help=RENDER_QUALITY_HELP)
    e.add_argument("--execute-steps", type=int, default=16, help="waypoints executed per chunk")
    e.add_argument("--videos", type=int, default=1, help="how many episodes get an MP4 of the nav camera")
    e.add_argument("--record", action="store_true", help="write one MCAP per episode under OUT/episodes")
    e.add_argument("--replay", metavar="RUN_DIR", default=None,
                   help="replay the initial configurations recorded in an earlier run's results.json")
    e.add_argument("--device", default="cpu", help="torch device for checkpoint policies")
    e.add_argument("--policy-mode", default="eager",
                   help="sampler of a checkpoint policy: eager; on CUDA cudagraph (one CUDA graph per "
                        "call: the same numbers, far less launch overhead) and the compiled modes of "
                        "uniwam_policy.inference.MODES; on CPU compilefull (policy calls about 1.2x faster "
                        "after about a minute of compilation per worker; worth it for long runs only)")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(fn=_eval)

    s = sub.add_parser("serve", help="serve a policy over websocket (openpi wire format)")
    s.add_argument("--policy", default="expert", help="expert | zero | <checkpoint dir>")
    s.add_argument("--host", default="127.0.0.1", help="bind address (loopback by default)")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--max-message-mb", type=int, default=32)
    s.add_argument("--device", default="cpu")
    s.set_defaults(fn=_serve)

    t = sub.add_parser("tasks", help="list tasks")
    t.add_argument("--json", action="store_true")
    t.set_defaults(fn=_tasks)

    sub.add_parser("train", help="train UniWAM (see `uniwam-sim train --help`)", add_help=False)
    import importlib

    for name in PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name and name.startswith(e.name):  # the plugin module itself is absent
                continue
            raise
        module.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["train"]:
        return _train(argv[1:])
    args = build_parser().parse_args(argv)
    from .errors import UniwamError

    try:
        return args.fn(args)
    except (UniwamError, ValueError, FileNotFoundError) as e:
        print(f"uniwam-sim {args.verb}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
