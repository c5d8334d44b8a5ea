"""Wrist cameras in demos and the two-stream export of mobile-manipulation demos.

One short mobile demo (``mm-sort-cubes``, short start range, 112 ticks: about 80 ticks of driving,
then the arms start) is recorded through the CLI with lossless images, labelled and exported.
The exported canvases are checked pixel for pixel against ``obs_canvas`` of the observations an
evaluator-made env returns when the recorded actions are replayed.
"""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from uniwam_sim.cli import main
from uniwam_sim.datagen.demos import FORMAT

TASK, SEED, TICKS, W, H = "mm-sort-cubes", 1, 112, 64, 48


def _demos(out, *extra):
    return main(["demos", "--task", TASK, "--episodes", "1", "--seed", str(SEED), "--out", str(out), "--width", str(W),
                 "--height", str(H), "--range", "short", "--max-ticks", str(TICKS), "--quiet", *extra])


@pytest.fixture(scope="module")
def mm(tmp_path_factory):
    d = tmp_path_factory.mktemp("mm")
    data, npz = d / "demos", d / "npz"
    assert _demos(data, "--image-format", "png") == 0
    assert main(["label-eef", "--data", str(data), "--quiet"]) == 0
    row = json.loads((data / "manifest.jsonl").read_text().splitlines()[0])
    npz.mkdir()
    (npz / f"{row['id']}.npz").write_bytes(b"an export of the single-stream exporter")
    assert main(["export", "npz", "--data", str(data), "--out", str(npz)]) == 0
    return SimpleNamespace(data=data, npz=npz, row=row, mcap=data / row["path"])


def _npz(p):
    return {k: (str(v) if v.dtype.kind == "U" else v) for k, v in np.load(p, allow_pickle=False).items()}


def test_mobile_demo_records_every_camera_and_the_expert_phase(mm):
    from uniwam_sim.recording import read_episode

    tp = read_episode(mm.mcap)["topics"]
    meta = tp["/episode"][0][1]
    assert meta["format"] == FORMAT and meta["roles"] == {"main": "manip", "wrists": ["wrist_left", "wrist_right"], "nav": "nav"}
    ticks = [m for _, m in tp["/tick"]]
    assert len(ticks) == TICKS + 1 and mm.row["ticks"] == TICKS
    for role in ("manip", "wrist_left", "wrist_right", "nav"):
        imgs = [m for _, m in tp[f"/camera/{role}/image"]]
        assert len(imgs) == TICKS + 1 and {m["format"] for m in imgs} == {"png"}
        assert imgs[0]["image"].shape == (H, W, 3)
    views = [tp[f"/camera/{r}/image"][5][1]["image"].astype(int) for r in ("manip", "wrist_left", "wrist_right", "nav")]
    assert min(np.abs(a - b).mean() for i, a in enumerate(views) for b in views[i + 1:]) > 5  # four different cameras
    phase = "".join("n" if t["phase"] == "nav" else "m" for t in ticks)
    n_nav = phase.count("n")
    assert 0 < n_nav < TICKS - 16 and phase == "n" * n_nav + "m" * (len(phase) - n_nav)  # drive, then manipulate
    base = np.array([t["base_pose"] for t in ticks])
    assert np.hypot(*(base[n_nav] - base[0])[:2]) > 0.2  # the base drives in the nav phase ...
    assert np.abs(base[n_nav:] - base[n_nav]).max() < 0.01  # ... and stays parked in the manip phase
    lab = [t["nav"] for t in ticks]
    assert set(lab[0]) >= {"map_uv", "map_uv_valid", "bbox", "bbox_valid"}
    assert sum(x["bbox_valid"] for x in lab) > TICKS // 2 and any(x["map_uv_valid"] for x in lab)
    for x in lab:
        if x["bbox_valid"]:
            u0, v0, u1, v1 = x["bbox"]
            assert 0 <= u0 < u1 <= 1 and 0 <= v0 < v1 <= 1
        if x["map_uv_valid"]:
            assert 0 <= x["map_uv"][0] <= 1 and 0 <= x["map_uv"][1] <= 1


