"""Episode recording to MCAP, readable by Foxglove.

Camera frames go out as ``foxglove.CompressedImage`` and poses as ``foxglove.FrameTransform``,
both JSON-encoded against Foxglove's published JSON schemas (schema encoding ``jsonschema``,
message encoding ``json``), so no protobuf dependency is needed. Anything else goes to plain
JSON channels through :meth:`EpisodeWriter.json`.

Crash safety: the writer writes to ``<path>.tmp``, in small zstd-compressed chunks, and hands
each finished chunk straight to the OS (the file is unbuffered at the Python level). A process
that dies mid-episode therefore loses at most the chunk being built; :func:`recover` turns the
``.tmp`` back into a valid file. Only a clean :meth:`EpisodeWriter.close` writes the MCAP summary
and footer, fsyncs, and renames the ``.tmp`` to ``path`` atomically.
"""

from __future__ import annotations

import base64
import json
import math
import os
import struct
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = ["EpisodeWriter", "read_episode", "recover", "COMPRESSION"]

TMP_SUFFIX = ".tmp"
EPISODE_METADATA = "episode"
TF_TOPIC = "/tf"
IMAGE_SCHEMA = "foxglove.CompressedImage"
TRANSFORM_SCHEMA = "foxglove.FrameTransform"
_IMAGE_FORMATS = {"jpeg": ".jpg", "png": ".png"}
_MAX_T_NS = 2**64 - 1


def _pick_compression() -> CompressionType:
    # mcap's own requirements pull in zstandard and lz4; fall back rather than fail if a
    # stripped-down install lacks them.
    try:
        import zstandard  # noqa: F401

        return CompressionType.ZSTD
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401

        return CompressionType.LZ4
    except ImportError:
        return CompressionType.NONE


COMPRESSION = _pick_compression()

# --- Foxglove JSON schemas (the required core fields of foxglove-sdk's jsonschema files) ---

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}

_COMPRESSED_IMAGE_SCHEMA = {
    "title": IMAGE_SCHEMA,
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": {"type": "string", "description": "Frame of reference for the image"},
        "data": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Compressed image data",
        },
        "format": {"type": "string", "description": "Image format: jpeg or png"},
    },
    "required": ["timestamp", "frame_id", "data", "format"],
}


def _xyz(title: str, names: str) -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": {n: {"type": "number"} for n in names},
        "required": list(names),
    }


_FRAME_TRANSFORM_SCHEMA = {
    "title": TRANSFORM_SCHEMA,
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of transform"},
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": _xyz("foxglove.Vector3", "xyz"),
        "rotation": _xyz("foxglove.Quaternion", "xyzw"),
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}


# --- validation helpers ---


def _check_t(t_ns: Any) -> int:
    if isinstance(t_ns, (bool, np.bool_)) or not isinstance(t_ns, (int, np.integer)):
        raise ValueError(f"t_ns must be an int (nanoseconds), got {type(t_ns).__name__}")
    t = int(t_ns)
    if not 0 <= t <= _MAX_T_NS:
        raise ValueError(f"t_ns must be in [0, 2**64), got {t}")
    return t


