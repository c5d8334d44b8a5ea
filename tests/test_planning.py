import math

import numpy as np
import pytest

from uniwam_sim import planning
from uniwam_sim.occupancy import navigable, rasterize
from uniwam_sim.planning import (
    PlanningError,
    astar,
    bezier,
    bezier_tangent,
    path_curvature,
    path_length,
    plan_path,
    time_parameterize,
)

RES = 0.05


def _cells_ok(nav, path, origin=(0.0, 0.0)):
    rows = np.floor((path[:, 1] - origin[1]) / RES).astype(int)
    cols = np.floor((path[:, 0] - origin[0]) / RES).astype(int)
    inside = (rows >= 0) & (rows < nav.shape[0]) & (cols >= 0) & (cols < nav.shape[1])
    return inside.all() and nav[rows, cols].all()


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _angle_diff(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@pytest.fixture(scope="module")
def empty_room():
    g = rasterize((6.0, 6.0), (0.0, 0.0), RES)
    return navigable(g, 0.3)


@pytest.fixture(scope="module")
def wall_room():
    # 8 m x 8 m room with a wall x in [3.9, 4.1], y in [1.5, 6.5] and a round table.
    g = rasterize((8.0, 8.0), (0.0, 0.0), RES, boxes=[(4.0, 4.0, 0.0, 0.1, 2.5)],
                  circles=[(2.0, 6.0, 0.5)])
    return navigable(g, 0.3)


def test_bezier_endpoint_and_tangent_conditions():
    c = [np.array(p, float) for p in ((0.0, 0.0), (1.0, 2.0), (3.0, 2.5), (4.0, 0.5))]
    q = bezier(*c, np.array([0.0, 1.0]))
    np.testing.assert_allclose(q[0], c[0])
    np.testing.assert_allclose(q[1], c[3])
    d = bezier_tangent(*c, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(d[0], 3 * (c[1] - c[0]))
    np.testing.assert_allclose(d[2], 3 * (c[3] - c[2]))
    # Tangent matches a central finite difference.
    h = 1e-6
    fd = (bezier(*c, 0.5 + h) - bezier(*c, 0.5 - h)) / (2 * h)
    np.testing.assert_allclose(d[1], fd[0], rtol=1e-6)
    # Numerical directions at the ends.
    q_eps = bezier(*c, np.array([1e-6, 1 - 1e-6]))
    v0, v1 = q_eps[0] - c[0], c[3] - q_eps[1]
    for v, ref in ((v0, c[1] - c[0]), (v1, c[3] - c[2])):
        cos = v @ ref / np.linalg.norm(v) / np.linalg.norm(ref)
        assert cos > 1 - 1e-9
    assert bezier(*c, 0.3).shape == (1, 2)


def test_astar_basic_and_no_corner_cutting():
    m = np.ones((5, 5), dtype=bool)
    p = astar(m, (0, 0), (4, 4))
    assert p[0] == (0, 0) and p[-1] == (4, 4) and len(p) == 5
    # Two diagonal-touching blocked cells: the diagonal gap may not be cut.
    m = np.ones((3, 3), dtype=bool)
    m[0, 1] = m[1, 0] = False
    p = astar(m, (0, 0), (2, 2))
    assert p is None  # (0, 0) only touches (1, 1) through a corner
    m = np.ones((3, 3), dtype=bool)
    m[1, 0] = False
    p = astar(m, (0, 0), (2, 0))
    for (r0, c0), (r1, c1) in zip(p[:-1], p[1:], strict=True):
        if r0 != r1 and c0 != c1:
            assert m[r0, c1] and m[r1, c0]
    blocked = np.ones((5, 5), dtype=bool)
    blocked[:, 2] = False
    assert astar(blocked, (0, 0), (0, 4)) is None
    with pytest.raises(ValueError, match="start_cell"):
        astar(blocked, (9, 0), (0, 4))


def test_astar_optimal_length():
    # its speed (goal < 50 ms on this map) is timed by benchmarks/planning.py, not here
    rng = np.random.default_rng(0)
    m = rng.random((200, 200)) > 0.2  # connected at this density (4-connectivity)
    m[0, 0] = m[199, 199] = True
    p = astar(m, (0, 0), (199, 199))
    assert p is not None and p[0] == (0, 0) and p[-1] == (199, 199)
    assert all(m[c] for c in p)
    open_ = np.ones((200, 200), dtype=bool)
    p = astar(open_, (0, 0), (150, 199))
    cost = sum(math.hypot(r1 - r0, c1 - c0) for (r0, c0), (r1, c1) in zip(p[:-1], p[1:], strict=True))
    assert cost == pytest.approx(150 * math.sqrt(2) + 49, rel=1e-6)


def test_empty_room_single_bezier(empty_room, monkeypatch):
    calls = []
    monkeypatch.setattr(planning, "astar", lambda *a, **k: calls.append(1))
    start, goal = (1.0, 1.0, 0.3), (4.5, 3.5, math.pi / 2)
    path = plan_path(empty_room, RES, (0.0, 0.0), start, goal)
    assert not calls  # the direct curve sufficed
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    first_tangent = math.atan2(*(path[1, 1::-1] - path[0, 1::-1]))
    assert _angle_diff(first_tangent, start[2]) < 1e-2
    last_tangent = math.atan2(*(path[-1, 1::-1] - path[-2, 1::-1]))
    assert _angle_diff(last_tangent, goal[2]) < 1e-2
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert steps.max() <= 0.0101 and steps.min() > 0.005
    assert _cells_ok(empty_room, path)
    assert path_curvature(path) <= 5.0 + 1e-6
    # Headings follow the tangent.
    tang = np.arctan2(np.diff(path[:, 1]), np.diff(path[:, 0]))
    assert max(_angle_diff(a, b) for a, b in zip(tang, path[1:, 2], strict=True)) < 0.05
    # It is a single cubic Bezier with c1 along the start heading and c2 behind the goal.
    assert path_length(path) < 1.3 * math.hypot(3.5, 2.5)


def test_wall_uses_astar_and_stays_in_mask(wall_room, monkeypatch):
    calls = []
    real = planning.astar

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(planning, "astar", spy)
    start, goal = (1.0, 4.0, 0.0), (7.0, 4.0, 0.0)
    path = plan_path(wall_room, RES, (0.0, 0.0), start, goal)
    assert calls
    assert _cells_ok(wall_room, path)
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert path[:, 1].min() < 1.5 or path[:, 1].max() > 6.5  # went around the wall
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert steps.max() <= 0.011
    assert path_curvature(path) <= 5.0 + 1e-6


@pytest.mark.parametrize(
    "start, goal",
    [
        ((1.0, 4.0, math.pi), (7.0, 4.0, math.pi)),  # leaves backwards, arrives backwards
        ((1.0, 4.0, 0.0), (7.0, 2.0, -math.pi / 2)),
        ((7.0, 7.0, -2.0), (1.0, 1.0, 2.5)),
        ((2.0, 2.0, 0.0), (1.0, 2.3, math.pi)),  # goal behind a tight U-turn
        ((2.0, 2.0, 0.0), (1.0, 2.0, 0.0)),  # goal straight behind, same heading
    ],
)
def test_paths_always_in_mask_with_exact_ends(wall_room, start, goal):
    path = plan_path(wall_room, RES, (0.0, 0.0), start, goal)
    assert _cells_ok(wall_room, path)
    # Poses come back with headings wrapped to [-pi, pi).
    np.testing.assert_array_equal(path[0], [start[0], start[1], _wrap(start[2])])
    np.testing.assert_array_equal(path[-1], [goal[0], goal[1], _wrap(goal[2])])
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert steps.max() <= 0.011
    assert np.all((path[:, 2] >= -math.pi) & (path[:, 2] < math.pi))


def test_unreachable_or_blocked_raise(wall_room):
    g = rasterize((6.0, 4.0), (0.0, 0.0), RES, boxes=[(3.0, 2.0, 0.0, 0.1, 2.0)])
    nav = navigable(g, 0.3)
    with pytest.raises(PlanningError, match="unreachable"):
        plan_path(nav, RES, (0.0, 0.0), (1.0, 2.0, 0.0), (5.0, 2.0, 0.0))
    with pytest.raises(PlanningError, match="goal_pose"):
        plan_path(wall_room, RES, (0.0, 0.0), (1.0, 4.0, 0.0), (4.0, 4.0, 0.0))
    with pytest.raises(PlanningError, match="start_pose"):
        plan_path(wall_room, RES, (0.0, 0.0), (0.1, 4.0, 0.0), (1.0, 1.0, 0.0))
    assert issubclass(PlanningError, ValueError)
    with pytest.raises(ValueError, match="start_pose"):
        plan_path(wall_room, RES, (0.0, 0.0), (1.0, 4.0), (1.0, 1.0, 0.0))


def test_time_parameterize_endpoints_and_limits(empty_room):
    path = plan_path(empty_room, RES, (0.0, 0.0), (1.0, 1.0, 0.0), (4.0, 4.0, math.pi / 2))
    v, a, dt = 0.5, 0.5, 1 / 15
    traj = time_parameterize(path, v, a, dt)
    np.testing.assert_array_equal(traj[0], path[0])
    np.testing.assert_array_equal(traj[-1], path[-1])
    step = np.hypot(*np.diff(traj[:, :2], axis=0).T)
    assert step.max() <= v * dt + 1e-9
    # Starts and ends slowly (trapezoid): first step ~ a dt^2 / 2.
    assert step[0] <= 0.5 * a * dt**2 + 1e-9 and step[-1] <= a * dt**2 + 1e-9
    # Duration ~ L / v + v / a.
    L = path_length(path)
    assert (len(traj) - 1) * dt == pytest.approx(L / v + v / a, abs=dt)
    # Headings wrap and stay near the path's.
    assert np.all((traj[:, 2] >= -math.pi) & (traj[:, 2] < math.pi))


def test_time_parameterize_short_path_and_rotation():
    path = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -3.0], [0.05, 0.0, -3.0]])
    traj = time_parameterize(path, 1.0, 1.0, 0.1, omega_max=1.0)
    np.testing.assert_array_equal(traj[-1], path[-1])
    # The heading crosses +-pi the short way (0.28 rad), never through 0.
    assert np.all(np.abs(traj[:, 2]) > 2.9)
    with pytest.raises(ValueError, match="v_max"):
        time_parameterize(path, 0.0, 1.0, 0.1)


