"""The shipped UniWAM checkpoint loads on CPU and drives one closed-loop map-nav episode."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "uniwam-small-mapnav"


def test_shipped_checkpoint_is_small_and_complete():
    weights = SHIPPED / "model.safetensors"
    assert weights.stat().st_size <= 15_000_000  # the 15 MB budget
    cfg = json.loads((SHIPPED / "config.json").read_text())
    assert cfg["name"] == "small"
    state = json.loads((SHIPPED / "train_state.json").read_text())
    assert state["tokenizer_trained"] and state["step"] > 1000


def test_shipped_checkpoint_drives_one_closed_loop_episode():
    from uniwam_sim.evaluate import run_episode
    from uniwam_sim.policies import resolve
    from uniwam_sim.registry import make

    policy = resolve(str(SHIPPED), task="map-nav", streams=("nav",))
    assert policy.metadata["streams"] == ["nav"] and policy.metadata["interface"] == "pose"
    env = make("map-nav", embodiment="cobot_magic", seed=0)
    try:
        obs, _ = env.reset(seed=3, options={"range": "short"})
        chunk = policy.infer(obs)["nav"]
        assert chunk.shape == (16, 3) and np.isfinite(chunk).all()
        rec = run_episode(env, policy, index=0, seed=3)
    finally:
        env.close()
    assert rec["stop_reason"] in ("stop_rule", "max_steps")
    assert np.isfinite(rec["E_pos_cm"]) and rec["steps"] > 0
    traj = np.asarray(rec["trajectory"])
    # a learned policy, not a stand-still: the base travels
    assert np.linalg.norm(traj[-1, :2] - traj[0, :2]) > 0.05
