"""The shared writer helpers: numpy-to-JSON conversion, atomic text writes, the process pool."""

import json
import os

import numpy as np
import pytest

from uniwam_sim.fileio import process_map, to_plain, write_text_atomic


def test_to_plain_converts_nested_numpy_values_for_json():
    obj = {"pose": np.array([1.0, 2.5], np.float32), "n": np.int64(3), "ok": np.bool_(True),
           "rows": ({"id": np.uint8(7)}, [np.float64(0.25)]), "name": "x", "none": None}
    plain = to_plain(obj)
    assert plain == {"pose": [1.0, 2.5], "n": 3, "ok": True, "rows": [{"id": 7}, [0.25]],
                     "name": "x", "none": None}
    assert type(plain["n"]) is int and type(plain["ok"]) is bool and type(plain["rows"][1][0]) is float
    json.dumps(plain)  # raises on any numpy value left behind
    with pytest.raises(TypeError):
        json.dumps(obj)


def test_write_text_atomic_replaces_whole_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "results.json"
    write_text_atomic(path, "old")
    write_text_atomic(path, "new text")
    assert path.read_text() == "new text"
    assert os.listdir(tmp_path) == ["results.json"]


def _square(x):
    return x * x


def test_process_map_keeps_order_and_checks_workers():
    assert process_map(_square, [3, 1, 2], workers=2) == [9, 1, 4]
    assert process_map(_square, [3], workers=4) == [9]
    with pytest.raises(ValueError, match="workers must be an int >= 1; got 0"):
        process_map(_square, [1, 2], workers=0)
