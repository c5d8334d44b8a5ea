"""The map-nav env on the real Cobot Magic model: spaces, base control, bad input, replay."""

import math

import numpy as np
import pytest

import uniwam_sim
from uniwam_sim import se2
from uniwam_sim.controllers.base import PrimitiveSpec, _trapezoid, primitives_to_poses
from uniwam_sim.errors import UnknownNameError


@pytest.fixture(scope="module")
def env():
    e = uniwam_sim.make("map-nav", embodiment="cobot_magic", seed=0)
    yield e
    e.close()


def _reset_mid(env, seed=7):
    return env.reset(seed=seed, options={"range": "mid"})


def test_observation_matches_contract(env):
    obs, info = _reset_mid(env)
    assert set(obs["images"]) == {"nav", "manip", "wrist_left", "wrist_right"}
    for img in obs["images"].values():
        assert img.shape == (320, 384, 3) and img.dtype == np.uint8
        assert img.std() > 5  # a real rendered scene, not a blank buffer
    assert obs["state"].dtype == np.float32 and obs["state"].shape == (env.state_dim,)
    assert isinstance(obs["instruction"], str) and obs["instruction"] in env.episode["instructions"]
    assert len(env.episode["instructions"]) == 5
    assert env.observation_space.contains(obs)
    assert "privileged" not in obs
    for key in ("base_pose", "map", "start_distance", "range", "success"):
        assert key in info
    assert info["success"] is None
    assert math.isclose(info["start_distance"], np.hypot(*(info["base_pose"][:2] - info["map"][:2])), abs_tol=1e-6)
    assert info["range"] == "mid"


def _free_arc_chunk(env, length=0.4, curvature=0.6):
    """A feasible rest-to-rest arc (trapezoidal speed) whose swept centres stay navigable."""
    room = env.episode["room"]
    start = env.base_pose
    s = _trapezoid(length, 0.3, 0.8, env.control_dt)
    for sign in (1, -1):
        k = sign * curvature
        chunk = np.column_stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k, k * s])
        world = se2.compose(start, chunk)
        rows, cols = room.grid.world_to_cell(world[:, :2])
        if room.nav_mask[rows, cols].all():
            return start, chunk.astype(np.float32)
    return start, None


def test_pose_chunk_is_tracked_with_limits_and_no_sideslip(env):
    chunk = None
    for seed in range(7, 30):
        _reset_mid(env, seed)
        start, chunk = _free_arc_chunk(env)
        if chunk is not None:
            break
    assert chunk is not None
    vel = []
    env.tick_hooks.append(lambda e: vel.append((e.data.qvel[e._base_vadr].copy(), e.base_pose)))
    try:
        env.execute_steps = None
        env.step({"nav": chunk})
    finally:
        env.tick_hooks.clear()
        env.execute_steps = 16
    reached = se2.relative(start, env.base_pose)
    assert np.hypot(*(reached[:2] - chunk[-1, :2])) < 0.03
    assert abs(reached[2] - chunk[-1, 2]) < 0.03
    b = env.embodiment.base
    for qv, pose in vel:
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        v_fwd, v_lat = c * qv[0] + sn * qv[1], -sn * qv[0] + c * qv[1]
        assert abs(v_lat) < 0.02  # nonholonomic: no sideways body velocity
        assert abs(v_fwd) <= b.v_max * 1.05 and abs(qv[2]) <= b.w_max * 1.05
    speeds = np.array([math.hypot(*qv[:2]) for qv, _ in vel])
    assert np.max(np.abs(np.diff(speeds))) <= b.a_max * env.control_dt * 1.2  # acceleration limit


def test_velocity_and_primitive_interfaces():
    e = uniwam_sim.make("map-nav", seed=1, nav_interface="velocity", execute_steps=None)
    try:
        _reset_mid(e)
        start = e.base_pose
        e.step({"nav": np.tile([0.2, 0.0], (30, 1)).astype(np.float32)})  # 2 s at 0.2 m/s
        moved = se2.relative(start, e.base_pose)
        # Acceleration from rest costs a little distance: 0.4 m minus the ramp (~0.02 m).
        assert 0.36 < moved[0] < 0.41 and abs(moved[1]) < 0.01
    finally:
        e.close()
    poses = primitives_to_poses([1, 2, 0, 1], PrimitiveSpec(), 1 / 15)
    np.testing.assert_allclose(poses[-1], [0.25, 0.0, math.radians(30)], atol=1e-9)  # stops at the token
    e = uniwam_sim.make("map-nav", seed=1, nav_interface="primitive")
    try:
        _reset_mid(e)
        start = e.base_pose
        e.step({"nav": np.array([1, 0], dtype=np.int64)})
        moved = se2.relative(start, e.base_pose)
        assert abs(moved[0] - 0.25) < 0.03
    finally:
        e.close()


