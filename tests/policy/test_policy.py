"""The Policy object: shapes, dtypes, determinism, prefix re-imposition, no simulator imports."""

import subprocess
import sys
import warnings

import numpy as np
import pytest
from uniwam_policy import load_policy
from uniwam_policy.config import get_preset


@pytest.fixture(scope="module")
def obs():
    return get_preset("tiny").fake_obs(seed=1)  # 384x320 env-size images, resized inside


def test_policy_shapes_and_dtypes(tiny_ckpt, obs):
    pol = load_policy(tiny_ckpt)
    H = pol.metadata["action_horizon"]
    assert pol.metadata["streams"] == ["nav", "manip"] and pol.metadata["interface"] == "pose"
    out = pol.infer(obs)
    assert out["nav"].shape == (H, 3) and out["nav"].dtype == np.float32
    assert out["manip"].shape == (H, 20) and out["manip"].dtype == np.float32
    assert np.isfinite(out["nav"]).all() and np.isfinite(out["manip"]).all()
    for arm in range(2):
        r = out["manip"][:, 10 * arm + 3: 10 * arm + 9]
        np.testing.assert_allclose(np.linalg.norm(r[:, :3], axis=1), 1, atol=1e-5)
        np.testing.assert_allclose((r[:, :3] * r[:, 3:]).sum(1), 0, atol=1e-5)
        g = out["manip"][:, 10 * arm + 9]
        assert (g >= 0).all() and (g <= 1).all()
    assert out["aux"]["nav_bbox"].shape == (H, 4) and out["aux"]["manip_tracks"].shape == (H, 4)
    nav_only = load_policy(tiny_ckpt, streams=["nav"])
    o = nav_only.infer({k: v for k, v in obs.items()})
    assert set(o) == {"nav", "aux"} and o["nav"].shape == (H, 3)
    assert nav_only.metadata["streams"] == ["nav"]


def test_policy_deterministic_for_fixed_seed(tiny_ckpt, obs):
    a, b = load_policy(tiny_ckpt, seed=3), load_policy(tiny_ckpt, seed=3)
    oa1, ob1 = a.infer(obs), b.infer(obs)
    for k in ("nav", "manip"):
        np.testing.assert_array_equal(oa1[k], ob1[k])
    oa2 = a.infer(obs)
    a.reset()
    oa3 = a.infer(obs)
    np.testing.assert_array_equal(oa1["nav"], oa3["nav"])
    assert not np.array_equal(oa1["nav"], oa2["nav"])  # fresh noise per call between resets
    c = load_policy(tiny_ckpt, seed=4)
    assert not np.array_equal(c.infer(obs)["nav"], oa1["nav"])


def test_policy_reimposes_committed_prefix(tiny_ckpt, obs):
    pol = load_policy(tiny_ckpt, streams=["nav"])
    pre = np.array([[0.05, 0.0, 0.01], [0.1, 0.01, 0.02]], np.float32)
    out = pol.infer({**obs, "prefix": {"nav": pre}})
    np.testing.assert_allclose(out["nav"][:2], pre, atol=1e-5)
    with pytest.raises(ValueError, match="prefix"):
        pol.infer({**obs, "prefix": {"nav": np.zeros((2, 5), np.float32)}})


def test_a_prefix_longer_than_training_drew_warns_once(tiny_ckpt, obs):
    pol = load_policy(tiny_ckpt, streams=["nav"])
    tc = pol.cfg.train
    assert tc.p_prefix > 0 and tc.prefix_max + 1 < pol.cfg.model.horizon

    def prefix(P):
        return {**obs, "prefix": {"nav": np.zeros((P, 3), np.float32)}}

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a trained length stays silent
        pol.infer(prefix(tc.prefix_max))
    with pytest.warns(UserWarning, match=rf"prefix length {tc.prefix_max + 1} .*{tc.prefix_min}..{tc.prefix_max}"):
        out = pol.infer(prefix(tc.prefix_max + 1))
    np.testing.assert_allclose(out["nav"][: tc.prefix_max + 1], 0.0, atol=1e-5)  # still imposed
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per length
        pol.infer(prefix(tc.prefix_max + 1))


def test_bad_inputs_raise_value_error(tiny_ckpt, obs):
    pol = load_policy(tiny_ckpt)
    with pytest.raises(ValueError, match="manip"):
        pol.infer({**obs, "images": {"nav": obs["images"]["nav"]}})
    with pytest.raises(ValueError, match="streams"):
        load_policy(tiny_ckpt, streams=["arm"])


def test_policy_package_does_not_import_simulator():
    code = ("import sys, uniwam_policy, uniwam_policy.train, uniwam_policy.policy; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('mujoco', 'uniwam_sim', "
            "'dm_control', 'mink')]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_in_mobile_manipulation_the_nav_row_sees_the_wrist_panels(tiny_ckpt, obs, tmp_path, monkeypatch):
    """ModelConfig.nav_wrists: with both streams the nav canvas carries the wrist panels (the
    report's nav stream observes the wrists in mobile manipulation); a nav-only policy, or a
    config saved before the field, composes the nav view alone."""
    import json
    import shutil

    import uniwam_policy.policy as policy_module
    from uniwam_policy.config import UniWAMConfig
    from uniwam_policy.data import obs_canvas

    seen = []  # (stream, canvas) of every canvas the policy composed

    def spy(o, stream, hw, **kw):
        c = obs_canvas(o, stream, hw, **kw)
        seen.append((stream, c))
        return c

    monkeypatch.setattr(policy_module, "obs_canvas", spy)

    def nav_canvas(path, streams):
        seen.clear()
        load_policy(path, streams=streams).infer(obs)
        return next(c for s, c in seen if s == "nav")

    hw = get_preset("tiny").tokenizer.canvas_hw
    bottom = slice(3 * hw[0] // 4, None)
    nav_alone = obs_canvas(obs, "nav", hw)
    with_wrists = obs_canvas(obs, "nav", hw, nav_wrists=True)
    assert np.abs(with_wrists[bottom].astype(int) - nav_alone[bottom]).mean() > 20  # the panels are there
    assert get_preset("tiny").model.nav_wrists
    np.testing.assert_array_equal(nav_canvas(tiny_ckpt, ["nav", "manip"]), with_wrists)
    np.testing.assert_array_equal(nav_canvas(tiny_ckpt, ["nav"]), nav_alone)
    # a checkpoint whose config predates the field loads with nav_wrists=False
    old = tmp_path / "old"
    shutil.copytree(tiny_ckpt, old)
    cfg = json.loads((old / "config.json").read_text())
    del cfg["model"]["nav_wrists"]
    (old / "config.json").write_text(json.dumps(cfg))
    assert UniWAMConfig.from_dict(cfg).model.nav_wrists is False
    np.testing.assert_array_equal(nav_canvas(str(old), ["nav", "manip"]), nav_alone)
    with pytest.raises(ValueError, match="wrist image"):
        obs_canvas({"images": {"nav": obs["images"]["nav"]}}, "nav", hw, nav_wrists=True)
