"""Episode recording: real MCAP files written, read back, crashed and recovered."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from uniwam_sim.recording import EpisodeWriter, read_episode, recover

REPO = Path(__file__).resolve().parents[1]


def gradient(h=96, w=128, phase=0):
    """A smooth RGB image (JPEG-friendly)."""
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([x * 255 // (w - 1), y * 255 // (h - 1), (x + y + phase) % 256], axis=-1)
    return img.astype(np.uint8)


def noise(seed, h=40, w=56):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def quat(i):
    q = np.array([np.cos(0.05 * i), np.sin(0.05 * i), 0.2, -0.1])  # w, x, y, z
    return q / np.linalg.norm(q)


def write_demo(path, n=10):
    meta = {"task": "pick_cube", "seed": "7", "embodiment": "uniwam"}
    with EpisodeWriter(path, metadata=meta, chunk_size=32 * 1024) as w:
        for i in range(n):
            t = 1_000_000_000 + i * 50_000_000  # crosses second boundaries
            w.image("head", t, gradient(phase=i))
            w.image("wrist", t, noise(i), fmt="png")
            w.transform("world", "base", t, [0.1 * i, -0.2, 0.3], quat(i))
            w.json("/state", t, {"step": i, "qpos": np.arange(4.0) * i, "ok": np.bool_(i % 2)})
    return meta


def test_round_trip(tmp_path):
    path = tmp_path / "ep.mcap"
    meta = write_demo(path)
    ep = read_episode(path)

    assert ep["metadata"] == meta
    topics = ep["topics"]
    assert sorted(topics) == ["/camera/head/image", "/camera/wrist/image", "/state", "/tf"]
    ts = [1_000_000_000 + i * 50_000_000 for i in range(10)]
    for msgs in topics.values():
        assert [t for t, _ in msgs] == ts

    for i, (t, m) in enumerate(topics["/camera/head/image"]):
        assert m["format"] == "jpeg" and m["frame_id"] == "head"
        assert m["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
        assert base64.b64decode(m["data"])[:2] == b"\xff\xd8"  # JPEG SOI
        err = np.abs(m["image"].astype(int) - gradient(phase=i)).mean()
        assert m["image"].shape == (96, 128, 3) and m["image"].dtype == np.uint8
        assert err < 3, err
    for i, (_, m) in enumerate(topics["/camera/wrist/image"]):
        assert m["format"] == "png"
        np.testing.assert_array_equal(m["image"], noise(i))  # lossless, and RGB not BGR

    for i, (_, m) in enumerate(topics["/tf"]):
        assert m["parent_frame_id"] == "world" and m["child_frame_id"] == "base"
        assert m["translation"] == pytest.approx({"x": 0.1 * i, "y": -0.2, "z": 0.3})
        w_, x, y, z = quat(i)
        assert m["rotation"] == pytest.approx({"x": x, "y": y, "z": z, "w": w_})

    for i, (_, m) in enumerate(topics["/state"]):
        assert m == {"step": i, "qpos": [0.0, 1.0 * i, 2.0 * i, 3.0 * i], "ok": bool(i % 2)}

    # The seeking reader sees a complete summary with the Foxglove schema names.
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics.message_count == 40
        assert len(summary.chunk_indexes) >= 2  # 32 KiB chunks: the episode spans several
        by_topic = {c.topic: c for c in summary.channels.values()}
        schema = {t: summary.schemas[c.schema_id] for t, c in by_topic.items()}
        assert schema["/camera/head/image"].name == "foxglove.CompressedImage"
        assert schema["/camera/wrist/image"].name == "foxglove.CompressedImage"
        assert schema["/tf"].name == "foxglove.FrameTransform"
        assert schema["/camera/head/image"].id == schema["/camera/wrist/image"].id  # once
        assert len(summary.schemas) == 3
        for t, c in by_topic.items():
            assert c.message_encoding == "json"
            assert schema[t].encoding == "jsonschema"
        img_schema = json.loads(schema["/camera/head/image"].data)
        assert img_schema["required"] == ["timestamp", "frame_id", "data", "format"]
        assert img_schema["properties"]["data"]["contentEncoding"] == "base64"
        tf_schema = json.loads(schema["/tf"].data)
        assert tf_schema["properties"]["rotation"]["required"] == ["x", "y", "z", "w"]
        assert json.loads(schema["/state"].data) == {}
        for s, _c, msg in reader.iter_messages():
            assert msg.log_time == msg.publish_time
            body = json.loads(msg.data)
            if s.encoding == "jsonschema" and s.data != b"{}":
                assert set(json.loads(s.data)["required"]) <= set(body)


def test_read_episode_topic_filter_and_raw(tmp_path):
    path = tmp_path / "ep.mcap"
    write_demo(path, n=3)
    ep = read_episode(path, topics=["/tf", "/camera/head/image", "/nothing"], decode_images=False)
    assert sorted(ep["topics"]) == ["/camera/head/image", "/nothing", "/tf"]
    assert ep["topics"]["/nothing"] == []
    assert "image" not in ep["topics"]["/camera/head/image"][0][1]
    assert len(ep["topics"]["/tf"]) == 3


def test_only_tmp_while_writing_and_only_final_after(tmp_path):
    path = tmp_path / "ep.mcap"
    tmp = tmp_path / "ep.mcap.tmp"
    with EpisodeWriter(path) as w:
        for i in range(5):
            w.image("head", i, gradient())
        assert tmp.exists() and not path.exists()
        assert sorted(os.listdir(tmp_path)) == ["ep.mcap.tmp"]
    assert sorted(os.listdir(tmp_path)) == ["ep.mcap"]
    assert len(read_episode(path)["topics"]["/camera/head/image"]) == 5


def test_exception_leaves_recoverable_tmp(tmp_path):
    path = tmp_path / "ep.mcap"
    with pytest.raises(RuntimeError, match="sim blew up"):
        with EpisodeWriter(path, metadata={"run": "a"}) as w:
            for i in range(7):
                w.image("head", i, gradient())
                w.json("/state", i, {"i": i})
            raise RuntimeError("sim blew up")
    assert sorted(os.listdir(tmp_path)) == ["ep.mcap.tmp"]
    with pytest.raises(ValueError, match="recover"):
        read_episode(tmp_path / "ep.mcap.tmp")
    # The pending chunk was written on the way out, so nothing is lost.
    assert recover(tmp_path / "ep.mcap.tmp") == 14
    ep = read_episode(path)
    assert ep["metadata"] == {"run": "a"}
    assert [m["i"] for _, m in ep["topics"]["/state"]] == list(range(7))
    with pytest.raises(FileExistsError):
        recover(tmp_path / "ep.mcap.tmp")  # never overwrites


def test_stale_tmp_is_not_clobbered(tmp_path):
    path = tmp_path / "ep.mcap"
    (tmp_path / "ep.mcap.tmp").write_bytes(b"left by a crashed run")
    with pytest.raises(FileExistsError):
        EpisodeWriter(path)
    assert (tmp_path / "ep.mcap.tmp").read_bytes() == b"left by a crashed run"


CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from uniwam_sim.recording import EpisodeWriter

    y, x = np.mgrid[0:48, 0:64]
    w = EpisodeWriter(sys.argv[1], metadata={"who": "child"}, chunk_size=4096)
    seen = -1
    for i in range(10**7):  # until the parent kills us
        img = np.stack([x * 4, y * 5, (x + y + i) % 256], -1).astype(np.uint8)
        w.image("head", i, img)
        w.transform("world", "base", i, [i * 1e-3, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
        w.json("/state", i, {"i": i, "noise": np.random.default_rng(i).random(40)})
        if w.messages_flushed != seen:
            seen = w.messages_flushed
            print(seen, w.messages_written, flush=True)
    """
)


