"""Simulation throughput of the map-nav env on the Cobot Magic (one core).

Measures, in one process:
- env ticks/s (base control + 16 physics substeps, no rendering) and chunk steps/s with
  observation rendering (4 cameras at 384x320);
- renders/s through the harness (``MobileEnv.render_images``) and through a bare
  ``mujoco.Renderer`` on the same model and cameras, and their ratio (goal: <= 1.15).

Run: ``taskset -c 0 python benchmarks/sim_throughput.py`` (pins itself to core 0 when it can).
Writes ``benchmarks/results/sim_throughput.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from _machine import describe


def best_rate(fn, n: int, repeats: int = 3) -> float:
    """Calls per second of ``fn``: best of ``repeats`` runs of ``n`` calls (least disturbed)."""
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        rates.append(n / (time.perf_counter() - t))
    return max(rates)


def main() -> int:
    from uniwam_sim.render import RENDER_QUALITY  # sets MUJOCO_GL=egl before mujoco loads

    ap = argparse.ArgumentParser()
    ap.add_argument("--quality", default="fast", choices=list(RENDER_QUALITY))
    ap.add_argument("--renders", type=int, default=100, help="4-camera observations per timing run")
    ap.add_argument("--out", default=None,
                    help="default results/sim_throughput.json (fast) or results/sim_throughput_QUALITY.json")
    args = ap.parse_args()
    if args.out is None:
        name = "sim_throughput.json" if args.quality == "fast" else f"sim_throughput_{args.quality}.json"
        args.out = str(Path(__file__).parent / "results" / name)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    import mujoco

    import uniwam_sim

    env = uniwam_sim.make("map-nav", seed=0, render_quality=args.quality)
    env.reset(seed=1, options={"range": "long"})
    cams = list(env._cameras.values())
    d, m = env.data, env.model

    # Physics + control only: hold a gentle arc so the base really moves.
    ref_pose = env.base_pose

    def tick():
        env.controller.hold_velocity(0.05, 0.05)
        env._tick()

    ticks_per_s = best_rate(tick, 150)
    env._place_robot(ref_pose)

    if not env.renderer.quality.multisample:  # as the harness makes its context (render.Renderer)
        m.vis.quality.offsamples = 0
    bare = mujoco.Renderer(m, height=320, width=384)
    bare.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = env.renderer.quality.shadows
    bare.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = env.renderer.quality.reflections
    bare.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    def bare_obs():
        out = {}
        for c in cams:
            bare.update_scene(d, camera=c)
            out[c] = bare.render()
        return out

    # Alternate the two (A B A B ...) so that load from other processes hits both alike.
    harness_rates, bare_rates = [], []
    for _ in range(4):
        harness_rates.append(best_rate(env.render_images, args.renders, repeats=1))
        bare_rates.append(best_rate(bare_obs, args.renders, repeats=1))
    harness, bare_rate = max(harness_rates), max(bare_rates)
    # Ratio of the bare renderer's rate to the harness's: 1.0 means no harness overhead.
    ratio = bare_rate / harness

    zero = {"nav": np.zeros((32, 3), np.float32)}

    def chunk_step():
        env.step(zero)
        if env.ticks > env.max_ticks - 20:
            env.ticks = 0

    chunk_rate = best_rate(chunk_step, 20)
    res = {
        "benchmark": "sim_throughput",
        "embodiment": "cobot_magic",
        "render_quality": args.quality,
        "image": "384x320",
        "cameras": len(cams),
        "env_ticks_per_s": round(ticks_per_s, 1),
        "physics_steps_per_s": round(ticks_per_s * env.substeps, 1),
        "chunk_steps_per_s": round(chunk_rate, 2),
        "chunk": "16 executed ticks + a 4-camera observation",
        "harness_obs_per_s": round(harness, 2),
        "harness_renders_per_s": round(harness * len(cams), 1),
        "bare_obs_per_s": round(bare_rate, 2),
        "bare_renders_per_s": round(bare_rate * len(cams), 1),
        "overhead_ratio": round(ratio, 3),
        "goal_overhead_ratio": 1.15,
        "machine": describe(),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(json.dumps(res, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    bare.close()
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
