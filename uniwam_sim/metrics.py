"""MAP-Bench protocol: the near-zero stop rule, E_pos / E_head by range, Wilson intervals.

Report, "Metrics and evaluation": a chunk is near zero when at least 80% of its relative poses,
including the last, have ||(x, y)|| <= 0.05 m and |theta| <= 0.05 rad. Velocity chunks are
tested on the displacement integrated over the chunk. Ranges by initial distance to the MAP:
short < 1.5 m, mid 1.5-3.5 m, long >= 3.5 m; Overall is the mean of the ranges present.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from .errors import check_name
from .se2 import waypoints_to_poses

__all__ = [
    "POS_TOL_M",
    "HEAD_TOL_RAD",
    "RANGES",
    "integrate_velocities",
    "is_near_zero",
    "range_of",
    "summarize",
    "overall_bootstrap",
    "wilson_interval",
]

POS_TOL_M = 0.05
HEAD_TOL_RAD = 0.05
NEAR_ZERO_FRACTION = 0.8
RANGES = ("short", "mid", "long")
RANGE_EDGES_M = (1.5, 3.5)
INTERFACES = ("pose", "velocity", "primitive", "waypoint")


def integrate_velocities(chunk, dt: float) -> np.ndarray:
    """Integrate a (H, 2) chunk of body velocities (v m/s, omega rad/s), each held for ``dt``
    seconds, into (H, 3) poses relative to the chunk start (exact unicycle arcs)."""
    chunk = np.asarray(chunk, dtype=np.float64)
    if chunk.ndim != 2 or chunk.shape[1] != 2:
        raise ValueError(f"velocity chunk must have shape (H, 2) = (v, omega); got {chunk.shape}")
    poses = np.zeros((len(chunk), 3))
    x = y = th = 0.0
    for k, (v, w) in enumerate(chunk):
        if abs(w) < 1e-9:
            x += v * dt * math.cos(th)
            y += v * dt * math.sin(th)
        else:
            x += v / w * (math.sin(th + w * dt) - math.sin(th))
            y += -v / w * (math.cos(th + w * dt) - math.cos(th))
        th += w * dt
        poses[k] = (x, y, th)
    return poses


def is_near_zero(chunk, interface: str = "pose", *, dt: float = 1.0 / 15.0) -> bool:
    """The report's near-zero test for one predicted chunk.

    ``interface="pose"``: (H, 3) relative poses (dx, dy, dtheta) w.r.t. the chunk-start pose.
    ``interface="velocity"``: (H, 2) body velocities, integrated over ``dt`` [s] per step first.
    ``interface="waypoint"``: (H, 2) or (H, 3) relative positions; a missing heading follows the
    path, as the env executes it (:func:`uniwam_sim.se2.waypoints_to_poses`), so a small step
    backwards counts as the half turn it commands.
    Primitive interfaces stop on their stop token instead and are rejected here.
    """
    check_name("action interface", interface, INTERFACES)
    if interface == "primitive":
        raise ValueError("primitive interfaces stop at their stop token, not by the near-zero rule")
    if interface == "velocity":
        poses = integrate_velocities(chunk, dt)
    else:
        poses = np.asarray(chunk, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] not in ((3,) if interface == "pose" else (2, 3)):
            want = "(H, 3)" if interface == "pose" else "(H, 2) or (H, 3)"
            raise ValueError(f"{interface} chunk must have shape {want}; got {poses.shape}")
        if poses.shape[1] == 2:
            poses = waypoints_to_poses(poses)
    if len(poses) == 0:
        raise ValueError("empty chunk: H must be >= 1")
    small = (np.hypot(poses[:, 0], poses[:, 1]) <= POS_TOL_M) & (np.abs(poses[:, 2]) <= HEAD_TOL_RAD)
    return bool(small[-1] and small.mean() >= NEAR_ZERO_FRACTION)


def range_of(start_distance_m: float) -> str:
    """'short' (< 1.5 m), 'mid' (1.5-3.5 m) or 'long' (>= 3.5 m)."""
    if not math.isfinite(start_distance_m) or start_distance_m < 0:
        raise ValueError(f"start distance must be a finite non-negative number; got {start_distance_m}")
    if start_distance_m < RANGE_EDGES_M[0]:
        return "short"
    return "mid" if start_distance_m < RANGE_EDGES_M[1] else "long"


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion, as fractions in [0, 1]."""
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials; got successes={successes}, trials={trials}")
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(episodes: Iterable[Mapping]) -> dict:
    """Summary over episode records with keys ``range``, ``pos_error_m``, ``head_error_rad`` and
    optionally ``success`` (bool or None). Records without a range (fixed-base manipulation)
    count towards the success rate only.

    Returns ``{"E_pos_cm": {short, mid, long, overall}, "E_head_deg": {...}, "counts": {...},
    "success": {"rate", "ci95", "n"} or None}``; a range without episodes is None, and
    overall is the mean of the ranges present (the report's "Overall").
    """
    episodes = list(episodes)
    pos = _errors_by_range(episodes, "E_pos")  # fixed-base manipulation: success only
    head = _errors_by_range(episodes, "E_head")

    def by_range(values: dict[str, np.ndarray]) -> dict:
        out = {r: (float(np.mean(v)) if len(v) else None) for r, v in values.items()}
        present = [out[r] for r in RANGES if out[r] is not None]
        out["overall"] = float(np.mean(present)) if present else None
        return out

    flags = [bool(ep["success"]) for ep in episodes if ep.get("success") is not None]
    success = None
    if flags:
        lo, hi = wilson_interval(sum(flags), len(flags))
        success = {"rate": sum(flags) / len(flags), "ci95": [lo, hi], "n": len(flags)}
    return {
        "E_pos_cm": by_range(pos),
        "E_head_deg": by_range(head),
        "counts": {r: len(pos[r]) for r in RANGES} | {"total": len(episodes)},
        "success": success,
    }


