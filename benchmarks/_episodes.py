"""Episode-by-episode comparison of two evaluations scored from the same starts (shared by the
benchmarks that rescore a committed cell: rescore_references, stream_cell_paths)."""

import numpy as np


def paired_deltas(first: dict, second: dict) -> dict:
    """``first`` and ``second`` are results dicts (``evaluate``'s) of the same episodes. ->
    {"pairs": [(episode of first, episode of second)], "dE_pos_cm", "dE_head_deg": |difference|
    per episode, "final_xy_apart_m": distance between the two final base positions}. Raises
    ValueError where the i-th episodes are not the same start (index and seed)."""
    pairs = list(zip(first["episodes"], second["episodes"], strict=True))
    for a, b in pairs:
        if (a["index"], a["seed"]) != (b["index"], b["seed"]):
            raise ValueError(f"episode {a['index']} (seed {a['seed']}) is paired with {b['index']} ({b['seed']})")
    return {
        "pairs": pairs,
        "dE_pos_cm": np.array([abs(a["E_pos_cm"] - b["E_pos_cm"]) for a, b in pairs]),
        "dE_head_deg": np.array([abs(a["E_head_deg"] - b["E_head_deg"]) for a, b in pairs]),
        "final_xy_apart_m": np.array([np.hypot(*np.subtract(a["final_pose"][:2], b["final_pose"][:2]))
                                      for a, b in pairs]),
    }
