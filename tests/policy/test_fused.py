"""The fused Triton action step (``uniwam_policy.fused``) against the model's own step.

The kernels run on this CPU through Triton's interpreter, in a subprocess because
``TRITON_INTERPRET=1`` must be set before the kernels are decorated. The checks themselves are
in ``_fused_interp.py``."""

import os
import subprocess
import sys

import pytest

triton = pytest.importorskip("triton", reason="the fused step's kernels need triton")
_version = tuple(int(p) for p in triton.__version__.split(".")[:2])
if _version < (3, 9):  # older interpreters fail on numpy 2.4's scalar conversion
    pytest.skip(f"triton {triton.__version__}'s CPU interpreter is too old (needs >= 3.9)",
                allow_module_level=True)

HERE = os.path.dirname(os.path.abspath(__file__))


def _run(*cases: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "TRITON_INTERPRET": "1"}
    return subprocess.run([sys.executable, os.path.join(HERE, "_fused_interp.py"), *cases],
                          env=env, capture_output=True, text=True, timeout=600)


def test_fused_step_matches_the_model():
    """Default tiles (split-K with its deterministic reduction), a single split, token rows in
    several tiles (and several deterministic splits), fp32-atomic split-K with few and many
    splits, the deterministic split-K's partials added by the next LayerNorm (in split order,
    NaNs kept, nothing when no GEMM ran since), a head dim that is no power of two (QKV tiles
    wider than a head, as in the small preset), a layer without cross-attention / causal mask /
    qk-norm, attention programs of 16 query rows in three blocks (the causal one skipping key
    blocks), operands loaded before the PDL wait (context key blocks, epilogue vectors) with
    each split-K and without qk-norm or gates, per-GEMM tiles, nothing loaded before the wait
    (the first defaults), a step that may read layer i's cache only after its
    ``wait_layer(i)`` hook, benchmarks/prefill_gemm.py's hand launch of the GEMM kernel, the
    two-stream prefill's head-split kernel against the model's prefill, a 3-step Euler loop
    with a committed prefix, the same loop as ``integrate`` (its I/O kernel between steps) for
    two streams and one, the fused sampler's loop with and without that kernel, steps given
    batched time terms, and the errors for what the kernels do not support."""
    cases = ("default", "one_split", "row_tiles", "atomic", "atomic_splits", "fold_splits",
             "split_fold", "preload", "preload_det", "preload_plain", "gemm_tiles",
             "no_preload", "hd24", "plain", "attn_q_blocks", "wait_layer", "prefill_gemm",
             "prefill_split", "euler", "integrate", "sampler", "time_terms", "errors")
    r = _run(*cases)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.split() == [w for c in cases for w in ("ok", c)], r.stdout


def test_interpreter_checks_refuse_to_run_compiled():
    """Without the interpreter the checks would try to compile for a GPU this CPU lacks."""
    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    r = subprocess.run([sys.executable, os.path.join(HERE, "_fused_interp.py"), "default"],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "TRITON_INTERPRET=1" in r.stderr


def test_sampler_takes_tiles_only_in_the_fused_mode():
    import torch
    from uniwam_policy.config import get_preset
    from uniwam_policy.fused import Blocks
    from uniwam_policy.inference import ActionSampler
    from uniwam_policy.model import UniWAM
    from uniwam_policy.tokenizer import build_tokenizer

    cfg = get_preset("tiny")
    torch.manual_seed(0)
    model, tok = UniWAM(cfg).eval(), build_tokenizer(cfg.tokenizer).eval()
    with pytest.raises(ValueError, match="fused_blocks.*fused\\+cudagraph.*'eager'"):
        ActionSampler(model, tok, mode="eager", fused_blocks=Blocks())
    with pytest.raises(ValueError, match="Blocks.bn must be a power of two >= 16, got 24"):
        Blocks(bn=24)


def test_tile_specs():
    from uniwam_policy.fused import Blocks

    assert Blocks.from_spec("") == Blocks()
    assert Blocks.from_spec("bn=64, atomic=1") == Blocks(bn=64, atomic=1)
    for bad in ("bq=3", "bn", "bn=x"):
        with pytest.raises(ValueError, match=f"tile spec item '{bad}'.*'bm'"):
            Blocks.from_spec(bad)
    with pytest.raises(ValueError, match=r"Blocks.atomic must be one of \(0, 1\), got 2"):
        Blocks.from_spec("atomic=2")


def test_refuses_weights_the_kernels_would_misread():
    import torch
    from uniwam_policy.config import get_preset
    from uniwam_policy.fused import FusedActionStep
    from uniwam_policy.model import UniWAM

    torch.manual_seed(0)
    m = UniWAM(get_preset("tiny"))
    FusedActionStep(m)  # as built: accepted
    w = m.layers[1].action.ffn[0].weight
    w.data = w.data.t().contiguous().t()  # same values, column-major storage
    with pytest.raises(ValueError, match=r"contiguous.*1\.action\.ffn\.0\.weight"):
        FusedActionStep(m)


def test_narrow_linear_is_the_linear_in_fp32():
    """The fused step's encoders / heads as a multiply-sum: the Linear's output, in both of
    their shapes (few inputs, few outputs); in bf16 within one rounding step of an
    fp32-accumulated GEMM (a wrong axis or a dropped bias is off by far more)."""
    import torch
    from uniwam_policy.fused import narrow_linear

    torch.manual_seed(0)
    for n_in, n_out in ((26, 64), (64, 9)):
        lin = torch.nn.Linear(n_in, n_out)
        torch.nn.init.normal_(lin.bias)
        x = torch.randn(2, 5, n_in)
        torch.testing.assert_close(narrow_linear(lin, x), lin(x), atol=1e-5, rtol=1e-5)
        lin16, x16 = lin.to(torch.bfloat16), x.to(torch.bfloat16)
        ref = (x16.float() @ lin16.weight.float().t() + lin16.bias.float()).to(torch.bfloat16)
        got = narrow_linear(lin16, x16)
        assert got.dtype == torch.bfloat16 and got.shape == (2, 5, n_out)
        torch.testing.assert_close(got.float(), ref.float(), atol=0, rtol=2 ** -7)
