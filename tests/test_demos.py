"""Demo generation (CLI), resume, window splitting, EEF labels within 3 px of the rendered gripper,
and the npz export for the policy package."""

import json

import numpy as np
import pytest

from uniwam_sim.cli import main
from uniwam_sim.datagen.windows import (
    IDLE_WEIGHT,
    WindowRule,
    sampling_probabilities,
    split_windows,
)


def test_window_split_crafted_trajectory():
    # 0..39 base drives, arms still; 40..79 base still, arm 0 moves.
    T = 80
    base = np.zeros((T, 3))
    base[:40, 0] = np.linspace(0, 2, 40)
    base[40:, 0] = 2.0
    eef = np.zeros((T, 1, 3))
    eef[40:, 0, 2] = np.linspace(0, 0.3, 40)
    grip = np.ones((T, 1))
    w = split_windows(base, eef, grip, WindowRule(horizon=10, stride=10))
    nav = [x for x in w if x.stream == "nav"]
    man = [x for x in w if x.stream == "manip"]
    assert [x.active for x in nav] == [True] * 4 + [False] * 4
    assert [x.active for x in man] == [False] * 4 + [True] * 4
    assert all(x.weight == IDLE_WEIGHT["nav"] for x in nav if not x.active)
    assert all(x.weight == IDLE_WEIGHT["manip"] for x in man if not x.active)
    assert IDLE_WEIGHT == {"manip": 0.20, "nav": 0.15}
    q = sampling_probabilities({"mm": (0.3, w), "other": (0.7, man[4:])}, "manip")
    assert abs(q["mm"].sum() - 0.3) < 1e-12 and abs(q["other"].sum() - 0.7) < 1e-12
    assert q["mm"][0] / q["mm"][-1] == pytest.approx(0.2)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("demos")
    rc = main(["demos", "--task", "single-tray", "--episodes", "1", "--seed", "0", "--out", str(d),
               "--width", "128", "--height", "96", "--quiet"])
    assert rc == 0
    return d


def test_manifest_and_resume(demo_dir):
    rows = [json.loads(x) for x in (demo_dir / "manifest.jsonl").read_text().splitlines()]
    assert len(rows) == 1
    r = rows[0]
    assert set(r) >= {"id", "path", "sha256", "success", "embodiment", "task"}
    assert r["success"] is True and r["task"] == "single-tray" and r["embodiment"] == "agilex_single_arm"
    mtime = (demo_dir / r["path"]).stat().st_mtime_ns
    assert main(["demos", "--task", "single-tray", "--episodes", "1", "--seed", "0", "--out", str(demo_dir),
                 "--width", "128", "--height", "96", "--quiet"]) == 0
    assert (demo_dir / r["path"]).stat().st_mtime_ns == mtime  # valid episode skipped


def test_labels_within_3px_of_rendered_gripper(demo_dir):
    from uniwam_sim.datagen.labels import _load

    assert main(["label-eef", "--data", str(demo_dir), "--quiet"]) == 0
    row = json.loads((demo_dir / "manifest.jsonl").read_text().splitlines()[0])
    stem = (demo_dir / row["path"]).with_suffix("")
    rep = json.loads(open(f"{stem}.labels_report.json").read())
    assert rep["complete"] and len(rep["calibration"]["digest"]) == 64
    z = np.load(f"{stem}.labels.npz")
    seg = _load(demo_dir / row["path"])["seg"]
    vis = np.argwhere(z["quality"] == 1)
    assert len(vis) > 0.5 * len(seg)
    for t, i in vis[::5]:
        ys, xs = np.nonzero(seg[t] == i + 1)
        u, v = z["uv_vis"][t, i]
        assert np.sqrt(((xs - u) ** 2 + (ys - v) ** 2).min()) <= 3.0