def test_exported_canvases_equal_obs_canvas_of_the_replayed_env(mm):
    """Train/closed-loop parity: the npz frames are what ``Policy.infer`` composes from the env."""
    from uniwam_policy.data import obs_canvas

    from uniwam_sim.recording import read_episode
    from uniwam_sim.registry import make

    manip, nav = _npz(mm.npz / f"{mm.row['id']}.manip.npz"), _npz(mm.npz / f"{mm.row['id']}.nav.npz")
    actions = [m for _, m in read_episode(mm.mcap, topics=["/action"])["topics"]["/action"]]
    env = make(TASK, image_size=(W, H))  # as the evaluator makes it: every camera role rendered
    try:
        obs, _ = env.reset(seed=mm.row["reset_seed"], options={"range": "short"})
        checked = 0
        for a in [None, *actions]:
            if a is not None:
                obs, *_ = env.step({k: np.asarray(v) for k, v in a.items()})
            t = env.ticks
            assert set(obs["images"]) == {"nav", "manip", "wrist_left", "wrist_right"}
            np.testing.assert_array_equal(manip["frames"][t], obs_canvas(obs, "manip", (H, W)))
            np.testing.assert_array_equal(nav["frames"][t], obs_canvas(obs, "nav", (H, W), nav_wrists=True))
            np.testing.assert_allclose(manip["state"][t], obs["state"], atol=1e-6)
            # the exported extrinsic is the one a base-frame policy reads from the observation
            np.testing.assert_allclose(manip["T_base_cam"][t], obs["T_base_cam"], atol=1e-5)
            checked += 1
    finally:
        env.close()
    assert checked == len(actions) + 1 > 5
    # The canvas really carries the wrist panels: its bottom quarter is not the main view's.
    main_only = obs_canvas({"images": {"manip": obs["images"]["manip"]}}, "manip", (H, W))
    assert np.abs(manip["frames"][-1][3 * H // 4:].astype(int) - main_only[3 * H // 4:]).mean() > 5
    # ... and so does the nav canvas of a mobile-manipulation demo (the report's nav stream sees the wrists)
    nav_only = obs_canvas(obs, "nav", (H, W))
    assert bool(nav["nav_wrists"]) and np.abs(nav["frames"][-1][3 * H // 4:].astype(int) - nav_only[3 * H // 4:]).mean() > 5


def test_one_mobile_demo_gives_a_nav_and_a_manip_episode(mm):
    from uniwam_policy.data import from_directory, window_targets

    from uniwam_sim.recording import read_episode

    i = mm.row["id"]
    assert sorted(p.name for p in mm.npz.iterdir()) == [f"{i}.manip.npz", f"{i}.nav.npz", f"{i}.windows.json"]
    src = from_directory(str(mm.npz))
    eps = {src[k]["stream"]: src[k] for k in range(len(src))}
    assert len(src) == 2 and set(eps) == {"nav", "manip"}
    nav, manip = eps["nav"], eps["manip"]
    ticks = [m for _, m in read_episode(mm.mcap, topics=["/tick"])["topics"]["/tick"]]
    np.testing.assert_allclose(nav["base_pose"], [t["base_pose"] for t in ticks], atol=1e-6)
    np.testing.assert_allclose(nav["state"], manip["state"])
    assert nav["instruction"] == manip["instruction"] != ""
    assert nav["frames"].shape == manip["frames"].shape == (TICKS + 1, H, W, 3)
    assert nav["bbox_valid"].sum() > TICKS // 2 and nav["map_uv_valid"].any()
    np.testing.assert_array_equal(nav["map_uv_valid"], [t["nav"]["map_uv_valid"] for t in ticks])
    assert ((nav["bbox"] >= 0) & (nav["bbox"] <= 1)).all() and ((nav["map_uv"] >= 0) & (nav["map_uv"] <= 1)).all()
    tgt, val = window_targets(nav, 0, 16)
    assert np.isfinite(tgt).all() and val[:, :3].all() and np.abs(tgt[:, 0]).max() > 0.01  # the base drives forward
    # The nav windows: active while the expert drives, idle once the base is parked at the table.
    wins = json.loads((mm.npz / f"{i}.windows.json").read_text())
    n_nav = sum(t["phase"] == "nav" for t in ticks)
    nw = [w for w in wins if w["stream"] == "nav"]
    assert nw[0]["active"] and all(not w["active"] and w["weight"] == 0.15 for w in nw if w["start"] >= n_nav)
    assert {w["stream"] for w in wins} == {"nav", "manip"} and len(nw) == len(wins) - len(nw)
    # The manip frames' active flag marks the frames at which an arm moves: none while the base
    # drives with the arms still (16-frame windows once flagged ~15 driving frames before them).
    act = manip["active"]
    assert act[n_nav:].any() and not act[: n_nav - 1].any()


def test_moving_frames_marks_the_frames_at_which_an_arm_moves():
    from uniwam_sim.datagen.windows import moving_frames

    T = 60
    T_be = np.tile(np.eye(4), (T, 2, 1, 1))  # (T, 2 arms, 4, 4)
    grip = np.ones((T, 2))
    T_be[20:31, 0, 0, 3] = np.linspace(0.0, 0.05, 11)  # arm 0 moves 5 mm a frame, frames 20..30
    T_be[31:, 0, 0, 3] = 0.05
    T_be[:, 1, 0, 3] = 1e-5 * np.random.default_rng(0).standard_normal(T)  # arm 1 jitters, 10 um
    grip[45:, 1] = 0.0  # arm 1 closes its gripper at frame 45
    a, b = np.deg2rad(np.arange(T) * 2.0), np.zeros(T)  # and a pure wrist turn, 2 deg a frame, 50..54
    b[50:55] = a[50:55] - a[50]
    b[55:] = b[54]
    c, s = np.cos(b), np.sin(b)
    T_be[:, 0, 0, 0], T_be[:, 0, 0, 1], T_be[:, 0, 1, 0], T_be[:, 0, 1, 1] = c, -s, s, c
    act = moving_frames(T_be, grip)
    assert act.shape == (T,) and act.dtype == bool
    assert np.flatnonzero(act).tolist() == [*range(20, 31), 44, 45, *range(50, 55)]
    with pytest.raises(ValueError, match=r"\(T, A, 4, 4\)"):
        moving_frames(T_be[:, :, :3], grip)


def test_npz_export_is_deterministic(mm, tmp_path):
    assert main(["export", "npz", "--data", str(mm.data), "--out", str(tmp_path)]) == 0
    for p in sorted(tmp_path.iterdir()):
        assert p.read_bytes() == (mm.npz / p.name).read_bytes(), p.name


def test_lerobot_export_carries_wrist_and_nav_videos(mm, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    import imageio.v2 as imageio

    from uniwam_sim.recording import read_episode

    out = tmp_path / "lerobot"
    assert main(["export", "lerobot", "--data", str(mm.data), "--out", str(out)]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    tp = read_episode(mm.mcap)["topics"]
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    for key, role in (("main", "manip"), ("wrist_left", "wrist_left"), ("wrist_right", "wrist_right"), ("nav", "nav")):
        k = f"observation.images.{key}"
        assert info["features"][k]["dtype"] == "video" and info["features"][k]["shape"] == [H, W, 3]
        assert eps[0][f"videos/{k}/to_timestamp"] == pytest.approx((TICKS + 1) / 15)
        with imageio.get_reader(out / "videos" / k / "chunk-000" / "file-000.mp4") as r:
            frames = [f for f in r]
        assert len(frames) == TICKS + 1
        rec = [m["image"] for _, m in tp[f"/camera/{role}/image"]]
        err = np.abs(frames[40].astype(int) - rec[40]).mean()
        others = [np.abs(frames[40].astype(int) - tp[f"/camera/{o}/image"][40][1]["image"]).mean()
                  for o in ("manip", "wrist_left", "wrist_right", "nav") if o != role]
        assert err < 8 and err < min(others)  # this camera's frames, not another's


def test_old_format_rows_are_recorded_again_and_stale_labels_refused(mm, tmp_path):
    import shutil

    from uniwam_sim.datagen.export import ExportError, Recording
    from uniwam_sim.recording import EpisodeWriter

    data = tmp_path / "demos"
    shutil.copytree(mm.data, data)
    mf = data / "manifest.jsonl"
    old = {k: v for k, v in mm.row.items() if k not in ("format", "image_format", "max_ticks", "range")}
    mf.write_text(json.dumps(old) + "\n")  # a row as the first demos version wrote it
    mcap = data / mm.row["path"]
    mtime = mcap.stat().st_mtime_ns
    assert _demos(data, "--image-format", "png") == 0  # same arguments: the episode is recorded again
    row = json.loads(mf.read_text().splitlines()[0])
    # Recorded again, byte for byte the same (the episode is deterministic).
    assert mcap.stat().st_mtime_ns != mtime and row["format"] == FORMAT and row["sha256"] == mm.row["sha256"]
    assert not mcap.with_suffix(".labels.npz").exists()  # labels of the earlier recording are gone
    assert main(["export", "npz", "--data", str(data), "--out", str(tmp_path / "npz")]) == 2
    assert main(["label-eef", "--data", str(data), "--quiet"]) == 0
    rep = json.loads(mcap.with_suffix(".labels_report.json").read_text())
    assert rep["episode_sha256"] == row["sha256"]
    rep["episode_sha256"] = "0" * 64  # labels of another recording of this id
    mcap.with_suffix(".labels_report.json").write_text(json.dumps(rep))
    assert main(["export", "npz", "--data", str(data), "--out", str(tmp_path / "npz")]) == 2
    # Every recording setting is part of a row: another codec, size, cap or range records again.
    from uniwam_sim.datagen.demos import DemoConfig, _valid

    cfg = dict(task=TASK, episodes=1, seed=SEED, image_size=(W, H), image_format="png", max_ticks=TICKS, range="short")
    assert _valid(row, data, DemoConfig(**cfg))
    for k, v in (("image_format", "jpeg"), ("image_size", (W, W)), ("max_ticks", None), ("range", "mid")):
        assert not _valid(row, data, DemoConfig(**(cfg | {k: v})))
    # An MCAP of the first layout (no format, main camera only) is refused with the way out.
    with EpisodeWriter(tmp_path / "v1.mcap") as w:
        w.json("/episode", 0, {"task": TASK, "main_role": "manip", "arms": ["left", "right"]})
    with pytest.raises(ExportError, match="uniwam-sim demos"):
        Recording(tmp_path / "v1.mcap")
