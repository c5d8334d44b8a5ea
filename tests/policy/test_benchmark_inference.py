"""benchmarks/inference.py's --inductor KEY=VALUE parsing (the run itself needs a GPU)."""

import importlib.util
from pathlib import Path

import pytest
from torch._inductor import config as inductor_config

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "inference.py"


@pytest.fixture
def bench():
    spec = importlib.util.spec_from_file_location("bench_inference", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_inductor_entries_are_set_and_recorded(bench):
    before = (inductor_config.triton.enable_pdl, inductor_config.coordinate_descent_tuning)
    try:
        got = bench.set_inductor_config(["triton.enable_pdl=True", "coordinate_descent_tuning=1"])
        assert got == {"triton.enable_pdl": True, "coordinate_descent_tuning": 1}
        assert inductor_config.triton.enable_pdl is True
        assert inductor_config.coordinate_descent_tuning == 1
    finally:
        inductor_config.triton.enable_pdl, inductor_config.coordinate_descent_tuning = before


@pytest.mark.parametrize("item, msg", [("triton.no_such_knob=1", "no such entry"),
                                       ("enable_pdl", "KEY=VALUE"), ("=1", "KEY=VALUE")])
def test_bad_inductor_entries_name_the_problem(bench, item, msg):
    with pytest.raises(ValueError, match=msg):
        bench.set_inductor_config([item])
