"""Both streams in one step on the mobile robots; manip-only steps on the fixed ones."""

import numpy as np
import pytest

import uniwam_sim
from uniwam_sim import se2


def _offset_target(eef_cam, n_arms, delta=(0.03, -0.02, 0.02)):
    tgt = eef_cam.copy()
    for i in range(n_arms):
        tgt[i, :3] += np.asarray(delta) * (1 if i == 0 else -1)
    return tgt.reshape(20).astype(np.float32)


@pytest.mark.parametrize("name", ["cobot_magic", "agibot_g2"])
def test_two_stream_step_moves_base_and_arms(name):
    env = uniwam_sim.make("playground", embodiment=name, seed=0, execute_steps=None)
    try:
        obs, info = env.reset(seed=2)
        assert env.action_space.spaces.keys() == {"nav", "manip"}
        start = info["base_pose"]
        n_arms = len(env.embodiment.arms)
        target = _offset_target(info["eef_cam"], n_arms, delta=(0.0, 0.02, 0.02))
        H = 24  # 1.6 s
        s = np.linspace(1 / H, 1, H)
        # Back up 5 cm (a smooth rest-to-rest profile) while the arms move to a camera-frame
        # target. The camera is rigid on the robot, so the target rides with the base (as a
        # real arm controller in its base frame executes it) instead of staying world-fixed.
        nav = np.column_stack([-0.05 * (3 * s**2 - 2 * s**3), np.zeros(H), np.zeros(H)]).astype(np.float32)
        T_world_cam0 = env.T_world_main_cam()
        obs, _, _, _, info = env.step({"nav": nav, "manip": np.tile(target, (H, 1))})
        moved = se2.relative(start, info["base_pose"])
        assert abs(moved[0] + 0.05) < 0.01 and abs(moved[1]) < 0.005
        T_world_cam1 = env.T_world_main_cam()
        reached = env.arms.eef_world()
        for i in range(n_arms):
            p_cam = target[10 * i: 10 * i + 3]
            riding = T_world_cam1[:3, :3] @ p_cam + T_world_cam1[:3, 3]
            world_fixed = T_world_cam0[:3, :3] @ p_cam + T_world_cam0[:3, 3]
            assert np.linalg.norm(reached[i][:3, 3] - riding) < 0.01
            assert np.linalg.norm(reached[i][:3, 3] - world_fixed) > 0.035  # the base moved 5 cm
        assert info["eef_cam"].shape == (2, 10)
    finally:
        env.close()


def _eef_in_base(env) -> list[np.ndarray]:
    """Each arm's measured EEF position (3,) in the robot base frame."""
    T_base_world = np.linalg.inv(env.arms.T_world_base())
    return [(T_base_world @ T)[:3, 3] for T in env.arms.eef_world()]


def _max_shift(after, before) -> float:
    return max(np.linalg.norm(a - b) for a, b in zip(after, before, strict=True))


def test_arms_holding_their_camera_pose_ride_along_while_the_base_drives():
    """A two-stream policy that keeps its arms still (the same camera-frame pose every step)
    while it drives: the arms stay put on the robot, as with no arm chunk at all."""
    env = uniwam_sim.make("playground", embodiment="cobot_magic", seed=0, observe_images=False)
    try:
        shifts = {}
        for with_manip in (False, True):
            _, info = env.reset(seed=3)
            start = info["base_pose"]
            before = _eef_in_base(env)
            nav = np.column_stack([0.02 * np.arange(1, 17), np.zeros(16), np.linspace(0, 0.2, 16)])
            act = {"nav": nav.astype(np.float32)}
            if with_manip:
                act["manip"] = np.tile(info["eef_cam"].reshape(20), (16, 1)).astype(np.float32)
            _, _, _, _, info = env.step(act)
            assert np.hypot(*se2.relative(start, info["base_pose"])[:2]) > 0.2
            shifts[with_manip] = _max_shift(_eef_in_base(env), before)
        assert shifts[False] < 0.005
        assert shifts[True] < 0.005
    finally:
        env.close()
    # arms_ride_base=False keeps the earlier execution: world-fixed targets trail the base
    env = uniwam_sim.make("playground", embodiment="cobot_magic", seed=0, observe_images=False, arms_ride_base=False)
    try:
        _, info = env.reset(seed=3)
        before = _eef_in_base(env)
        env.step({"nav": nav.astype(np.float32), "manip": np.tile(info["eef_cam"].reshape(20), (16, 1)).astype(np.float32)})
        assert _max_shift(_eef_in_base(env), before) > 0.1
    finally:
        env.close()
    with pytest.raises(ValueError, match="arms_ride_base"):
        uniwam_sim.make("playground", embodiment="cobot_magic", arms_ride_base="yes")


