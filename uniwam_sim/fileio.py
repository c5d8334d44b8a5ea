"""Small helpers shared by the writers: atomic text writes, content hashes, numpy-to-JSON
conversion, and the process pool the exporters spread episodes over."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

__all__ = ["process_map", "sha256_file", "to_plain", "write_bytes_atomic", "write_text_atomic"]


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file (fsynced, then renamed), so readers
    see either the old file or the whole new one, never a partial write."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """:func:`write_bytes_atomic` of ``text`` (UTF-8)."""
    write_bytes_atomic(path, text.encode())


def to_plain(obj):
    """``obj`` with numpy arrays and scalars inside dicts, lists and tuples turned into plain
    Python lists and numbers (tuples become lists), ready for ``json.dumps``; other values pass
    unchanged."""
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def process_map(fn, jobs: list, workers: int, chunksize: int = 1) -> list:
    """``[fn(j) for j in jobs]``, in ``workers`` spawned processes when ``workers`` > 1 and there
    are two jobs or more (``fn`` must be importable: a module-level function). Results keep the
    order of ``jobs``; the first failing job's exception is raised."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1; got {workers!r}")
    if workers == 1 or len(jobs) < 2:
        return [fn(j) for j in jobs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(fn, jobs, chunksize=chunksize))
