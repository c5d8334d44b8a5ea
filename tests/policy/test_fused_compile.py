"""The fused step's kernels compile for sm_90 (H100 / H200) on this CPU, as the paper preset
launches them (benchmarks/fused_compile.py): what the interpreter checks cannot see (shared
memory, software pipelining, Hopper-only lowering) fails here instead of on a GPU."""

import os

import pytest
from _scripts import load_repo_script

pytest.importorskip("triton")
pytestmark = pytest.mark.skipif(os.environ.get("TRITON_INTERPRET") == "1",
                                reason="compiles real kernels: not under the interpreter")


@pytest.fixture(scope="module")
def fc():
    return load_repo_script("benchmarks/fused_compile.py")


@pytest.fixture(scope="module")
def case(fc):
    return fc.step_case("paper")


def test_default_and_fastest_tiles_compile_and_pipeline_for_sm90(fc, case):
    from uniwam_policy.fused import Blocks

    for blocks in (Blocks(), Blocks(bn=64, atomic=1), Blocks(bn=32)):
        log = fc.record_launches(case, blocks)
        # one action layer: 3 LayerNorms, QKV, 2 attentions, cross-q, FFN up, 3 residual GEMMs
        assert len(log) == 11, [fn.fn.__name__ for fn, *_ in log]
        rows = fc.compile_launches(log)
        assert fc.check(rows) == [], (blocks, fc.check(rows))
        gemms = [r for r in rows if r["stage_bytes"]]
        assert len(gemms) == 6
        for r in gemms:  # four stages of tiles in flight: the loads are pipelined
            assert r["shared_bytes"] >= r["num_stages"] * r["stage_bytes"], r
        # no register spills (ptxas -v): what the device's kernels would run as
        assert all(r["regs"] <= 255 and r["spill_bytes"] == 0 for r in rows), rows
        qkv = next(r for r in rows if r["kernel"] == "_qkv_kernel")
        assert qkv["grid"] == [72, 1]  # a program per head of q, k and v; 64 rows in one tile
        split = [r for r in rows if r["kernel"] == "_matmul_residual_kernel"]
        assert {r["constexprs"]["ATOMIC"] for r in split} == {bool(blocks.atomic)}
        # the deterministic split-K: the LayerNorms after the o and cross-o GEMMs add their
        # partials (layer 0's first follows no GEMM); with atomics none does
        parts = sorted(r["constexprs"]["PARTS"] for r in rows if r["kernel"] == "_ln_mod_kernel")
        assert parts[0] == 0 and (parts[-1] > 1) == (not blocks.atomic), parts


def test_a_spec_past_the_shared_memory_is_named(fc, case):
    from uniwam_policy.fused import Blocks

    # six stages of the QKV GEMM's 48 KiB tiles: 288 KiB, past the 227 KiB a block may hold
    rows = fc.compile_launches(fc.record_launches(case, Blocks(bn=64, num_stages=6)))
    problems = fc.check(rows)
    assert len(problems) == 1 and problems[0].startswith("_qkv_kernel"), problems
    assert "294912 B of shared memory > 232448 B on sm_90" in problems[0]


def test_unpipelined_gemms_are_flagged(fc):
    row = {"kernel": "_matmul_kernel", "constexprs": {"BM": 64, "BN": 16, "BK": 128},
           "num_stages": 4, "shared_bytes": 20480, "stage_bytes": 20480}
    assert "loads not pipelined" in fc.check([row])[0]
    assert fc.check([{**row, "shared_bytes": 81920}]) == []
    assert "CompilationError" in fc.check([{"kernel": "_matmul_kernel", "constexprs": {},
                                            "error": "CompilationError: x"}])[0]


def test_spills_are_reported(fc, case):
    """Residual GEMM tiles of 128 columns in 2 warps run out of registers (the accumulator alone
    takes 128 a thread)."""
    from uniwam_policy.fused import Blocks

    log = [launch for launch in fc.record_launches(case, Blocks(bn=128, num_warps=2))
           if launch[0].fn.__name__ == "_matmul_residual_kernel"]
    rows = fc.compile_launches(log)
    assert len(rows) == 3 and any(r["spill_bytes"] for r in rows), rows
    assert not fc.check(rows)  # spills are reported, not refused


def test_the_io_kernel_compiles_for_sm90(fc, case):
    """An ``integrate`` of 2 steps: each step's layer without its first LayerNorm (the I/O
    kernel makes it), and 3 I/O launches (encode; decode + encode; decode), one program per
    token row, in registers: the decode + encode variant holds two 32 x 1024 weight tiles
    (with the encoder's read untransposed, 26-wide rows, it spilled 36 bytes)."""
    from uniwam_policy.fused import Blocks

    log = fc.record_launches(case, Blocks(bn=64, atomic=1), integrate_steps=2)
    names = [fn.fn.__name__ for fn, *_ in log]
    assert names.count("_io_kernel") == 3 and len(log) == 2 * 10 + 3, names
    assert names[0] == "_io_kernel" and names[-1] == "_io_kernel"
    rows = fc.compile_launches([launch for launch in log if launch[0].fn.__name__ == "_io_kernel"])
    assert fc.check(rows) == []
    assert {(r["constexprs"]["DECODE"], r["constexprs"]["ENCODE"]) for r in rows} == {
        (False, True), (True, True), (True, False)}
    for r in rows:
        assert r["grid"] == [64] and r["regs"] <= 255 and r["spill_bytes"] == 0, r