def _check_name(kind: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{kind} must be a non-empty string, got {value!r}")
    return value


def _check_vector(kind: str, value: Any, n: int) -> list[float]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{kind} must be {n} numbers, got {value!r}") from e
    if arr.shape != (n,):
        raise ValueError(f"{kind} must have shape ({n},), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{kind} must be finite, got {arr.tolist()}")
    return arr.tolist()


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _jsonable(obj: Any, where: str) -> Any:
    """Convert numpy values (arrays, scalars) inside ``obj`` to plain JSON types."""
    if obj is None or isinstance(obj, (str, bool)):
        return obj
    if isinstance(obj, (int, float)):
        if isinstance(obj, float) and not math.isfinite(obj):
            raise ValueError(f"{where}: non-finite float {obj} is not valid JSON")
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc" and not np.isfinite(obj).all():
            raise ValueError(f"{where}: array contains non-finite values")
        if obj.dtype.kind not in "biuf":
            return [_jsonable(x, where) for x in obj.tolist()]
        return obj.tolist()
    if isinstance(obj, np.generic):
        return _jsonable(obj.item(), where)
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise ValueError(f"{where}: JSON object keys must be str, got {k!r}")
            out[k] = _jsonable(v, f"{where}.{k}")
        return out
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    raise ValueError(f"{where}: {type(obj).__name__} is not JSON-serialisable")


class _UnbufferedSink:
    """File wrapper for mcap's Writer: every write goes straight to the OS.

    mcap wraps raw files in a BufferedWriter, which would keep the tail of a finished chunk in
    user space, where a killed process loses it. This class is not a RawIOBase, so it is used
    as is. ``writes`` counts non-empty writes, which tells the EpisodeWriter when a chunk left.
    """

    def __init__(self, path: str):
        self._f = open(path, "xb", buffering=0)
        self.writes = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:  # a raw write may be partial
            n = self._f.write(view)
            view = view[n:]
        if len(data):
            self.writes += 1
        return len(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class EpisodeWriter:
    """Write one episode to an MCAP file at ``path`` (through ``path + ".tmp"``).

    Use as a context manager. A clean exit closes the file and renames it into place; an
    exception in the ``with`` block finishes the pending chunk, leaves ``path.tmp`` for
    :func:`recover` and renames nothing. Timestamps must not decrease within a topic.
    Not thread-safe: use one writer per thread.
    """

    def __init__(
        self,
        path,
        *,
        metadata: dict[str, str] | None = None,
        chunk_size: int = 256 * 1024,
        jpeg_quality: int = 90,
    ):
        self.path = os.fspath(path)
        self.tmp_path = self.path + TMP_SUFFIX
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
        if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int):
            raise ValueError(f"jpeg_quality must be an int in [1, 100], got {jpeg_quality!r}")
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in [1, 100], got {jpeg_quality}")
        meta = {} if metadata is None else dict(metadata)
        for k, v in meta.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise ValueError(f"metadata must map str to str, got {k!r}: {v!r}")
        self.jpeg_quality = jpeg_quality
        self.chunk_size = chunk_size

        self._sink = _UnbufferedSink(self.tmp_path)
        self._writer = Writer(self._sink, chunk_size=chunk_size, compression=COMPRESSION)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._last_t: dict[str, int] = {}
        self._n_messages = 0
        self._n_flushed = 0
        self._closed = False
        try:
            self._writer.start(profile="", library="uniwam_sim.recording")
            self._writer.add_metadata(EPISODE_METADATA, meta)
        except BaseException:
            self._sink.close()
            raise

    # -- bookkeeping --

    @property
    def messages_written(self) -> int:
        """Messages accepted so far."""
        return self._n_messages

    @property
    def messages_flushed(self) -> int:
        """Messages whose chunk has been handed to the OS (they survive a killed process)."""
        return self._n_flushed

    def _track(self, before: int) -> None:
        if self._sink.writes != before:  # a chunk (holding every message so far) went out
            self._n_flushed = self._n_messages

    def _channel(self, topic: str, schema_name: str, schema: dict) -> int:
        hit = self._channels.get(topic)
        if hit is not None:
            if hit[1] != schema_name:
                raise ValueError(
                    f"topic {topic!r} already carries {hit[1]!r}, cannot log {schema_name!r}"
                )
            return hit[0]
        before = self._sink.writes
        sid = self._schemas.get(schema_name)
        if sid is None:
            data = json.dumps(schema, separators=(",", ":")).encode()
            sid = self._writer.register_schema(schema_name, "jsonschema", data)
            self._schemas[schema_name] = sid
        cid = self._writer.register_channel(topic, "json", sid)
        self._channels[topic] = (cid, schema_name)
        self._track(before)
        return cid

    def _write(self, topic: str, schema_name: str, schema: dict, t: int, msg: dict) -> None:
        last = self._last_t.get(topic)
        if last is not None and t < last:
            raise ValueError(f"timestamps must not decrease on {topic!r}: {t} after {last}")
        cid = self._channel(topic, schema_name, schema)
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
        before = self._sink.writes
        self._writer.add_message(cid, log_time=t, data=data, publish_time=t)
        self._n_messages += 1
        self._last_t[topic] = t
        self._track(before)

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"episode writer for {self.path} is closed")

    # -- public API --

    def image(self, camera: str, t_ns: int, rgb: np.ndarray, *, fmt: str = "jpeg") -> None:
        """Log an RGB uint8 HxWx3 frame on ``/camera/<camera>/image``."""
        self._check_open()
        _check_name("camera", camera)
        t = _check_t(t_ns)
        if fmt not in _IMAGE_FORMATS:
            raise ValueError(f"fmt must be one of {sorted(_IMAGE_FORMATS)}, got {fmt!r}")
        if not isinstance(rgb, np.ndarray):
            raise ValueError(f"image must be a numpy array, got {type(rgb).__name__}")
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0:
            raise ValueError(
                f"image must be uint8 HxWx3 RGB, got dtype {rgb.dtype} shape {rgb.shape}"
            )
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)  # same bytes as rgb[..., ::-1], ~14x faster than numpy's copy
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if fmt == "jpeg" else []
        ok, buf = cv2.imencode(_IMAGE_FORMATS[fmt], bgr, params)
        if not ok:
            raise RuntimeError(f"cv2.imencode failed for a {rgb.shape} frame as {fmt}")
        msg = {
            "timestamp": _stamp(t),
            "frame_id": camera,
            "data": base64.b64encode(buf.tobytes()).decode("ascii"),
            "format": fmt,
        }
        self._write(f"/camera/{camera}/image", IMAGE_SCHEMA, _COMPRESSED_IMAGE_SCHEMA, t, msg)

    def transform(
        self,
        parent: str,
        child: str,
        t_ns: int,
        translation: Sequence[float],
        quat_wxyz: Sequence[float],
    ) -> None:
        """Log ``child``'s pose in ``parent`` on ``/tf``; ``quat_wxyz`` in MuJoCo's order."""
        self._check_open()
        _check_name("parent frame", parent)
        _check_name("child frame", child)
        t = _check_t(t_ns)
        x, y, z = _check_vector("translation", translation, 3)
        qw, qx, qy, qz = _check_vector("quat_wxyz", quat_wxyz, 4)
        if qw * qw + qx * qx + qy * qy + qz * qz < 1e-12:
            raise ValueError("quat_wxyz must be a non-zero quaternion")
        msg = {
            "timestamp": _stamp(t),
            "parent_frame_id": parent,
            "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": z},
            "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
        }
        self._write(TF_TOPIC, TRANSFORM_SCHEMA, _FRAME_TRANSFORM_SCHEMA, t, msg)

    def json(self, topic: str, t_ns: int, payload: dict) -> None:
        """Log a JSON object on ``topic``; numpy arrays/scalars become lists/numbers.

        Non-finite floats and non-str keys raise ValueError (strict JSON, so Foxglove and
        other JSON parsers can read the file); tuples come back as lists.
        """
        self._check_open()
        _check_name("topic", topic)
        t = _check_t(t_ns)
        if not isinstance(payload, Mapping):
            raise ValueError(f"payload must be a dict, got {type(payload).__name__}")
        msg = _jsonable(payload, topic)
        name = topic.strip("/").replace("/", ".") or "json"
        self._write(topic, name, {}, t, msg)

    def flush(self, *, fsync: bool = False) -> None:
        """End the chunk in progress now (so a crash cannot lose it); optionally fsync."""
        self._check_open()
        before = self._sink.writes
        self._writer.flush()
        self._track(before)
        if fsync:
            self._sink.fsync()

    def close(self) -> None:
        """Finish the file (summary, footer), fsync it and rename ``path.tmp`` to ``path``."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._n_flushed = self._n_messages
            self._sink.fsync()
        finally:
            self._sink.close()
        os.replace(self.tmp_path, self.path)
        _fsync_dir(self.path)

    def abandon(self) -> None:
        """End an episode that failed: write the pending chunk, fsync and close, but leave the
        ``.tmp`` behind for :func:`recover` and rename nothing (what an exception in the ``with``
        block does). On a closed writer it does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.flush()
            self._n_flushed = self._n_messages
            self._sink.fsync()
        except Exception:  # best effort on an error path
            pass
        finally:
            self._sink.close()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()


