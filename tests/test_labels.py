"""EEF label steps (report Alg. 2): interpolation within valid segments, hysteresis, gap filling
and short-run removal, quality codes."""

import numpy as np
import pytest

from uniwam_sim.datagen.labels import (
    LabelError,
    LabelParams,
    fill_gaps,
    hysteresis,
    interpolate_valid,
    remove_short_runs,
    visibility,
)


def test_hysteresis_needs_a_band():
    with pytest.raises(LabelError):
        hysteresis(np.zeros(3), 0.1, 0.3)
    with pytest.raises(LabelError):
        LabelParams(eta_in=0.2, eta_out=0.2)


def test_hysteresis_switches_on_high_off_low():
    s = np.array([0.0, 0.2, 0.35, 0.2, 0.12, 0.05, 0.2, 0.31, np.nan, 0.5])
    z = hysteresis(s, eta_in=0.3, eta_out=0.1)
    # on at 0.35, stays on through 0.2 and 0.12 (above eta_out), off at 0.05, stays off at 0.2,
    # on at 0.31, NaN (invalid) forces off, on again at 0.5.
    assert z.tolist() == [False, False, True, True, True, False, False, True, False, True]


def test_fill_gaps_only_interior_and_short():
    z = np.array([1, 1, 0, 0, 1, 1, 0, 0, 0, 0, 1, 0], bool)
    out = fill_gaps(z, n_gap=3)
    assert out.tolist() == [1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 1, 0]  # 4-gap kept, trailing gap kept
    allowed = np.ones(12, bool)
    allowed[3] = False  # an invalid frame in the gap: never filled
    assert fill_gaps(z, 3, allowed)[2:4].tolist() == [False, False]


def test_remove_short_runs():
    z = np.array([1, 0, 1, 1, 0, 1, 1, 1, 0, 1], bool)
    assert remove_short_runs(z, 3).tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 0, 0]


def test_interpolation_stays_inside_valid_segments():
    valid = np.array([1, 1, 1, 0, 0, 1, 1, 1], bool)
    frames = np.array([0, 2, 4, 6])
    scores = np.array([0.0, 1.0, 5.0, 3.0])
    out = interpolate_valid(frames, scores, valid)
    np.testing.assert_allclose(out[:3], [0.0, 0.5, 1.0])
    assert np.isnan(out[3:5]).all()
    np.testing.assert_allclose(out[5:], [3.0, 3.0, 3.0])  # only frame 6 scored in this segment


class _Const:
    name = "const"

    def __init__(self, s):
        self.s = s

    def __call__(self, episode, uv, frames):
        return self.s[frames]


def test_quality_codes():
    T = 12
    s = np.zeros((T, 2))
    s[2:10, 0] = 0.9
    valid = np.ones((T, 2), bool)
    valid[:, 1] = False
    valid[0, 0] = False
    v = visibility({}, np.zeros((T, 2, 2)), valid, _Const(s), LabelParams(n_gap=2, n_run=2))
    q = v["quality"]
    assert q[0, 0] == 0 and q[1, 0] == 2 and (q[2:10, 0] == 1).all() and (q[10:, 0] == 2).all()
    assert (q[:, 1] == 0).all()


def test_dino_scorer_scores_patches_and_skips_points_behind_the_camera(tmp_path):
    """A TorchScript stand-in for the DINOv2 backbone (fixed tokens: the patch at row 4, column
    8 matches the positive prototype). A point projected behind the camera (NaN) gets no score
    instead of crashing the labeller."""
    torch = pytest.importorskip("torch")
    from uniwam_sim.datagen.labels import DinoPrototypeScorer

    D = 8
    tok = torch.zeros(1, 256, D)
    tok[..., 1] = 1.0  # every patch: background
    tok[0, 4 * 16 + 8] = torch.eye(D)[0]  # one patch: the gripper

    class Backbone(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("tok", tok)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.tok.expand(x.shape[0], -1, -1)

    torch.jit.script(Backbone()).save(str(tmp_path / "dino.pt"))
    np.savez(tmp_path / "proto.npz", pos=np.eye(D)[:1], neg=np.eye(D)[1:2])
    scorer = DinoPrototypeScorer(str(tmp_path / "dino.pt"), str(tmp_path / "proto.npz"))
    H, W = 64, 96
    episode = {"frames": np.zeros((2, H, W, 3), np.uint8)}
    uv = np.array([[[8.5 * W / 16, 4.5 * H / 16], [np.nan, np.nan]],
                   [[0.5 * W / 16, 0.5 * H / 16], [1.0, 1.0]]])  # (T, points, 2)
    out = scorer(episode, uv, np.array([0, 1]))
    assert out[0, 0] == pytest.approx(1.0)  # on the gripper patch: cos 1 to pos, 0 to neg
    assert np.isnan(out[0, 1])  # behind the camera
    assert out[1, 0] == pytest.approx(-1.0) and out[1, 1] == pytest.approx(-1.0)  # background
    with pytest.raises(LabelError, match="does not exist"):
        DinoPrototypeScorer(str(tmp_path / "missing.pt"), str(tmp_path / "proto.npz"))


def test_labels_cut_off_before_their_report_are_not_accepted(tmp_path, monkeypatch):
    """A label-eef run killed after writing the new labels but before their report must not pass
    the completeness check (the old report describes the old labels: same episode sha256)."""
    import json

    import uniwam_sim.datagen.labels as labels
    from uniwam_sim.datagen.demos import record_episode
    from uniwam_sim.datagen.export import ExportError, episode_arrays
    from uniwam_sim.fileio import sha256_file

    mcap = tmp_path / "episodes" / "ep.mcap"
    mcap.parent.mkdir()
    record_episode("single-tray", 3, mcap, image_size=(64, 48), max_ticks=40)
    row = {"id": "ep", "path": "episodes/ep.mcap", "sha256": sha256_file(mcap), "success": True}
    (tmp_path / "manifest.jsonl").write_text(json.dumps(row) + "\n")
    lab, rep = tmp_path / "episodes" / "ep.labels.npz", tmp_path / "episodes" / "ep.labels_report.json"

    labels.label_episode(mcap)
    assert labels.check_complete(tmp_path) == []
    assert json.loads(rep.read_text())["labels_sha256"] == sha256_file(lab)
    old_report, old_labels = rep.read_text(), sha256_file(lab)

    def killed(*_a, **_kw):
        raise KeyboardInterrupt  # the process dies between the two writes

    monkeypatch.setattr(labels, "write_text_atomic", killed)
    with pytest.raises(KeyboardInterrupt):
        labels.label_episode(mcap, LabelParams(eta_in=0.95, eta_out=0.9))
    assert sha256_file(lab) != old_labels and rep.read_text() == old_report  # new labels, old report
    assert sorted(p.name for p in lab.parent.iterdir()) == ["ep.labels.npz", "ep.labels_report.json", "ep.mcap"]
    assert labels.check_complete(tmp_path) == ["ep"]
    with pytest.raises(ExportError, match="not the labels file its report"):
        episode_arrays(mcap, sha256=row["sha256"], compose=False)

    monkeypatch.undo()
    labels.label_episode(mcap)  # a complete rerun makes them consistent again
    assert labels.check_complete(tmp_path) == []