def _errors_by_range(episodes, metric: str) -> dict[str, np.ndarray]:
    """{range: (n,) errors} in cm ("E_pos") or degrees ("E_head") of the ranged episodes."""
    out: dict[str, list[float]] = {r: [] for r in RANGES}
    for ep in episodes:
        if ep.get("range") is None or ep.get("pos_error_m") is None:
            continue
        r = check_name("range", ep["range"], RANGES)
        if metric == "E_pos":
            out[r].append(float(ep["pos_error_m"]) * 100.0)
        else:
            out[r].append(math.degrees(abs(float(ep["head_error_rad"]))))
    return {r: np.asarray(v) for r, v in out.items()}


def overall_bootstrap(episodes: Iterable[Mapping], reference: Iterable[Mapping] | None = None, *,
                      metric: str = "E_pos", n_boot: int = 4000, seed: int = 0,
                      level: float = 0.95) -> dict:
    """Bootstrap interval of the Overall error (mean of the range means), resampling episodes
    within each range so every draw keeps the range counts.

    With ``reference`` (another policy's records from the *same* starts, in the same order: the
    evaluator's episode ``index``), also the paired interval of Overall(episodes) -
    Overall(reference): each draw resamples episode indices and takes both policies' errors at
    them, so the shared difficulty of a start cancels. Units: cm (``E_pos``) or degrees
    (``E_head``). Returns ``{"overall", "ci", "diff", "diff_ci"}`` (diff keys only with a
    reference).
    """
    check_name("metric", metric, ("E_pos", "E_head"))
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1); got {level}")
    if n_boot < 100:
        raise ValueError(f"n_boot must be >= 100 for a stable interval; got {n_boot}")
    episodes = list(episodes)
    a = _errors_by_range(episodes, metric)
    present = [r for r in RANGES if len(a[r])]
    if not present:
        raise ValueError("no episode has a range and a position error (navigation episodes needed)")
    b = None
    if reference is not None:
        reference = list(reference)
        ka = [(ep.get("index"), ep.get("seed")) for ep in episodes]
        kb = [(ep.get("index"), ep.get("seed")) for ep in reference]
        if ka != kb:
            raise ValueError("paired intervals need the reference evaluated from the same starts "
                             "in the same order (episode index and seed differ)")
        b = _errors_by_range(reference, metric)
    rng = np.random.default_rng(seed)
    draws = {r: rng.integers(0, len(a[r]), size=(n_boot, len(a[r]))) for r in present}

    def overall(x, idx=None):
        return np.mean([x[r][idx[r]].mean(-1) if idx else x[r].mean() for r in present], 0)

    lo_q, hi_q = 50 * (1 - level), 50 * (1 + level)
    boot = overall(a, draws)  # (n_boot,)
    out = {"overall": float(overall(a)), "ci": [float(np.percentile(boot, lo_q)),
                                                float(np.percentile(boot, hi_q))]}
    if b is not None:
        d = boot - overall(b, draws)
        out["diff"] = float(overall(a) - overall(b))
        out["diff_ci"] = [float(np.percentile(d, lo_q)), float(np.percentile(d, hi_q))]
    return out