# --- reading ---


def _decode_image(msg: dict) -> np.ndarray:
    buf = np.frombuffer(base64.b64decode(msg["data"]), dtype=np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"could not decode a {msg.get('format')!r} image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_episode(path, *, topics: Iterable[str] | None = None, decode_images: bool = True) -> dict:
    """Read a finished episode.

    Returns ``{"metadata": {...}, "topics": {topic: [(t_ns, message_dict), ...]}}`` in file
    order; with ``decode_images`` each image message also gets ``"image"``: RGB uint8 HxWx3.
    Requested topics without messages map to empty lists.
    """
    path = os.fspath(path)
    wanted = None if topics is None else [topics] if isinstance(topics, str) else list(topics)
    out: dict[str, list] = {t: [] for t in wanted or ()}
    metadata: dict[str, str] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        try:
            reader.get_summary()
        except (McapError, EndOfFile, struct.error, OSError) as e:
            raise ValueError(
                f"{path} is not a finished MCAP episode ({e}); an unfinished .tmp can be "
                "rescued with recover()"
            ) from e
        for record in reader.iter_metadata():
            if record.name == EPISODE_METADATA:
                metadata = dict(record.metadata)
        for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=False):
            msg = json.loads(message.data)
            if decode_images and schema is not None and schema.name == IMAGE_SCHEMA:
                msg["image"] = _decode_image(msg)
            out.setdefault(channel.topic, []).append((message.log_time, msg))
    return {"metadata": metadata, "topics": out}