def test_export_npz_contract(demo_dir, tmp_path):
    pytest.importorskip("torch")
    from uniwam_policy.data import validate_episode

    assert main(["label-eef", "--data", str(demo_dir), "--quiet"]) == 0
    assert main(["export", "npz", "--data", str(demo_dir), "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("*.npz"))
    assert [f.name for f in files] == ["single-tray_0_00000.manip.npz"]  # a fixed robot: no nav episode
    ep = dict(np.load(files[0], allow_pickle=False))
    ep = {k: (str(v) if v.dtype.kind == "U" else v) for k, v in ep.items()}
    validate_episode(ep)  # extra keys (success) are accepted
    assert ep["eef"].shape[1] == 20 and ep["active"].any() and ep["stream"] == "manip"
    assert ep["success"].shape == () and bool(ep["success"]) is True  # the manifest row's
    # The canvas: main view on top, the single wrist camera as a full-width panel below.
    from uniwam_policy.data import obs_canvas

    from uniwam_sim.datagen.export import Recording

    rec = Recording(demo_dir / "episodes" / "single-tray_0_00000.mcap")
    assert rec.roles == {"main": "main", "wrists": ["wrist"], "nav": None}
    assert ep["frames"].shape == (len(rec), 96, 128, 3)
    for t in (0, len(rec) // 2, len(rec) - 1):
        imgs = rec.images(t)
        assert set(imgs) == {"main", "wrist"}
        np.testing.assert_array_equal(ep["frames"][t], obs_canvas({"images": imgs}, "manip", (96, 128)))
        main_only = obs_canvas({"images": {"main": imgs["main"]}}, "manip", (96, 128))
        assert np.abs(ep["frames"][t].astype(int) - main_only).mean() > 1  # the wrist panel is there


def test_exported_gripper_target_is_the_command_not_the_measured_opening(demo_dir, tmp_path):
    from uniwam_sim.datagen.export import Recording, episode_arrays

    assert main(["label-eef", "--data", str(demo_dir), "--quiet"]) == 0
    rec = Recording(demo_dir / "episodes" / "single-tray_0_00000.mcap")
    ep = episode_arrays(rec, compose=False)
    cmd = np.array([t["gripper_cmd"][0] for t in rec.ticks])
    measured = np.array([t["eef_cam"][0][9] for t in rec.ticks])
    np.testing.assert_array_equal(ep["eef"][:, 9], cmd.astype(np.float32))
    # while the tray is held the command is closed (0) but the fingers stop on it
    holding = (cmd < 0.05) & (measured > 0.2)
    assert holding.sum() > 10, (cmd.min(), measured.max())


def test_episode_is_deterministic(tmp_path):
    from uniwam_sim.datagen.demos import record_episode
    from uniwam_sim.fileio import sha256_file as sha256

    a = record_episode("single-tray", 7, tmp_path / "a.mcap", image_size=(64, 48), max_ticks=100)
    b = record_episode("single-tray", 7, tmp_path / "b.mcap", image_size=(64, 48), max_ticks=100)
    assert a == b and a["ticks"] == 100 and sha256(tmp_path / "a.mcap") == sha256(tmp_path / "b.mcap")


def test_export_npz_workers_match_serial(tmp_path):
    pytest.importorskip("torch")
    d = tmp_path / "demos"
    assert main(["demos", "--task", "single-tray", "--episodes", "2", "--seed", "3", "--out", str(d), "--width", "64",
                 "--height", "48", "--max-ticks", "40", "--quiet"]) == 0
    assert main(["label-eef", "--data", str(d), "--quiet"]) == 0
    outs = {}
    for w in (1, 2):
        outs[w] = tmp_path / f"npz{w}"
        assert main(["export", "npz", "--data", str(d), "--out", str(outs[w]), "--workers", str(w)]) == 0
    names = sorted(p.name for p in outs[1].iterdir())
    assert len([n for n in names if n.endswith(".npz")]) == 2 and names == sorted(p.name for p in outs[2].iterdir())
    for n in names:
        if n.endswith(".npz"):
            a, b = np.load(outs[1] / n, allow_pickle=False), np.load(outs[2] / n, allow_pickle=False)
            assert set(a.files) == set(b.files)
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{n}:{k}")
        else:
            assert (outs[1] / n).read_text() == (outs[2] / n).read_text()
    with pytest.raises(ValueError, match="workers must be an int >= 1"):
        from uniwam_sim.datagen.export import export_npz

        export_npz(d, tmp_path / "bad", workers=0)
