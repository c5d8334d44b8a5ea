"""Every navigation action interface reaches the stop rule on crafted policies; run reports."""

import json

import numpy as np
import pytest

import uniwam_sim
from uniwam_sim.cli import main
from uniwam_sim.evaluate import EvalConfig, draw_aux, evaluate, run_episode


class Crafted:
    """Moves for ``n_move`` chunks, then emits near-zero (or stop) chunks forever."""

    def __init__(self, interface: str, n_move: int):
        self.metadata = {"name": f"crafted-{interface}", "interface": interface, "streams": ["nav"]}
        self.n_move, self.calls = n_move, 0

    def reset(self):
        self.calls = 0

    def infer(self, obs):
        self.calls += 1
        moving = self.calls <= self.n_move
        H = 32
        iface = self.metadata["interface"]
        if iface == "pose":  # turn in place (never collides): 0.4 rad over the chunk
            chunk = np.column_stack([np.zeros(H), np.zeros(H), np.linspace(0.0125, 0.4, H) * moving])
        elif iface == "velocity":  # omega 0.5 rad/s, then a creep that integrates to < 0.05 rad
            chunk = np.column_stack([np.zeros(H), np.full(H, 0.5 if moving else 0.01)])
        elif iface == "waypoint":  # 10 cm ahead, then 1 cm
            chunk = np.column_stack([np.linspace(0.003, 0.1 if moving else 0.01, H), np.zeros(H)])
        else:  # primitive: turn left, then the stop token
            return {"nav": np.array([2 if moving else 0], np.int64)}
        return {"nav": chunk.astype(np.float32)}


@pytest.mark.parametrize("interface", ["pose", "velocity", "waypoint", "primitive"])
def test_each_interface_reaches_the_stop_rule(interface):
    pol = Crafted(interface, n_move=2)
    env = uniwam_sim.make("map-nav", seed=0, nav_interface=interface)
    try:
        rec = run_episode(env, pol, 0, seed=4)
    finally:
        env.close()
    if interface == "primitive":
        assert rec["stop_reason"] == "stop_token" and rec["chunks"] == 2
    else:
        # Two moving chunks, then near-zero chunks 1 and 2 executed, the third not.
        assert rec["stop_reason"] == "stop_rule" and rec["chunks"] == 4 and pol.calls == 5
    start_heading = rec["trajectory"][0][2]
    if interface in ("pose", "velocity", "primitive"):
        assert abs(np.angle(np.exp(1j * (rec["final_pose"][2] - start_heading)))) > 0.3  # it really turned


class TurnThenStop:
    """One primitive chunk: turn left, then the stop token in the same chunk."""

    metadata = {"name": "turn-then-stop", "interface": "primitive", "streams": ["nav"]}

    def reset(self):
        pass

    def infer(self, obs):
        return {"nav": np.array([2, 0, 1], np.int64)}  # the forward move after STOP never runs


def test_a_stop_token_inside_a_primitive_chunk_ends_the_episode_after_its_moves():
    env = uniwam_sim.make("map-nav", seed=0, nav_interface="primitive")
    try:
        rec = run_episode(env, TurnThenStop(), 0, seed=4)
    finally:
        env.close()
    assert rec["stop_reason"] == "stop_token" and rec["chunks"] == 1
    start, end = np.asarray(rec["trajectory"][0]), np.asarray(rec["final_pose"])
    assert abs(np.angle(np.exp(1j * (end[2] - start[2])))) > 0.3  # the turn before STOP ran
    assert np.hypot(*(end[:2] - start[:2])) < 0.1  # the forward move after it did not


def test_draw_aux_marks_box_and_map_point():
    frame = np.zeros((320, 384, 3), np.uint8)
    out = draw_aux(frame, {"nav_bbox": np.array([[0.25, 0.25, 0.75, 0.75]]), "nav_map_uv": np.array([[0.5, 0.9]])})
    assert (out[80, 96:288] == [255, 0, 255]).all()  # top edge of the box
    assert (out[int(0.9 * 320), 192] == [0, 255, 255]).all()
    assert frame.sum() == 0  # the input is left alone


def test_report_merges_runs_with_shared_starts(tmp_path, capsys):
    kw = dict(episodes=2, seed=8, video_episodes=())
    evaluate(EvalConfig(policy="expert", **kw), tmp_path / "expert", progress=False)
    evaluate(EvalConfig(policy="zero", **kw), tmp_path / "zero", progress=False)
    assert main(["report", str(tmp_path / "expert"), str(tmp_path / "zero"), "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| expert |" in md and "| zero |" in md and "2 initial configurations are shared" in md
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    by = {r["name"]: r["summary"] for r in data["rows"]}
    assert by["expert"]["E_pos_cm"]["overall"] < by["zero"]["E_pos_cm"]["overall"]
    assert (tmp_path / "rep" / "trajectories_grid.png").stat().st_size > 10_000
    # bootstrap intervals, paired with the first run (same starts): zero minus expert > 0
    iv = {r["name"]: r for r in data["intervals"]}
    assert iv["zero"]["paired_with"] == "expert" and iv["zero"]["E_pos"]["diff"] > 0
    assert iv["expert"]["E_pos"]["diff"] == 0.0 and "vs expert" in md
    assert main(["report", str(tmp_path / "expert"), str(tmp_path / "zero"), "--out",
                 str(tmp_path / "rep3"), "--names", "E,Z"]) == 0
    assert "| Z |" in (tmp_path / "rep3" / "report.md").read_text()
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r2")]) == 2
    assert "results.json" in capsys.readouterr().err


@pytest.mark.parametrize("n", [1, 8, 11, 20])
def test_run_colors_are_distinct(n):
    import matplotlib.colors as mcolors

    from uniwam_sim.reports import run_colors

    rgba = [mcolors.to_rgba(c) for c in run_colors(n)]
    assert len(rgba) == n and len(set(rgba)) == n  # no two runs of one grid share a colour
