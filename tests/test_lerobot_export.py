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