@pytest.mark.parametrize(
    "action, match",
    [
        ({"nav": np.zeros((32, 2), np.float32)}, r"'nav'.*\(H, 3\).*\(32, 2\)"),
        ({"nav": np.zeros((32, 3), np.int64)}, r"'nav'.*dtype int64"),
        ({"nav": np.full((4, 3), np.nan, np.float32)}, r"'nav'.*finite.*nan"),
        ({"nav": np.array([[0, 0, np.inf]], np.float32)}, r"'nav'.*finite.*inf"),
        ({"manip": np.zeros((32, 20), np.float32)}, r"unknown action keys \['manip'\]"),
        ([[0, 0, 0]], r"dict"),
    ],
)
def test_bad_actions_raise_and_leave_state(env, action, match):
    _reset_mid(env)
    qpos = env.data.qpos.copy()
    with pytest.raises(ValueError, match=match):
        env.step(action)
    np.testing.assert_array_equal(env.data.qpos, qpos)


def test_unknown_names_list_valid_options_with_closest_match():
    with pytest.raises(UnknownNameError, match=r"unknown task 'map-navv'.*Did you mean 'map-nav'"):
        uniwam_sim.make("map-navv")
    with pytest.raises(UnknownNameError, match=r"cobot_magic.*Did you mean 'cobot_magic'"):
        uniwam_sim.make("map-nav", embodiment="cobot_magik")


def test_same_seed_same_episode_and_replay_of_initial_config(env):
    obs_a, info_a = env.reset(seed=123)
    img_a = obs_a["images"]["nav"].copy()
    obs_b, info_b = env.reset(seed=123)
    np.testing.assert_array_equal(img_a, obs_b["images"]["nav"])
    assert info_a["initial_config"] == info_b["initial_config"]
    env.reset(seed=5)
    obs_c, info_c = env.reset(seed=999, options={"initial_config": info_a["initial_config"]})
    np.testing.assert_allclose(info_c["base_pose"], info_a["base_pose"], atol=1e-12)
    np.testing.assert_array_equal(obs_c["images"]["nav"], img_a)
    assert obs_c["instruction"] == obs_a["instruction"]


def test_room_has_five_target_categories_and_fine_mask(env):
    env.reset(seed=11)
    room = env.episode["room"]
    cats = {p.category for p in room.pieces}
    assert {"sink", "countertop", "tv_cabinet", "table", "water_dispenser"} <= cats
    assert room.resolution <= 0.05
    # The navigable mask keeps the robot radius away from every occupied cell.
    occ_rc = np.argwhere(room.grid.occupied)
    nav_rc = np.argwhere(room.nav_mask)
    sample = nav_rc[:: max(1, len(nav_rc) // 400)]
    d = np.sqrt(((sample[:, None, :] - occ_rc[None, :, :]) ** 2).sum(-1)).min(1) * room.resolution
    assert d.min() >= room.robot_radius


@pytest.mark.parametrize("name", ["cobot_magic", "agibot_g2"])
def test_base_settles_on_a_step_reference_and_a_feasible_stop(name):
    """Diff-drive and omni bases alike: a pose step is reached without ringing, and a stop
    profile from cruise ends within a few cm of where it plans to stop (the omni base used to
    overshoot a 0.3 m step by 0.27 m and ring)."""
    env = uniwam_sim.make("playground", embodiment=name, seed=0, observe_images=False, cameras=())
    try:
        env.reset(seed=0)
        p0 = env.base_pose.copy()
        trace = []
        env.tick_hooks.append(lambda e: trace.append(se2.relative(p0, e.base_pose)))
        env.step({"nav": np.tile(np.float32([0.3, 0, 0]), (32, 1))})
        xs = np.array(trace)
        assert xs[:, 0].max() < 0.32 and abs(xs[-1, 0] - 0.3) < 0.01 and np.abs(xs[:, 1]).max() < 0.01
        # cruise at 0.4 m/s, then decelerate at 0.8 m/s^2 (planned stop 0.087 m further on)
        v = 0.4 / 15
        env.step({"nav": np.float32([[v * (k + 1), 0, 0] for k in range(32)])})
        sp, x, stop = 0.4, 0.0, []
        for _ in range(32):
            sp = max(0.0, sp - 0.8 / 15)
            x += sp / 15
            stop.append([x, 0, 0])
        p1 = env.base_pose.copy()
        xs2 = []
        env.tick_hooks[-1] = lambda e: xs2.append(se2.relative(p1, e.base_pose)[0])
        env.step({"nav": np.float32(stop)})
        assert max(xs2) < x + 0.03 and abs(xs2[-1] - x) < 0.01
    finally:
        env.close()