def test_sigkill_mid_episode_then_recover(tmp_path):
    path = tmp_path / "ep.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    flushed, reports = 0, 0
    try:
        while reports < 8:  # the initial report plus at least 7 flushed chunks
            line = proc.stdout.readline()
            assert line, f"child died early: {proc.stderr.read()}"
            flushed = int(line.split()[0])
            reports += 1
        proc.send_signal(signal.SIGKILL)  # whatever it is doing right now
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert sorted(os.listdir(tmp_path)) == ["ep.mcap.tmp"]
    assert flushed > 0

    n = recover(tmp_path / "ep.mcap.tmp")
    assert n >= flushed  # everything the child saw leave in a finished chunk survives

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == n
        order = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
    # What survives is exactly a prefix of what was written: image, tf, state per step.
    steps = ["/camera/head/image", "/tf", "/state"]
    assert order == [(steps[k % 3], k // 3) for k in range(n)]

    ep = read_episode(path)
    assert ep["metadata"] == {"who": "child"}
    frames = ep["topics"]["/camera/head/image"]
    assert frames[-1][1]["image"].shape == (48, 64, 3)
    assert [m["i"] for _, m in ep["topics"]["/state"]] == list(range(len(ep["topics"]["/state"])))


@pytest.fixture(scope="module")
def chunked_file(tmp_path_factory):
    """A finished file of 200 JSON messages (t = 0..199) in many small chunks."""
    path = tmp_path_factory.mktemp("chunks") / "full.mcap"
    rng = np.random.default_rng(0)
    with EpisodeWriter(path, chunk_size=4096) as w:
        for i in range(200):
            w.json("/state", i, {"i": i, "x": rng.random(30)})
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 8
    return path.read_bytes(), chunks


@pytest.mark.parametrize(
    "where, keeps_chunk",
    [
        ("chunk_start", False),  # clean cut between two chunks
        ("opcode_only", False),
        ("chunk_middle", False),
        ("chunk_last_byte_missing", False),
        ("in_message_index", True),  # chunk complete, its index truncated
    ],
)
def test_recover_truncated_tail(tmp_path, chunked_file, where, keeps_chunk):
    data, chunks = chunked_file
    k = 4
    c = chunks[k]
    cut = {
        "chunk_start": c.chunk_start_offset,
        "opcode_only": c.chunk_start_offset + 1,
        "chunk_middle": c.chunk_start_offset + c.chunk_length // 2,
        "chunk_last_byte_missing": c.chunk_start_offset + c.chunk_length - 1,
        "in_message_index": c.chunk_start_offset + c.chunk_length + 5,
    }[where]
    tmp = tmp_path / "ep.mcap.tmp"
    tmp.write_bytes(data[:cut])
    last = (c if keeps_chunk else chunks[k - 1]).message_end_time
    n = recover(tmp)
    assert n == last + 1
    ep = read_episode(tmp_path / "ep.mcap")
    assert [t for t, _ in ep["topics"]["/state"]] == list(range(n))


def test_recover_zero_filled_and_corrupt_tails(tmp_path, chunked_file):
    data, chunks = chunked_file
    c = chunks[3]
    # Power loss on some file systems leaves zeros where the tail should be.
    (tmp_path / "zeros.mcap.tmp").write_bytes(data[: c.chunk_start_offset + 100] + bytes(5000))
    assert recover(tmp_path / "zeros.mcap.tmp") == chunks[2].message_end_time + 1
    # A chunk whose bytes are damaged but whose length is intact fails its CRC.
    bad = bytearray(data[: c.chunk_start_offset + c.chunk_length])
    for off in range(c.chunk_start_offset + 200, c.chunk_start_offset + 260):
        bad[off] ^= 0x5A
    (tmp_path / "bad.mcap.tmp").write_bytes(bytes(bad))
    assert recover(tmp_path / "bad.mcap.tmp") == chunks[2].message_end_time + 1
    # A complete file recovers whole, to an explicit out_path.
    (tmp_path / "whole.mcap.tmp").write_bytes(data)
    assert recover(tmp_path / "whole.mcap.tmp", tmp_path / "out.mcap") == 200


def test_recover_rejects_non_mcap(tmp_path):
    p = tmp_path / "junk.mcap.tmp"
    p.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(McapError):
        recover(p)
    assert not (tmp_path / "junk.mcap").exists()
    assert sorted(os.listdir(tmp_path)) == ["junk.mcap.tmp"]
    with pytest.raises(ValueError, match="out_path"):
        recover(tmp_path / "no_suffix.mcap")


def test_empty_episode(tmp_path):
    path = tmp_path / "empty.mcap"
    with EpisodeWriter(path, metadata={"a": "b"}):
        pass
    assert read_episode(path) == {"metadata": {"a": "b"}, "topics": {}}


IMG = np.zeros((8, 8, 3), np.uint8)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda w: w.image("cam", 0, IMG.astype(np.float32)), "float32"),
        (lambda w: w.image("cam", 0, IMG[:, :, 0]), r"\(8, 8\)"),
        (lambda w: w.image("cam", 0, np.zeros((8, 8, 4), np.uint8)), r"\(8, 8, 4\)"),
        (lambda w: w.image("cam", 0, np.zeros((0, 8, 3), np.uint8)), r"\(0, 8, 3\)"),
        (lambda w: w.image("cam", 0, IMG.tolist()), "numpy array"),
        (lambda w: w.image("cam", 0, IMG, fmt="bmp"), "fmt"),
        (lambda w: w.image("", 0, IMG), "camera"),
        (lambda w: w.image("cam", -1, IMG), "t_ns"),
        (lambda w: w.image("cam", 1.5, IMG), "t_ns"),
        (lambda w: w.image("cam", True, IMG), "t_ns"),
        (lambda w: w.image("cam", 2**64, IMG), "t_ns"),
        (lambda w: w.json("", 0, {}), "topic"),
        (lambda w: w.json("/x", 0, [1, 2]), "dict"),
        (lambda w: w.json("/x", 0, {"v": float("nan")}), "non-finite"),
        (lambda w: w.json("/x", 0, {"v": np.array([1.0, np.inf])}), "non-finite"),
        (lambda w: w.json("/x", 0, {1: "int key"}), "keys"),
        (lambda w: w.json("/x", 0, {"s": {1, 2}}), "set"),
        (lambda w: w.transform("world", "", 0, [0, 0, 0], [1, 0, 0, 0]), "child"),
        (lambda w: w.transform("world", "b", 0, [0, 0], [1, 0, 0, 0]), "translation"),
        (lambda w: w.transform("world", "b", 0, [0, 0, 0], [0, 0, 1]), "quat_wxyz"),
        (lambda w: w.transform("world", "b", 0, [0, 0, 0], [0, 0, 0, 0]), "non-zero"),
        (lambda w: w.transform("world", "b", 0, [np.nan, 0, 0], [1, 0, 0, 0]), "finite"),
        (lambda w: w.json("/tf", 0, {"a": 1}), "FrameTransform"),  # typed topic reused
    ],
)
def test_bad_input_raises_value_error(tmp_path, call, match):
    with EpisodeWriter(tmp_path / "ep.mcap") as w:
        w.transform("world", "b", 0, [0, 0, 0], [1, 0, 0, 0])
        with pytest.raises(ValueError, match=match):
            call(w)
    assert len(read_episode(tmp_path / "ep.mcap")["topics"]["/tf"]) == 1


