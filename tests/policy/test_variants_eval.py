"""Open-loop evaluation (uniwam_policy.evaluate) of variant checkpoints: a 2-step tiny checkpoint
of a_unified, c_concat, velocity_actions and no_bbox_no_map is evaluated end to end, and an
oracle sampler that returns the ground truth in the layout's row (the other stream's dims of a
joint row filled with junk) must score ~0 on every reported group, so each row's own stream
vector, its column groups and the velocity integration are read correctly."""

import numpy as np
import pytest
import torch
from uniwam_policy import evaluate as ev
from uniwam_policy.checkpoint import load_checkpoint
from uniwam_policy.data import collate, nav_velocities, se2_relative, synthetic_episodes
from uniwam_policy.train import load_sources, main

ARGS = ["--preset", "tiny", "--data", "synthetic:2:2:40", "--seed", "0", "--tokenizer-steps",
        "0", "--log-every", "1", "--batch-size", "4", "--no-progress", "--steps", "2"]
DATA, SEED, STRIDE = ["synthetic:2:2:40"], 0, 8  # the training episodes (within the stats)

EXPECT = {  # reported column groups of each stream
    "a_unified": {"xy_m", "theta_rad", "bbox", "map_uv", "final_waypoint_xy_m"},
    "c_concat": {"xy_m", "theta_rad", "bbox", "map_uv", "final_waypoint_xy_m"},
    "velocity_actions": {"v_mps", "omega_radps", "bbox", "map_uv", "final_waypoint_xy_m"},
    "no_bbox_no_map": {"xy_m", "theta_rad", "final_waypoint_xy_m"},
}
MANIP = {"xyz_m", "gripper", "tracks_uv"}


class _Oracle:
    """Stands in for ActionSampler: the normalised ground truth of each batch, in row layout."""

    def __init__(self, chunks, cfg, stats, model):
        self.chunks, self.cfg, self.stats, self.lay = chunks, cfg, stats, model.layout
        self.calls = 0

    def __call__(self, counts, frame, ids, tm, state, state_valid, noise):
        b = collate(self.chunks[self.calls], self.cfg, self.stats)
        self.calls += 1
        assert b["counts"] == counts
        out = {}
        for s, n in counts.items():
            if not n:
                continue
            H = self.cfg.model.horizon
            assert noise[s].shape == (n, H, self.lay.row_dim(s))
            x = torch.full_like(noise[s], 3.0)  # junk where the row holds the other stream
            o, d = self.lay.offset(s, s), self.lay.dim(s)
            x[..., o: o + d] = b[f"target_{s}"]
            out[s] = x
        return out


def _numbers(res):
    return [v for s in ("nav", "manip") for g in res[s].values() for v in g.values()]


@pytest.mark.parametrize("name", list(EXPECT))
def test_open_loop_eval_of_variant_checkpoint(name, tmp_path, monkeypatch):
    ckpt = str(tmp_path / name)
    assert main(ARGS + ["--variant", name, "--out", ckpt]) == 0
    res = ev.evaluate(ckpt, DATA, seed=SEED, stride=STRIDE)
    assert res["train_step"] == 2 and res["variants"] == [name]
    assert res["windows"] == 4 * len(range(0, 39, STRIDE))
    assert set(res["nav"]) == EXPECT[name] and set(res["manip"]) == MANIP
    assert all(v is not None and np.isfinite(v) for v in _numbers(res)), res
    assert res["nav"]["final_waypoint_xy_m"]["zero"] > 0.05  # the base moves

    # oracle predictions: every model error vanishes, the baselines are unchanged
    model, _, cfg, stats, _ = load_checkpoint(ckpt)
    items = ev.eval_windows(load_sources(DATA, cfg, SEED), cfg, STRIDE)
    chunks = [[w for w, _, _ in items[k: k + 16]] for k in range(0, len(items), 16)]
    oracle = _Oracle(chunks, cfg, stats, model)
    monkeypatch.setattr(ev, "ActionSampler", lambda *a, **k: oracle)
    got = ev.evaluate(ckpt, DATA, seed=SEED, stride=STRIDE)
    assert oracle.calls == len(chunks) == 2
    for s in ("nav", "manip"):
        for g, vals in got[s].items():
            assert vals["model"] < 1e-4, (s, g, vals)
            for k, v in vals.items():
                if k != "model":
                    assert v == pytest.approx(res[s][g][k], rel=1e-6, abs=1e-9), (s, g, k)


def test_integrate_unicycle_inverts_nav_velocities():
    ep = synthetic_episodes(1, 0, 30, seed=3, hw=(160, 192))[0]
    p = ep["base_pose"]
    for t in (0, 7, 20):
        vel, ok = nav_velocities(p, t, 8)
        n = int(ok.sum())
        xy = ev.integrate_unicycle(vel[:n])
        ref = se2_relative(p[t].astype(np.float64), p[t + 1: t + 1 + n].astype(np.float64))
        np.testing.assert_allclose(xy, ref[:, :2], atol=2e-5)