def _tail_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [EndOfFile, McapError, ValueError, struct.error]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:
        pass
    errors.append(RuntimeError)  # lz4.frame raises RuntimeError on bad frames
    return tuple(errors)


def recover(tmp_path, out_path=None) -> int:
    """Rewrite the complete messages of an unfinished ``.tmp`` episode to a valid MCAP file.

    Reads sequentially (the record stream NonSeekingReader is built on) and stops cleanly at a
    truncated or corrupt tail (chunk CRCs are checked). ``out_path`` defaults to ``tmp_path``
    without ``.tmp``; it must not exist. The ``.tmp`` is left untouched. Returns the number of
    messages recovered. Metadata records are copied; a ``recovery`` record is added.
    """
    tmp_path = os.fspath(tmp_path)
    if out_path is None:
        if not tmp_path.endswith(TMP_SUFFIX):
            raise ValueError(f"{tmp_path} does not end in {TMP_SUFFIX}; pass out_path")
        out_path = tmp_path[: -len(TMP_SUFFIX)]
    out_path = os.fspath(out_path)
    if os.path.abspath(out_path) == os.path.abspath(tmp_path):
        raise ValueError("out_path must differ from tmp_path")
    if os.path.exists(out_path):
        raise FileExistsError(f"{out_path} exists; refusing to overwrite it")

    staging = out_path + ".recovering"
    n = 0
    truncated = False
    sink = _UnbufferedSink(staging)
    try:
        writer = Writer(sink, compression=COMPRESSION)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        started = False
        with open(tmp_path, "rb") as f:
            records = StreamReader(f, validate_crcs=True, record_size_limit=1 << 31).records
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except _tail_errors():
                    if not started:
                        raise  # not an MCAP file at all, or no header: nothing to rescue
                    truncated = True
                    break
                if isinstance(record, Header):
                    writer.start(profile=record.profile, library=record.library)
                    started = True
                elif isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                elif isinstance(record, Channel):
                    if record.id not in channel_ids:
                        channel_ids[record.id] = writer.register_channel(
                            record.topic,
                            record.message_encoding,
                            schema_ids.get(record.schema_id, 0),
                            dict(record.metadata),
                        )
                elif isinstance(record, Message):
                    if record.channel_id not in channel_ids:
                        truncated = True  # inconsistent stream: stop at the last good message
                        break
                    writer.add_message(
                        channel_ids[record.channel_id],
                        log_time=record.log_time,
                        data=record.data,
                        publish_time=record.publish_time,
                        sequence=record.sequence,
                    )
                    n += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time,
                        record.log_time,
                        record.name,
                        record.media_type,
                        record.data,
                    )
        if not started:
            raise ValueError(f"{tmp_path} holds no MCAP header")
        writer.add_metadata(
            "recovery",
            {
                "source": os.path.basename(tmp_path),
                "messages": str(n),
                "truncated_tail": str(truncated).lower(),
            },
        )
        writer.finish()
        sink.fsync()
    except BaseException:
        sink.close()
        Path(staging).unlink(missing_ok=True)
        raise
    sink.close()
    os.replace(staging, out_path)
    _fsync_dir(out_path)
    return n
