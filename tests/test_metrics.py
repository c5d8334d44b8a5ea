import math

import numpy as np
import pytest

from uniwam_sim import metrics
from uniwam_sim.metrics import (
    integrate_velocities,
    is_near_zero,
    overall_bootstrap,
    range_of,
    summarize,
    wilson_interval,
)


def _chunk(n_small: int, n: int = 10, big=(0.2, 0.0, 0.0), small=(0.01, 0.01, 0.01), last_small=True):
    rows = [small] * n_small + [big] * (n - n_small)
    if last_small:
        rows = [big] * (n - n_small) + [small] * n_small
    return np.array(rows, dtype=np.float32)


def test_near_zero_needs_80_percent_including_last():
    assert is_near_zero(_chunk(8))  # 80% small, last small
    assert not is_near_zero(_chunk(7))  # 70%
    assert not is_near_zero(_chunk(9, last_small=False))  # 90% small but the last is big
    assert is_near_zero(np.zeros((32, 3)))


def test_near_zero_thresholds_are_inclusive_and_per_component():
    at = np.tile([0.05, 0.0, 0.05], (5, 1))
    assert is_near_zero(at)
    assert not is_near_zero(np.tile([0.0, 0.0, 0.051], (5, 1)))  # heading over 0.05 rad
    assert not is_near_zero(np.tile([0.04, 0.04, 0.0], (5, 1)))  # norm 0.057 m > 0.05


def test_velocity_interface_integrates_displacement():
    dt = 1 / 15
    slow = np.tile([0.05, 0.0], (30, 1))  # 0.05 m/s for 2 s -> 0.1 m at the end
    assert not is_near_zero(slow, "velocity", dt=dt)
    creep = np.tile([0.02, 0.0], (15, 1))  # 2 cm in total
    assert is_near_zero(creep, "velocity", dt=dt)


def test_integrate_velocities_matches_arc():
    v, w, dt, n = 0.3, 0.5, 0.1, 20
    poses = integrate_velocities(np.tile([v, w], (n, 1)), dt)
    t = n * dt
    r = v / w
    expected = np.array([r * math.sin(w * t), r * (1 - math.cos(w * t)), w * t])
    np.testing.assert_allclose(poses[-1], expected, atol=1e-9)


def test_waypoint_chunks_are_tested_with_the_heading_the_env_executes():
    H = 10
    ahead = np.column_stack([np.linspace(0.001, 0.01, H), np.zeros(H)])
    assert is_near_zero(ahead, "waypoint")  # heading follows the path: 0
    assert is_near_zero(np.zeros((H, 2)), "waypoint")
    # 1 cm behind: tiny in position, but its path heading is a half turn the env would run
    behind = np.column_stack([np.linspace(-0.001, -0.01, H), np.zeros(H)])
    assert not is_near_zero(behind, "waypoint")
    with_heading = np.column_stack([behind, np.zeros(H)])  # (H, 3): the given heading counts
    assert is_near_zero(with_heading, "waypoint")


def test_bad_interface_and_shapes():
    with pytest.raises(KeyError, match="Valid"):
        is_near_zero(np.zeros((4, 3)), "posee")
    with pytest.raises(ValueError, match="stop token"):
        is_near_zero(np.zeros(4), "primitive")
    with pytest.raises(ValueError, match=r"\(H, 3\)"):
        is_near_zero(np.zeros((4, 2)), "pose")
    with pytest.raises(ValueError, match=r"\(H, 2\) or \(H, 3\)"):
        is_near_zero(np.zeros((4, 4)), "waypoint")


def test_ranges():
    assert range_of(0.0) == "short" and range_of(1.4999) == "short"
    assert range_of(1.5) == "mid" and range_of(3.4999) == "mid"
    assert range_of(3.5) == "long"
    with pytest.raises(ValueError):
        range_of(float("nan"))


def test_wilson_known_values():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    lo, hi = wilson_interval(40, 40)
    assert hi == 1.0 and lo == pytest.approx(0.9124, abs=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_summary_overall_is_mean_of_present_ranges():
    eps = [
        {"range": "short", "pos_error_m": 0.01, "head_error_rad": math.radians(1)},
        {"range": "short", "pos_error_m": 0.03, "head_error_rad": math.radians(3)},
        {"range": "long", "pos_error_m": 0.10, "head_error_rad": -math.radians(5)},
    ]
    s = summarize(eps)
    assert s["E_pos_cm"]["short"] == pytest.approx(2.0)
    assert s["E_pos_cm"]["mid"] is None
    assert s["E_pos_cm"]["long"] == pytest.approx(10.0)
    assert s["E_pos_cm"]["overall"] == pytest.approx(6.0)  # not the per-episode mean (4.67)
    assert s["E_head_deg"]["long"] == pytest.approx(5.0)
    assert s["counts"] == {"short": 2, "mid": 0, "long": 1, "total": 3}
    assert s["success"] is None
    s2 = summarize([dict(e, success=i == 0) for i, e in enumerate(eps)])
    assert s2["success"]["n"] == 3 and s2["success"]["rate"] == pytest.approx(1 / 3)
    assert metrics.RANGES == ("short", "mid", "long")


def _nav_records(pos_cm, seed=0):
    rng = np.random.default_rng(seed)
    ranges = ["short", "mid", "long"]
    return [{"index": i, "seed": 100 + i, "range": ranges[i % 3], "pos_error_m": p / 100.0,
             "head_error_rad": float(rng.uniform(-0.5, 0.5))} for i, p in enumerate(pos_cm)]


def test_overall_bootstrap_interval_and_paired_difference():
    rng = np.random.default_rng(0)
    base = rng.uniform(20, 300, size=60)
    a = _nav_records(base)
    shifted = _nav_records(base + 10.0)  # the same starts, every error 10 cm larger
    res = overall_bootstrap(a)
    assert res["overall"] == pytest.approx(summarize(a)["E_pos_cm"]["overall"])
    lo, hi = res["ci"]
    assert lo < res["overall"] < hi and hi - lo > 10  # 60 spread-out errors: a wide interval
    paired = overall_bootstrap(shifted, a)
    # pairing cancels the starts' spread: the difference is exactly 10 cm in every draw
    assert paired["diff"] == pytest.approx(10.0)
    assert paired["diff_ci"] == pytest.approx([10.0, 10.0])
    assert overall_bootstrap(a, seed=1)["ci"] != res["ci"]  # seeded, not fixed
    assert overall_bootstrap(a)["ci"] == res["ci"]
    few = overall_bootstrap(_nav_records(base[:9]))
    assert few["ci"][1] - few["ci"][0] > hi - lo  # fewer episodes, wider interval
    head = overall_bootstrap(a, metric="E_head")
    assert 0 <= head["ci"][0] <= head["overall"] <= head["ci"][1] <= 30


def test_overall_bootstrap_refuses_bad_input():
    a = _nav_records([10.0, 20.0, 30.0])
    other = _nav_records([10.0, 20.0, 30.0])
    other[1]["seed"] = 999
    with pytest.raises(ValueError, match="same starts"):
        overall_bootstrap(a, other)
    with pytest.raises(KeyError, match="unknown metric 'SR'"):  # UnknownNameError
        overall_bootstrap(a, metric="SR")
    with pytest.raises(ValueError, match="no episode has a range"):
        overall_bootstrap([{"range": None, "success": True}])
    with pytest.raises(ValueError, match="n_boot"):
        overall_bootstrap(a, n_boot=10)

