"""Rescore the stream study's reference rows (stand still and the scripted expert) under the
current code and compare them, episode by episode, with the committed cells.

The committed cells are read from ``benchmarks/results/stream_ablations_2026-12-14/eval_results.tar.xz``
(``eval/{zero,expert}/<task>/results.json``); each is rerun with its recorded config (task,
embodiment, episodes, seed, env options). The output says, per cell, how far E_pos / E_head
moved (max over episodes, cm / deg), how many episodes changed success, and, for those, where
the base ended in the committed and in the new run: a fault in the execution shows up here
without retraining anything.

    python benchmarks/rescore_references.py --workers 2 --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from _episodes import paired_deltas
from _machine import describe

ROOT = Path(__file__).resolve().parent.parent
ARCHIVE = ROOT / "benchmarks/results/stream_ablations_2026-12-14/eval_results.tar.xz"
ROWS = ("zero", "expert")


def _compare(old: dict, new: dict) -> dict:
    """Per-episode differences of two results dicts scored from the same starts."""
    d = paired_deltas(old, new)
    pairs = d["pairs"]
    changed = [{"index": a["index"], "range": a["range"], "success_committed": a["success"], "success_now": b["success"],
                "stop_reason_committed": a["stop_reason"], "stop_reason_now": b["stop_reason"],
                "final_pose_committed": a["final_pose"], "final_pose_now": b["final_pose"],
                "final_xy_apart_m": float(apart)}
               for (a, b), apart in zip(pairs, d["final_xy_apart_m"], strict=True) if a["success"] != b["success"]]
    return {"episodes": len(pairs), "max_dE_pos_cm": float(d["dE_pos_cm"].max()),
            "max_dE_head_deg": float(d["dE_head_deg"].max()),
            "successes_committed": sum(a["success"] for a, _ in pairs), "successes_now": sum(b["success"] for _, b in pairs),
            "E_pos_overall_committed": old["summary"]["E_pos_cm"]["overall"],
            "E_pos_overall_now": new["summary"]["E_pos_cm"]["overall"], "success_changed": changed,
            "wall_s": new["wall_s"]}


def main(argv=None) -> int:
    from uniwam_sim.evaluate import EvalConfig, evaluate
    from uniwam_sim.metrics import wilson_interval

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--work", default="runs/rescore_references", help="where the new evaluations go")
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args(argv)
    if a.workers < 1:
        p.error(f"--workers must be >= 1; got {a.workers}")
    cells, t0 = {}, time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ARCHIVE) as tar:
            tar.extractall(tmp, filter="data")
        for row in ROWS:
            for path in sorted(Path(tmp, "eval", row).glob("*/results.json")):
                old = json.loads(path.read_text())
                c = old["config"]
                cfg = EvalConfig.replay(c, workers=a.workers)
                new = evaluate(cfg, Path(a.work) / row / c["task"], progress=False)
                cells[f"{row}/{c['task']}"] = r = _compare(old, new)
                print(f"{row:6s} {c['task']:15s} max dE_pos {r['max_dE_pos_cm']:.2e} cm, max dE_head "
                      f"{r['max_dE_head_deg']:.2e} deg, successes {r['successes_committed']} -> {r['successes_now']}",
                      flush=True)
    totals = {}
    for row in ROWS:
        rs = [v for k, v in cells.items() if k.startswith(f"{row}/")]
        n = sum(r["episodes"] for r in rs)
        s_old, s_new = sum(r["successes_committed"] for r in rs), sum(r["successes_now"] for r in rs)
        totals[row] = {"episodes": n, "successes_committed": s_old, "successes_now": s_new,
                       "SR_now_wilson95": list(wilson_interval(s_new, n)),
                       "max_dE_pos_cm": max(r["max_dE_pos_cm"] for r in rs),
                       "max_dE_head_deg": max(r["max_dE_head_deg"] for r in rs)}
    out = {"benchmark": "rescore_references", "machine": describe(), "archive": str(ARCHIVE.relative_to(ROOT)),
           "totals": totals, "cells": cells, "wall_s": time.perf_counter() - t0}
    dest = Path(a.out) / "rescore_references.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp_dest = dest.with_suffix(".json.tmp")
    tmp_dest.write_text(json.dumps(out, indent=1, default=float))
    tmp_dest.replace(dest)
    print(json.dumps(totals, indent=1), f"\nwrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
