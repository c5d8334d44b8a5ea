"""Every manipulation / mobile-manipulation task: resets with success False, five instructions,
a JSON-able initial configuration that replays exactly; experts reach success on a few tasks."""

import json

import mujoco
import numpy as np
import pytest

import uniwam_sim
from uniwam_sim.datagen.demos import episode_seed, make_expert
from uniwam_sim.registry import _tasks

MANIP = sorted(t for t, v in _tasks().items() if v["category"] in ("manipulation", "mobile_manipulation"))


def _make(tid):
    mobile = _tasks()[tid]["category"] == "mobile_manipulation"
    return uniwam_sim.make(tid, image_size=(64, 48), cameras=(), privileged=mobile)


def _prop_qpos(env) -> np.ndarray:
    m = env.model
    adr = [m.jnt_qposadr[j] for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    return np.concatenate([env.data.qpos[a:a + 7] for a in adr])


def test_eleven_tasks_listed():
    rows = [r for r in uniwam_sim.registry.task_table() if r["category"] in ("manipulation", "mobile_manipulation")]
    assert len(rows) == 11
    assert sum(r["category"] == "mobile_manipulation" for r in rows) == 4
    assert {r["embodiment"] for r in rows if r["category"] == "mobile_manipulation"} == {"cobot_magic"}


@pytest.mark.parametrize("tid", MANIP)
def test_reset_and_replay(tid):
    env = _make(tid)
    obs, info = env.reset(seed=3)
    assert info["success"] is False
    assert len(env.episode["instructions"]) == 5 and obs["instruction"] in env.episode["instructions"]
    cfg = json.loads(json.dumps(info["initial_config"]))  # JSON round trip, as recorded
    q0 = _prop_qpos(env).copy()
    env.reset(seed=99)  # something else in between
    _, info2 = env.reset(seed=12345, options={"initial_config": cfg})
    np.testing.assert_allclose(_prop_qpos(env), q0, atol=1e-9)
    assert info2["initial_config"] == cfg
    if _tasks()[tid]["category"] == "mobile_manipulation":
        assert "map" in info2 and info2["pos_error_m"] > 0
    env.close()


@pytest.mark.parametrize("tid", ["single-tray", "fr3-coffee"])
def test_expert_reaches_success(tid):
    env = _make(tid)
    obs, info = env.reset(seed=1)
    assert info["success"] is False
    ex = make_expert(env)
    ex.reset()
    while env.ticks < env.max_ticks and not ex.done:
        obs, _, _, _, info = env.step(ex.infer(obs))
    assert info["success"] is True
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize(("tid", "trial"), [
    ("fr3-cup-pyramid", 2),  # a cup near the arm's base; carried cups scraping the placed row
    ("mm-pour", 0),  # wrist-roll pour
    ("cobot-classify-blocks", 7),  # second cube in a tray landing on the wall
    ("mm-clear-cups", 9),  # handover spot out of reach straight above at travel height
    ("mm-clear-cups", 23),  # cup far out near the midline: reached leaning
])
def test_expert_benchmark_trials_that_used_to_fail(tid, trial):
    """Trials of ``benchmarks/experts.py`` (seed 0) the experts failed before their fixes."""
    env = _make(tid)
    obs, info = env.reset(seed=episode_seed(0, trial))
    ex = make_expert(env)
    ex.reset()
    while env.ticks < env.max_ticks and not ex.done:
        obs, _, _, _, info = env.step(ex.infer(obs))
    assert info["success"] is True, {k: info.get(k) for k in ("slots_filled", "particles_in", "props_placed")}
    env.close()


def test_cobot_tray_slots_and_handover_plan():
    """Two cubes per 10 cm tray leave >= 3 mm to each wall and between them; a cube that crosses
    sides is set down at the middle spot and picked up from it, both arms coming in from their own
    side with the fingers across that direction."""
    env = _make("cobot-classify-blocks")
    env.reset(seed=7)
    task = env.task
    T_wk = np.linalg.inv(task.work_T(env))
    steps = task.plan(env)
    for b in task.bins:
        bx, by, _ = env.episode["layout"]["fixtures"][b.name]
        xs = sorted((T_wk @ [*st.place, 1])[0] - bx for st in steps
                    if abs((T_wk @ [*st.place, 1])[1] - by) < 0.01 and abs((T_wk @ [*st.place, 1])[0] - bx) < b.half[0])
        half = 0.02
        inner = b.half[0] - 0.004
        assert len(xs) == 2 and xs[0] - half + inner >= 0.003 and inner - xs[1] - half >= 0.003 and xs[1] - xs[0] - 2 * half >= 0.003
    hand = [(a, b) for a, b in zip(steps, steps[1:], strict=False) if a.prop == b.prop]
    assert hand, "seed 7 has a cube on the wrong side"
    for give, take in hand:
        assert give.arm != take.arm and give.place_from == (0.0, 1.0 if give.arm == 0 else -1.0)
        assert take.pick_from == (0.0, 1.0 if take.arm == 0 else -1.0) and abs(abs(take.grasp_yaw) - np.pi / 2) < 1e-9
    assert task.reach_tilt(env, 0.6, -0.15) > 0.2 and task.reach_tilt(env, 0.3, -0.15) == 0.0
    env.close()
    fixed = _make("fr3-coffee")
    fixed.reset(seed=0)
    assert fixed.task.reach_tilt(fixed, 0.9, -0.3) == 0.0
    fixed.close()


def test_pour_layout_and_particles():
    """The pour task's cups sit where the Piper reaches them from the side; the "water" beads
    carry their own bead-sized torsional friction into every contact (priority above the props)."""
    env = _make("mm-pour")
    env.reset(seed=5)
    for name in ("source", "target"):
        x, y = env.episode["layout"]["props"][name][:2]
        assert 0.15 <= x <= 0.24 and 0.06 <= y <= 0.4
    m = env.model
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "particle_0/g")
    cup = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "source/wall0")
    assert m.geom_priority[g] > m.geom_priority[cup] and m.geom_friction[g][1] <= 0.002 < m.geom_friction[cup][1]
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("tid", ["mm-sort-cubes", "cobot-classify-blocks", "single-sort-medicine", "fr3-tubes-metal-rack"])
def test_expert_reaches_success_slow(tid):
    env = _make(tid)
    ok = 0
    for seed in (1, 2):
        obs, info = env.reset(seed=seed)
        ex = make_expert(env)
        ex.reset()
        while env.ticks < env.max_ticks and not ex.done:
            obs, _, _, _, info = env.step(ex.infer(obs))
        ok += bool(info["success"])
        if "e_pos_at_stop" in info:
            assert info["e_pos_at_stop"] is not None and info["e_pos_at_stop"] < 0.15
    assert ok >= 1
    env.close()
