"""MAP-Data generation: determinism, resume after SIGKILL, manifest, labels, dataset, plots."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uniwam_sim import se2
from uniwam_sim.mapdata.generate import (
    MANIFEST_KEYS,
    GenConfig,
    generate,
    load_manifest,
    sha256_file,
)
from uniwam_sim.recording import read_episode

ARGS = ["--scenes", "2", "--targets-per-scene", "1", "--episodes-per-target", "2", "--seed", "5",
        "--image-size", "64x48", "--rooms", "1", "--quiet"]
CFG = GenConfig(scenes=2, targets_per_scene=1, episodes_per_target=2, seed=5, image_size=(64, 48), n_rooms=1)


def _cli(out, *extra):
    return [sys.executable, "-m", "uniwam_sim.cli", "mapdata", *ARGS, "--out", str(out), *extra]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    summary = generate(CFG, out, workers=1, progress=False)
    assert summary["episodes"] >= 3, summary
    return out


def _files(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted((out / "episodes").rglob("*.mcap"))}


def test_manifest_rows(reference):
    rows = [json.loads(line) for line in (reference / "manifest.jsonl").read_text().splitlines()]
    assert [r["id"] for r in rows] == sorted(r["id"] for r in rows)
    for r in rows:
        assert set(MANIFEST_KEYS) <= set(r)
        assert sha256_file(reference / r["path"]) == r["sha256"]
        assert len(r["instructions"]) == 5 and len(r["map"]) == 3 and len(r["initial_pose"]) == 3
        assert r["id"].startswith("s5-")
        # The executed end pose is the one recorded, within the S3 tolerance of the MAP.
        err = np.hypot(r["final_pose"][0] - r["map"][0], r["final_pose"][1] - r["map"][1])
        assert err <= 0.03 and r["quality"]["final_pos_error_m"] == pytest.approx(err)
        # The batched tracking check's planar model predicts the full-robot execution.
        summary = read_episode(reference / r["path"], topics=["/episode/summary"], decode_images=False)
        q = summary["topics"]["/episode/summary"][0][1]
        np.testing.assert_allclose(q["quality"]["predicted_final_pose"], r["final_pose"], atol=1e-3)
    cur = list((reference / "curation").glob("*.json"))
    assert len(cur) == 2 and all("rejections" in json.loads(p.read_text()) for p in cur)


def test_labels_match_projection_and_actions(reference):
    row = json.loads((reference / "manifest.jsonl").read_text().splitlines()[0])
    ep = read_episode(reference / row["path"])
    t = ep["topics"]
    meta = t["/episode"][0][1]
    labels = [m for _, m in t["/labels"]]
    images = t["/camera/nav/image"]
    actions = [m for _, m in t["/action"]]
    assert len(labels) == len(images) == row["frames"] and len(actions) == row["frames"] - 1
    assert images[0][1]["image"].shape == (48, 64, 3)
    # Timestamps are tick counts at 15 Hz.
    assert [ts for ts, _ in t["/labels"]][:3] == [0, round(1e9 / 15), round(2e9 / 15)]
    # Actions are the executed increments between consecutive labelled poses.
    poses = np.array([m["base_pose"] for m in labels])
    np.testing.assert_allclose(np.array([a["nav"] for a in actions]), se2.relative(poses[:-1], poses[1:]), atol=1e-9)
    # u_t (eq. map-image-projection) against an independent pinhole computation from the base
    # pose and the nav camera's mounting in cobot_magic.xml (pos (-0.004, 0, 1.25), tilted 12
    # deg down: MuJoCo axes x=(0,-1,0), y=(0.2079, 0, 0.9781)).
    K = np.array(meta["intrinsics"]["nav"])
    assert K[0, 2] == pytest.approx((64 - 1) / 2)
    x_cam, y_cam = np.array([0.0, -1.0, 0.0]), np.array([0.2079, 0.0, 0.9781])
    y_cam /= np.linalg.norm(y_cam)
    z_cam = np.cross(x_cam, y_cam)
    checked = 0
    for r in [json.loads(x) for x in (reference / "manifest.jsonl").read_text().splitlines()]:
        for _, lab in read_episode(reference / r["path"], topics=["/labels"], decode_images=False)["topics"]["/labels"]:
            rel = se2.relative(np.array(lab["base_pose"]), np.array(r["map"]))
            p = np.array([rel[0] + 0.004, rel[1], -1.25])
            X, Y, Z = p @ x_cam, -(p @ y_cam), -(p @ z_cam)
            uv = [K[0, 0] * X / Z + K[0, 2], K[1, 1] * Y / Z + K[1, 2]]
            inside = Z > 0 and -0.5 <= uv[0] < 63.5 and -0.5 <= uv[1] < 47.5
            assert lab["map_uv_valid"] == inside
            if inside:
                np.testing.assert_allclose(lab["map_uv_px"], uv, atol=0.2)  # px; mount rounded to 4 digits
                assert lab["map_uv"] == pytest.approx([uv[0] / 64, uv[1] / 48], abs=0.2 / 48)
                checked += 1
    assert checked >= 5
    # The target is in view at the start (observation poses require it), and at the MAP the
    # MAP point is under the robot: out of view.
    assert labels[0]["bbox_valid"] and not labels[-1]["map_uv_valid"]
    assert all(0 <= c <= 1 for c in labels[0]["bbox"])


def test_same_seed_byte_identical_and_worker_count_independent(reference, tmp_path):
    out = tmp_path / "w2"
    generate(CFG, out, workers=2, progress=False)
    assert _files(out) == _files(reference)
    assert (out / "manifest.jsonl").read_bytes() == (reference / "manifest.jsonl").read_bytes()


def test_resume_after_sigkill(reference, tmp_path):
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(_cli(out, "--workers", "2"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=env, start_new_session=True)
    deadline = time.time() + 120
    killed_mid_episode = False
    try:
        while time.time() < deadline and proc.poll() is None:
            mf = out / "manifest.jsonl"
            rows = mf.read_text().count("\n") if mf.exists() else 0
            partial = list(out.rglob("*.mcap.tmp"))
            if rows >= 1 and partial:
                killed_mid_episode = True
                break
            time.sleep(0.05)
        assert proc.poll() is None, "generation finished before it could be killed; enlarge the run"
        os.kill(proc.pid, signal.SIGKILL)  # the parent only: workers must die with it (PDEATHSIG)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert killed_mid_episode
    time.sleep(0.5)
    done_before = load_manifest(out)
    assert len(done_before) < len(load_manifest(reference))
    rerun = subprocess.run(_cli(out, "--workers", "1"), capture_output=True, text=True, env=env, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    rows = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids))  # no duplicate
    assert _files(out) == _files(reference)  # none missing, none corrupt (byte-identical)
    assert (out / "manifest.jsonl").read_bytes() == (reference / "manifest.jsonl").read_bytes()
    assert not list(out.rglob("*.tmp"))
    assert json.loads(rerun.stdout.strip().splitlines()[-1])["resumed"] == len(done_before)


def test_rerun_with_other_arguments_refuses(reference):
    from uniwam_sim.errors import UniwamError

    with pytest.raises(UniwamError, match="other arguments"):
        generate(GenConfig(scenes=2, targets_per_scene=1, episodes_per_target=2, seed=6, image_size=(64, 48), n_rooms=1),
                 reference, progress=False)


def test_dataset_windows_and_npz_export(reference, tmp_path):
    from uniwam_policy.data import from_directory, window_targets

    from uniwam_sim.mapdata.dataset import MapDataWindows, export_npz, load_episode

    ds = MapDataWindows(reference, horizon=32, n_obs=2)
    row = ds.rows[0]
    assert len(ds) == sum(r["frames"] - 1 for r in ds.rows)
    w = ds[3]
    assert tuple(w["frames"].shape) == (2, 48, 64, 3) and tuple(w["actions"].shape) == (32, 3)
    assert tuple(w["aux"].shape) == (32, 6) and w["instruction"] in row["instructions"]
    paths = export_npz(reference, tmp_path / "npz")
    src = from_directory(str(tmp_path / "npz"))
    assert len(src) == len(paths) == len(ds.rows)
    ep = src[0]
    # The policy's own window targets agree with the Dataset's actions.
    tgt, val = window_targets(ep, 3, 32)
    np.testing.assert_allclose(tgt[:, :3][val[:, 0]], w["actions"].numpy()[w["action_valid"].numpy()], atol=1e-5)
    full = load_episode(reference / row["path"], extras=True)
    assert full["actions"].shape == (row["frames"] - 1, 3)


def test_dataset_keeps_only_its_most_recent_episodes_decoded(reference):
    from uniwam_sim.mapdata.dataset import MapDataWindows

    ds = MapDataWindows(reference, horizon=8, cache_episodes=1)
    assert len(ds.rows) >= 2
    first = ds.episode(0)
    assert ds.episode(0) is first  # kept
    ds.episode(1)
    assert list(ds._cache) == [1]  # the bound holds: episode 0 was dropped
    again = ds.episode(0)
    assert again is not first and np.array_equal(again["frames"], first["frames"])
    none = MapDataWindows(reference, cache_episodes=0)
    assert np.array_equal(none.episode(0)["frames"], first["frames"]) and not none._cache
    with pytest.raises(ValueError, match="cache_episodes must be >= 0; got -1"):
        MapDataWindows(reference, cache_episodes=-1)


def test_plots(reference):
    from uniwam_sim.mapdata.plots import plot_dataset

    files = plot_dataset(reference, max_targets=1)
    assert len(files) == 2 and all(Path(f).stat().st_size > 1000 for f in files)


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch):
    from uniwam_sim.errors import UniwamError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(UniwamError, match="--ray needs Ray"):
        generate(CFG, tmp_path / "r", progress=False, ray_address="127.0.0.1:6379")


@pytest.mark.skipif(not os.environ.get("UNIWAM_TEST_RAY"), reason="starts a local Ray instance (~10 s); set UNIWAM_TEST_RAY=1")
def test_ray_local_matches_local_processes(reference, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    generate(CFG, out, progress=False, ray_address="local")
    assert _files(out) == _files(reference)


def test_npz_export_at_canvas_with_rest_at_the_map(reference, tmp_path):
    from uniwam_policy.data import from_directory, obs_canvas, window_targets

    from uniwam_sim.mapdata.dataset import export_npz, load_episode

    rows = sorted(json.loads(x)["id"] for x in (reference / "manifest.jsonl").read_text().splitlines() if x.strip())
    paths = export_npz(reference, tmp_path / "rest", ids=rows[:2], canvas_hw=(32, 40), rest_frames=5, workers=2)
    assert [p.stem for p in paths] == rows[:2]
    ep = from_directory(str(tmp_path / "rest"))[0]
    manifest = [json.loads(x) for x in (reference / "manifest.jsonl").read_text().splitlines() if x.strip()]
    raw = load_episode(reference / next(r["path"] for r in manifest if r["id"] == rows[0]))
    T = len(raw["frames"])
    assert ep["frames"].shape == (T + 5, 32, 40, 3)
    np.testing.assert_array_equal(ep["frames"][0], obs_canvas({"images": {"nav": raw["frames"][0]}}, "nav", (32, 40)))
    np.testing.assert_array_equal(ep["frames"][-1], ep["frames"][T - 1])  # the rest repeats the arrival
    np.testing.assert_array_equal(ep["base_pose"][T:], np.repeat(raw["base_pose"][-1:], 5, axis=0))
    assert np.all(ep["state"][T:, -2:] == 0)  # body velocity at rest
    # a window starting at arrival now supervises a (near-)zero chunk instead of masked padding
    tgt, val = window_targets(ep, T - 1, 4)
    assert val[:, 0].all() and np.abs(tgt[:, :3]).max() < 1e-6
    with pytest.raises(ValueError, match="rest_frames"):
        export_npz(reference, tmp_path / "bad", rest_frames=-1)