def test_timestamps_must_not_decrease_per_topic(tmp_path):
    with EpisodeWriter(tmp_path / "ep.mcap") as w:
        w.json("/a", 10, {})
        w.json("/a", 10, {})  # equal is fine
        w.json("/b", 5, {})  # other topics have their own clock
        w.image("cam", np.int64(7), IMG)  # numpy ints are accepted
        with pytest.raises(ValueError, match="decrease"):
            w.json("/a", 9, {})
    ep = read_episode(tmp_path / "ep.mcap")
    assert [t for t, _ in ep["topics"]["/a"]] == [10, 10]


def test_constructor_and_closed_writer_validation(tmp_path):
    with pytest.raises(ValueError, match="metadata"):
        EpisodeWriter(tmp_path / "a.mcap", metadata={"seed": 3})
    with pytest.raises(ValueError, match="jpeg_quality"):
        EpisodeWriter(tmp_path / "b.mcap", jpeg_quality=0)
    with pytest.raises(ValueError, match="chunk_size"):
        EpisodeWriter(tmp_path / "c.mcap", chunk_size=0)
    assert os.listdir(tmp_path) == []  # failed constructors leave nothing behind
    w = EpisodeWriter(tmp_path / "d.mcap")
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.json("/a", 0, {})


def test_strided_views_are_encoded_as_their_pixels(tmp_path):
    # renderers hand out flipped or sliced views; the encoder must see their pixels, not the buffer
    base = noise(3)
    views = {"flipped": base[::-1], "cropped": base[10:70, 20:100], "mirrored": base[:, ::-1]}
    path = tmp_path / "views.mcap"
    with EpisodeWriter(path) as w:
        for k, v in enumerate(views.values()):
            w.image("cam", 1_000 + k, v, fmt="png")
    msgs = read_episode(path)["topics"]["/camera/cam/image"]
    for (_, m), v in zip(msgs, views.values(), strict=True):
        np.testing.assert_array_equal(m["image"], v)


