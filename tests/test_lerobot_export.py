"""Demos -> EEF labels -> LeRobotDataset v3 layout (main and wrist videos), read back with pyarrow."""

import json

import pytest

from uniwam_sim.cli import main


def test_demos_label_and_lerobot_export(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    data, out = tmp_path / "demos", tmp_path / "lerobot"
    assert main(["demos", "--task", "single-tray", "--episodes", "1", "--seed", "0", "--out", str(data),
                 "--width", "96", "--height", "80", "--max-ticks", "120", "--quiet"]) == 0
    assert main(["export", "lerobot", "--data", str(data), "--out", str(out)]) == 2  # labels first
    assert main(["label-eef", "--data", str(data)]) == 0
    assert main(["export", "lerobot", "--data", str(data), "--out", str(out)]) == 0
    frames = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["total_frames"] == frames.num_rows > 10
    for col in ("observation.state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert col in frames.schema.names and col in info["features"]
    assert len(frames.column("action")[0].as_py()) == 20
    for key in ("observation.images.main", "observation.images.wrist"):  # the single-arm robot's two cameras
        assert info["features"][key]["dtype"] == "video" and info["features"][key]["shape"] == [80, 96, 3]
        assert (out / "videos" / key / "chunk-000" / "file-000.mp4").stat().st_size > 1000
    assert sorted(k for k in info["features"] if k.startswith("observation.images.")) == [
        "observation.images.main", "observation.images.wrist"]
    ep = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()[0]
    assert ep["videos/observation.images.wrist/to_timestamp"] == ep["videos/observation.images.main/to_timestamp"] > 0
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
    assert tasks and isinstance(tasks[0]["task"], str) and tasks[0]["task"]


def _record(out, task, ticks, *extra):
    assert main(["demos", "--task", task, "--episodes", "1", "--seed", "1", "--out", str(out), "--width", "64",
                 "--height", "48", "--max-ticks", str(ticks), "--quiet", *extra]) == 0
    assert main(["label-eef", "--data", str(out), "--quiet"]) == 0
    return json.loads((out / "manifest.jsonl").read_text().splitlines()[0])


def test_mobile_lerobot_export_carries_the_nav_stream_and_base_delta_composes(tmp_path):
    """A mobile demo (40 ticks of mm-sort-cubes: the base drives) exports per-frame base pose,
    nav labels and the base action; pose[t] ∘ base_delta[t] = pose[t+1]."""
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    import numpy as np

    from uniwam_sim import se2
    from uniwam_sim.recording import read_episode

    data, out = tmp_path / "mm", tmp_path / "lerobot"
    row = _record(data, "mm-sort-cubes", 40, "--range", "short")
    assert main(["export", "lerobot", "--data", str(data), "--out", str(out)]) == 0
    table = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    info = json.loads((out / "meta" / "info.json").read_text())
    stats = json.loads((out / "meta" / "stats.json").read_text())
    T = table.num_rows
    ticks = [m for _, m in read_episode(data / row["path"], decode_images=False)["topics"]["/tick"]]
    assert T == len(ticks) == info["total_frames"]
    shapes = {"observation.base_pose": 3, "observation.nav_bbox": 4, "observation.nav_map_uv": 2, "action.base_delta": 3}
    for k, n in shapes.items():
        assert info["features"][k] == {"dtype": "float32", "shape": [n], "names": info["features"][k]["names"]}
        assert table.schema.field(k).type == pa.list_(pa.float32())  # stored as declared
        assert np.asarray(table.column(k).to_pylist()).shape == (T, n)
        assert len(stats[k]["mean"]) == n and stats[k]["count"] == [T]
    for k in ("observation.nav_bbox_valid", "observation.nav_map_uv_valid"):
        assert info["features"][k]["dtype"] == "int64" and info["features"][k]["shape"] == [1]
        assert set(table.column(k).to_pylist()) <= {0, 1}
    assert table.schema.field("action").type == pa.list_(pa.float32())  # the manipulation columns too
    pose = np.asarray(table.column("observation.base_pose").to_pylist())
    delta = np.asarray(table.column("action.base_delta").to_pylist())
    assert np.allclose(pose, [t["base_pose"] for t in ticks], atol=1e-6)  # world x, y, yaw of each frame
    assert np.abs(pose[-1, :2] - pose[0, :2]).max() > 0.05  # the base drove: the check below is not trivial
    nxt = se2.compose(pose[:-1], delta[:-1])
    assert np.allclose(nxt[:, :2], pose[1:, :2], atol=1e-5)
    assert np.allclose(se2.wrap_angle(nxt[:, 2] - pose[1:, 2]), 0, atol=1e-5)
    assert np.array_equal(delta[-1], np.zeros(3))  # no next frame


def test_lerobot_export_refuses_to_mix_mobile_and_fixed_episodes(tmp_path):
    """Mobile episodes have columns fixed ones lack: a dataset holds one kind, and the episode of
    the other kind is named (same embodiment and cameras but the nav one)."""
    pytest.importorskip("pyarrow")
    import shutil

    from uniwam_sim.datagen.export import ExportError, export_lerobot

    mm, fixed = tmp_path / "mm", tmp_path / "fixed"
    mobile_row = _record(mm, "mm-sort-cubes", 4, "--range", "short")
    fixed_row = _record(fixed, "cobot-classify-blocks", 4)
    for p in (fixed / "episodes").iterdir():  # one data folder with a fixed episode after the mobile one
        shutil.copy(p, mm / "episodes" / p.name)
    with open(mm / "manifest.jsonl", "a") as f:
        f.write(json.dumps(fixed_row) + "\n")
    with pytest.raises(ExportError, match=rf"{fixed_row['id']} \(cobot-classify-blocks\) is a fixed \(no nav stream\) "
                                          rf"episode but the first episode {mobile_row['id']} .* is mobile"):
        export_lerobot(mm, tmp_path / "lerobot")