@pytest.mark.parametrize("name", ["dual_fr3", "agilex_single_arm"])
def test_fixed_robots_take_manip_only(name):
    env = uniwam_sim.make("playground", embodiment=name, seed=0, execute_steps=None)
    try:
        obs, info = env.reset(seed=0)
        assert set(env.action_space.spaces) == {"manip"}
        assert "main" in obs["images"]
        n_arms = len(env.embodiment.arms)
        target = _offset_target(info["eef_cam"], n_arms, delta=(0.02, 0.02, -0.02))
        obs, _, _, _, info = env.step({"manip": np.tile(target, (22, 1))})
        assert np.all(info["arm_residual"][:, 0] < 0.01)
        with pytest.raises(ValueError, match="unknown action keys"):
            env.step({"nav": np.zeros((4, 3), np.float32)})
        bad = np.tile(target, (4, 1))
        bad[2, 9] = 1.5  # gripper out of [0, 1] in a later row: nothing may run
        qpos = env.data.qpos.copy()
        with pytest.raises(ValueError, match=r"action\['manip'\]\[2\].*gripper"):
            env.step({"manip": bad})
        np.testing.assert_array_equal(env.data.qpos, qpos)
    finally:
        env.close()


def test_navigation_task_rejects_fixed_robot():
    with pytest.raises(Exception, match="cobot_magic"):
        uniwam_sim.make("map-nav", embodiment="dual_fr3")


def test_nav_only_step_carries_the_arms_with_the_base():
    env = uniwam_sim.make("playground", embodiment="cobot_magic", seed=0, execute_steps=None)
    try:
        env.reset(seed=3)
        from uniwam_sim.geometry import invert

        before = [invert(env.arms.T_world_base()) @ T for T in env.arms.eef_world()]
        H = 24
        s = np.linspace(1 / H, 1, H)
        nav = np.column_stack([0.3 * (3 * s**2 - 2 * s**3), np.zeros(H), 0.3 * (3 * s**2 - 2 * s**3)])
        _, _, _, _, info = env.step({"nav": nav.astype(np.float32)})
        assert np.hypot(*se2.relative(env.trajectory[0], info["base_pose"])[:2]) > 0.2
        after = [invert(env.arms.T_world_base()) @ T for T in env.arms.eef_world()]
        for a, b in zip(before, after, strict=True):
            assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.01  # the arm rode along with the base
    finally:
        env.close()


@pytest.mark.parametrize("name", ["cobot_magic", "agibot_g2"])
def test_manip_only_steps_bring_a_moving_base_to_rest(name):
    """A chunk that ends at cruise speed, then arm-only steps (what the evaluator sends when it
    drops a near-zero base chunk): the base brakes and stays, instead of going on at the last
    commanded velocity."""
    env = uniwam_sim.make("playground", embodiment=name, seed=0, observe_images=False)
    try:
        _, info = env.reset(seed=1)
        nav = np.column_stack([0.02 * np.arange(1, 17), np.zeros(16), np.zeros(16)]).astype(np.float32)
        _, _, _, _, info = env.step({"nav": nav})  # ends at about 0.3 m/s
        stop_pose = info["base_pose"]
        hold = np.tile(info["eef_cam"].reshape(20), (16, 1)).astype(np.float32)
        poses = []
        for _ in range(3):
            _, _, _, _, info = env.step({"manip": hold})
            poses.append(info["base_pose"])
        braking = np.hypot(*se2.relative(stop_pose, poses[0])[:2])
        assert braking < 0.12  # 0.3 m/s braked at 1 m/s^2: ~4.5 cm (it used to drive on ~0.34 m)
        assert np.hypot(*se2.relative(poses[0], poses[2])[:2]) < 0.005  # then at rest
        assert abs(se2.relative(poses[0], poses[2])[2]) < 0.01
    finally:
        env.close()