def test_abandon_keeps_only_the_tmp(tmp_path):
    path = tmp_path / "ep.mcap"
    w = EpisodeWriter(path)
    for i in range(3):
        w.json("/state", i, {"i": i})
    w.abandon()
    w.abandon()  # idempotent, and close() after it renames nothing
    w.close()
    assert sorted(os.listdir(tmp_path)) == ["ep.mcap.tmp"]
    assert recover(tmp_path / "ep.mcap.tmp") == 3


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_evaluation_episode_that_raises_leaves_no_final_mcap(tmp_path, monkeypatch, error):
    """An episode cut off mid-way (Ctrl-C, a policy server's RuntimeError) is not renamed to its
    final name: only the .tmp stays, which recover() rescues."""
    import uniwam_sim.evaluate as ev
    import uniwam_sim.policies as policies

    real_resolve = policies.resolve

    def failing_policy(*a, **kw):
        policy, calls = real_resolve(*a, **kw), []
        real_infer = policy.infer

        def infer(obs):
            calls.append(1)
            if len(calls) == 2:  # after one executed chunk
                raise error("policy server went away")
            return real_infer(obs)

        policy.infer = infer
        return policy

    monkeypatch.setattr(policies, "resolve", failing_policy)
    with pytest.raises(error, match="went away"):
        ev.evaluate(ev.EvalConfig(policy="zero", episodes=1, seed=3, record=True, video_episodes=()), tmp_path,
                    progress=False)
    episodes = tmp_path / "episodes"
    assert sorted(os.listdir(episodes)) == ["episode_0000.mcap.tmp"]
    assert recover(episodes / "episode_0000.mcap.tmp") > 0  # the partial episode is still rescuable
    assert len(read_episode(episodes / "episode_0000.mcap")["topics"]["/camera/nav/image"]) > 1
