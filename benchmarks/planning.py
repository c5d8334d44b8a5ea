"""A* cost on a 200 x 200 grid (goal: < 50 ms for a corner-to-corner search), the speed bound
that tests/test_planning.py used to time inside the test suite.

The map is random with 80 % free cells (seed 0), from (0, 0) to (199, 199), 8-connected; the best
of ``--repeats`` calls is reported, on one core. Writes ``benchmarks/results/planning.json``.

    python benchmarks/planning.py [--repeats 5] [--out benchmarks/results/planning.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from _machine import describe

from uniwam_sim.planning import astar

GOAL_MS = 50.0


def grid(n: int = 200, seed: int = 0) -> np.ndarray:
    """The test suite's map: True = free, connected at this density."""
    m = np.random.default_rng(seed).random((n, n)) > 0.2
    m[0, 0] = m[n - 1, n - 1] = True
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "planning.json"))
    a = p.parse_args(argv)
    if a.repeats < 1:
        raise ValueError(f"--repeats must be >= 1; got {a.repeats}")
    m = grid()
    times = []
    for _ in range(a.repeats):
        t = time.perf_counter()
        path = astar(m, (0, 0), (199, 199))
        times.append((time.perf_counter() - t) * 1e3)
    if path is None:
        raise RuntimeError("A* found no path on the benchmark map")
    res = {"what": "astar, 200x200 random map (80 % free, seed 0), (0,0) -> (199,199)",
           "best_ms": min(times), "median_ms": float(np.median(times)), "repeats": a.repeats,
           "path_cells": len(path), "goal_ms": GOAL_MS, "meets_goal": min(times) < GOAL_MS,
           "machine": describe(numpy=np.__version__),
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    print(json.dumps(res, indent=1))
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(res, f, indent=1)
    os.replace(tmp, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