def test_path_helpers():
    t = np.linspace(0, math.pi / 2, 200)
    arc = np.column_stack([2 * np.cos(t), 2 * np.sin(t), t + math.pi / 2])
    assert path_length(arc) == pytest.approx(math.pi, rel=1e-4)
    assert path_curvature(arc) == pytest.approx(0.5, rel=1e-3)
    line = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1.0], [2, 0, 1.0]], float)
    assert path_curvature(line) == pytest.approx(0.0) and path_length(line) == 2.0


def test_fallback_polyline_turns_in_place_and_stays_in_mask(wall_room, monkeypatch):
    calls = []
    real = planning._fillet_polyline

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(planning, "_fillet_polyline", spy)
    # A curvature bound no Bezier can meet forces the filleted-polyline fallback.
    start, goal = (1.0, 4.0, math.pi / 2), (7.0, 4.0, -math.pi / 2)
    path = plan_path(wall_room, RES, (0.0, 0.0), start, goal, max_curvature=0.05)
    assert calls
    assert _cells_ok(wall_room, path)
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert np.hypot(*(path[1, :2] - path[0, :2])) < 1e-9  # turn in place at the start
    traj = time_parameterize(path, 0.5, 0.5, 0.1, omega_max=1.0)
    np.testing.assert_array_equal(traj[-1], goal)
    dth = np.abs((np.diff(traj[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
    assert dth.max() <= 1.0 * 0.1 + 1e-6
    assert np.hypot(*np.diff(traj[:, :2], axis=0).T).max() <= 0.5 * 0.1 + 1e-9


def test_random_queries_always_valid(wall_room):
    rng = np.random.default_rng(7)
    cells = np.argwhere(wall_room)
    for _ in range(15):
        (r0, c0), (r1, c1) = cells[rng.integers(len(cells), size=2)]
        start = ((c0 + 0.5) * RES, (r0 + 0.5) * RES, rng.uniform(-math.pi, math.pi))
        goal = ((c1 + 0.5) * RES, (r1 + 0.5) * RES, rng.uniform(-math.pi, math.pi))
        path = plan_path(wall_room, RES, (0.0, 0.0), start, goal)
        assert _cells_ok(wall_room, path)
        np.testing.assert_array_equal(path[-1], [goal[0], goal[1], _wrap(goal[2])])
        assert np.hypot(*np.diff(path[:, :2], axis=0).T).max() <= 0.011
