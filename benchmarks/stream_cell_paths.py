"""How far does the scoring path move a stream-study cell? One trained arm's cell, scored on the
GPU machine from its fp32 checkpoint (CUDA sampler), is scored again here from the bf16 pack on
the CPU (eager sampler), from the same starts, and compared episode by episode.

The stream table mixes the two paths: the arms whose packs came back first are scored on the VM,
the others on the device (``docs/results.md``). This measures what that mix costs on one cell.

    python benchmarks/stream_cell_paths.py --cell ROOT/d_mixed_independent/mm-storage-box/results.json \
        --checkpoint ROOT/ckpt/d_mixed_independent --workers 2 --out benchmarks/results

Writes ``OUT/stream_cell_paths.json``: per-episode |dE_pos| (cm), |dE_head| (deg), the distance
between the two final base positions (m), stop reasons and successes, the paired Overall
difference with its bootstrap interval (this path minus the other), and both machines.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _episodes import paired_deltas
from _machine import describe


def compare(other: dict, here: dict) -> dict:
    """Episode-by-episode differences of two results dicts scored from the same starts."""
    from uniwam_sim import metrics

    d = paired_deltas(other, here)
    pairs, d_pos, d_head, apart = d["pairs"], d["dE_pos_cm"], d["dE_head_deg"], d["final_xy_apart_m"]
    paired = {m: metrics.overall_bootstrap(here["episodes"], other["episodes"], metric=m) for m in ("E_pos", "E_head")}
    return {
        "episodes": len(pairs),
        "abs_dE_pos_cm": {"median": float(np.median(d_pos)), "max": float(d_pos.max())},
        "abs_dE_head_deg": {"median": float(np.median(d_head)), "max": float(d_head.max())},
        "final_xy_apart_m": {"median": float(np.median(apart)), "max": float(apart.max()),
                             "over_1cm": int((apart > 0.01).sum())},
        "same_stop_reason": sum(a["stop_reason"] == b["stop_reason"] for a, b in pairs),
        "successes": {"other": sum(bool(a["success"]) for a, _ in pairs), "here": sum(bool(b["success"]) for _, b in pairs)},
        "overall_here_minus_other": {m: {"diff": v["diff"], "diff_ci": v["diff_ci"]} for m, v in paired.items()},
        "E_pos_overall": {"other": other["summary"]["E_pos_cm"]["overall"], "here": here["summary"]["E_pos_cm"]["overall"]},
        "E_head_overall": {"other": other["summary"]["E_head_deg"]["overall"], "here": here["summary"]["E_head_deg"]["overall"]},
    }


def main(argv=None) -> int:
    from uniwam_sim.evaluate import EvalConfig, evaluate
    from uniwam_sim.fileio import write_text_atomic

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cell", required=True, help="results.json of the cell scored on the other path")
    p.add_argument("--checkpoint", required=True, help="the same arm's checkpoint here (the unpacked bf16 pack)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--work", default="runs/stream_cell_paths", help="where this path's evaluation goes")
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args(argv)
    if a.workers < 1:
        p.error(f"--workers must be >= 1; got {a.workers}")
    if not Path(a.checkpoint, "train_state.json").is_file():
        p.error(f"--checkpoint {a.checkpoint!r} holds no checkpoint (train_state.json missing)")
    other = json.loads(Path(a.cell).read_text())
    c = other["config"]
    cfg = EvalConfig.replay(c, policy=a.checkpoint, workers=a.workers, device=a.device)
    t0 = time.perf_counter()
    here = evaluate(cfg, Path(a.work) / c["task"], progress=True)
    out = {"benchmark": "stream_cell_paths", "task": c["task"], "checkpoint": a.checkpoint,
           "other": {"cell": a.cell, "device": c["device"], "policy_mode": c.get("policy_mode"),
                     "machine": other.get("machine"), "wall_s": other.get("wall_s")},
           "here": {"device": a.device, "policy_mode": cfg.policy_mode, "machine": describe(), "wall_s": here.get("wall_s")},
           "comparison": compare(other, here), "wall_s": time.perf_counter() - t0}
    dest = Path(a.out) / "stream_cell_paths.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(dest, json.dumps(out, indent=1, default=float))
    print(json.dumps(out["comparison"], indent=1), f"\nwrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
