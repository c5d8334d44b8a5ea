"""Where the paper preset's time goes, by knock-out: GPU only, timing only (the knocked-out
variants compute wrong numbers on purpose).

1. The fused Euler step (``policy/fused.py``) with one class of its kernels replaced by an empty
   kernel of the same grid (``empty``: the launch and the PDL boundary stay, the work goes) or
   not launched at all (``skip``): what each class's work and each boundary cost. Also the
   attention and LayerNorm kernels at other warp / stage counts.
2. The two-stream prefill (``policy/prefill.py``) with the action expert's side-stream work
   replaced by its precomputed outputs (``video_only``): what the side stream costs the video
   stream.
3. The video expert's six GEMMs at the prefill's M (2 x 124 tokens) through cuBLAS, alone, each
   over distinct weights (no L2 reuse): the GEMM time a prefill layer cannot go under with
   cuBLAS.

    python benchmarks/step_anatomy.py --out benchmarks/results/step_anatomy_<card>.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import inference as bench  # noqa: E402  (also makes uniwam_policy importable from a checkout)
import triton  # noqa: E402  (after the above: a GPU-only script)
import triton.language as tl  # noqa: E402
from uniwam_policy import fused  # noqa: E402
from uniwam_policy.fused import Blocks, FusedActionStep  # noqa: E402


@triton.jit
def _empty_kernel(PDL: tl.constexpr):
    fused._enter(PDL)


CLASSES = ("ln", "qkv", "attn", "matmul", "residual")  # matmul: cq + up; residual: o + co + down


class KnockedStep(FusedActionStep):
    """The fused step with kernel classes knocked out: ``knock[class]`` "empty" (an empty
    kernel of the same grid), "empty1" (an empty kernel of one program) or "skip"."""

    def __init__(self, model, blocks, knock=None, **kw):
        super().__init__(model, blocks, **kw)
        self.knock = dict(knock or {})

    def _knocked(self, cls, grid) -> bool:
        how = self.knock.get(cls)
        if how is None:
            return False
        if how in ("empty", "empty1"):
            _empty_kernel[(1,) if how == "empty1" else grid](num_warps=4, **self._launch)
        return True

    def _ln(self, x, *a, **kw):
        if not self._knocked("ln", (x.shape[0],)):
            super()._ln(x, *a, **kw)

    def _qkv(self, ex, a, ws, kc, vc, n_ctx, Na, shape):
        if not self._knocked("qkv", (shape.n_tiles, shape.m_tiles)):
            super()._qkv(ex, a, ws, kc, vc, n_ctx, Na, shape)

    def _matmul(self, a, lin, out, gelu, shape):
        if not self._knocked("matmul", (shape.n_tiles, shape.m_tiles)):
            super()._matmul(a, lin, out, gelu, shape)

    def _residual(self, a, lin, x, mod, modp, ws, gate, shape):
        if not self._knocked("residual", (shape.n_tiles, shape.m_tiles, shape.split)):
            super()._residual(a, lin, x, mod, modp, ws, gate, shape)

    def _attention(self, q, out, B, *a):
        if not self._knocked("attn", (B * self.m.heads,)):
            super()._attention(q, out, B, *a)


# name -> knock-outs and extra Blocks fields (added to --blocks)
STEP_VARIANTS = {
    "full": ({}, ""),
    "ln empty": ({"ln": "empty"}, ""),
    "ln skip": ({"ln": "skip"}, ""),
    "attn empty": ({"attn": "empty"}, ""),
    "attn skip": ({"attn": "skip"}, ""),
    "qkv empty": ({"qkv": "empty"}, ""),
    "matmul (cq, up) empty": ({"matmul": "empty"}, ""),
    "residual (o, co, down) empty": ({"residual": "empty"}, ""),
    "gemms empty": ({"qkv": "empty", "matmul": "empty", "residual": "empty"}, ""),
    "all empty (same grids)": (dict.fromkeys(CLASSES, "empty"), ""),
    "all empty (one program each)": (dict.fromkeys(CLASSES, "empty1"), ""),
    "all skip (step inputs / outputs only)": (dict.fromkeys(CLASSES, "skip"), ""),
    # the attention / LayerNorm launch shapes the Blocks defaults replaced (see fused.py)
    "attn_stages=2": ({}, "attn_stages=2"),
    "attn_warps=4": ({}, "attn_warps=4"),
    "ln_warps=4": ({}, "ln_warps=4"),
}


def _step_part(model, cache, x, sig, ref, iters, spec, out, dump):
    rows = out.setdefault("step", {"blocks": spec, "pdl": True, "rows": []})["rows"]
    for name, (knock, extra) in STEP_VARIANTS.items():
        row = {"variant": name}
        try:
            bl = Blocks.from_spec(",".join(filter(None, (spec, extra))))
            step = KnockedStep(model, bl, knock, pdl=True, compile_io=True)
            with torch.no_grad():
                got = step(cache, x, sig)
            row["max_abs_diff_vs_eager_step"] = bench.max_abs_diff(got, ref)
            row["median_ms"], row["min_ms"] = bench._graph_ms(
                lambda step=step: step(cache, x, sig), iters, 5)
        except Exception as e:  # report, don't hide
            row["error"] = f"{type(e).__name__}: {str(e)[:300]}"
        rows.append(row)
        print(json.dumps(row), flush=True)
        dump()


def _replay(p, memo, action, real_out):
    """The prefill's phase functions with the action experts' work knocked out: their QKV
    phase does nothing (their query / K/V slots keep stale values) and their output phase
    returns ``memo``'s recorded result."""
    real_qkv = p.qkv_into

    def qkv(ex, *a):
        if id(ex) not in action:
            real_qkv(ex, *a)

    def post(layer, ex, *a, **kw):
        return memo["out", id(ex)] if id(ex) in action else real_out(layer, ex, *a, **kw)

    p.qkv_into, p._out = qkv, post


def _prefill_part(model, counts, lat, ids, tmask, state, sv, reserve, iters, out, dump, ref):
    from uniwam_policy.prefill import TwoStreamPrefill

    ctx_kv = model.pack_context_kv()
    res = out.setdefault("prefill", {})
    action = {id(layer.action) for layer in model.layers}
    for name in ("two-stream", "two-stream, GELU as its own kernel", "video_only"):
        try:
            p = TwoStreamPrefill(model, options={"triton.enable_pdl": True},
                                 gelu_epilogue="own kernel" not in name)
            call = lambda p=p: p(counts, lat, ids, tmask, state, sv, reserve=reserve,  # noqa: E731
                                 ctx_kv=ctx_kv)
            if name == "video_only":
                real_out, memo = p._out, {}

                def rec_out(layer, ex, *a, real=real_out, memo=memo, **kw):
                    r = real(layer, ex, *a, **kw)
                    if id(ex) in action:
                        memo["out", id(ex)] = r
                    return r

                p._out = rec_out
                with torch.no_grad():
                    call()  # record the action expert's outputs once
                torch.cuda.synchronize()
                _replay(p, memo, action, real_out)
            med, best = bench._graph_ms(call, iters, 3)
            res[name] = {"median_ms": med, "min_ms": best}
            if name != "video_only":  # its action K/V are stale on purpose
                with torch.no_grad():
                    got = call()
                n = ref.n_ctx
                res[name]["max_abs_diff_vs_eager_kv"] = max(
                    float((b[:, :, :n].float() - a[:, :, :n].float()).abs().max())
                    for a, b in zip(ref.k + ref.v, got.k + got.v, strict=True))
        except Exception as e:  # report, don't hide
            res[name] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
        print(json.dumps({"prefill": name, **res[name]}), flush=True)
        dump()


def _prefill_profile_part(model, counts, lat, ids, tmask, state, sv, reserve, out, dump):
    """Kernel table of one two-stream prefill (run outside a graph; the kernels' own times)."""
    from uniwam_policy.prefill import TwoStreamPrefill

    ctx_kv = model.pack_context_kv()
    p = TwoStreamPrefill(model, options={"triton.enable_pdl": True})
    with torch.no_grad():
        for _ in range(2):  # compile, warm up
            p(counts, lat, ids, tmask, state, sv, reserve=reserve, ctx_kv=ctx_kv)
        out["prefill_kernels"] = bench._profile(
            lambda: p(counts, lat, ids, tmask, state, sv, reserve=reserve, ctx_kv=ctx_kv),
            top=30)
    print(json.dumps(out["prefill_kernels"], indent=1), flush=True)
    dump()


def _linear_us(M, K, N, copies, iters, fn=F.linear) -> float:
    """us per call of ``fn(x (M, K), W (N, K), b (N,))`` over ``copies`` distinct weights, so
    no call finds its weights in L2."""
    dev, dt = torch.device("cuda"), torch.bfloat16
    x = torch.randn(M, K, device=dev, dtype=dt)
    wb = [(torch.randn(N, K, device=dev, dtype=dt) * 0.02, torch.zeros(N, device=dev, dtype=dt))
          for _ in range(copies)]
    med, _ = bench._graph_ms(lambda: [fn(x, w, b) for w, b in wb], iters, 3)
    return round(med / copies * 1e3, 2)


def _linear_gelu(x, w, b):
    return F.gelu(F.linear(x, w, b), approximate="tanh")


def _addmm_gelu(x, w, b):  # cuBLASLt's bias + GELU (tanh) epilogue
    return torch._addmm_activation(b, x, w.t(), use_gelu=True)


def _gemm_part(model, iters, out, dump, copies=8):
    """cuBLAS F.linear at the prefill's M (cuBLAS and cuBLASLt front ends), and the up
    projection's GELU as a cuBLASLt epilogue against a separate kernel."""
    m = model.cfg.model
    M = 2 * (model.cfg.tokens_per_latent + m.n_learnable)
    Dv, Fv = m.video_dim, m.video_ffn
    A = m.heads * m.head_dim
    shapes = {"qkv": (Dv, 3 * A), "o": (A, Dv), "cq": (Dv, A), "co": (A, Dv), "up": (Dv, Fv),
              "down": (Fv, Dv)}
    res = out.setdefault("video_gemms", {"M": M})
    jobs = [("cublas", name, K, N, F.linear) for name, (K, N) in shapes.items()]
    jobs += [("cublaslt", name, K, N, F.linear) for name, (K, N) in shapes.items()]
    jobs += [("up + gelu", "linear, gelu", *shapes["up"], _linear_gelu),
             ("up + gelu", "_addmm_activation(use_gelu)", *shapes["up"], _addmm_gelu)]
    for lib, name, K, N, fn in jobs:
        try:
            torch.backends.cuda.preferred_blas_library("cublaslt" if lib == "cublaslt"
                                                       else "cublas")
            us = _linear_us(M, K, N, copies, iters, fn)
        except Exception as e:  # report, don't hide
            us = f"{type(e).__name__}: {str(e)[:200]}"
        finally:
            torch.backends.cuda.preferred_blas_library("cublas")
        res.setdefault(lib + "_us", {})[name] = us
        print(json.dumps({"gemm": lib, "name": name, "us": us}), flush=True)
        dump()
    ok = [v for v in res["cublas_us"].values() if isinstance(v, float)]
    if len(ok) == len(shapes):
        res["cublas_layer_us"] = round(sum(ok), 1)
        res["cublas_prefill_layers_ms"] = round(sum(ok) * m.layers / 1e3, 3)
        dump()


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="paper")
    p.add_argument("--blocks", default="bn=64,atomic=1", help="fused.Blocks spec of the step")
    p.add_argument("--parts", default="step,prefill,gemms",
                   help="comma list of step, prefill, prefill_profile, gemms")
    p.add_argument("--iters", type=int, default=30)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if not torch.cuda.is_available():
        raise SystemExit("benchmarks/step_anatomy.py needs a CUDA GPU")
    torch.set_grad_enabled(False)
    dev = torch.device("cuda")
    cfg, model, tok, counts, frame, ids, tmask, state, sv, x = bench.latency_setup(
        a.preset, dev, torch.bfloat16)
    B, H = frame.shape[0], cfg.model.horizon
    sig = torch.full((B, H), 0.5, device=dev)
    reserve = model.action_tokens(H)
    with torch.no_grad():
        lat = tok.encode_current(frame)
        cache = model.prefill(counts, lat, ids, tmask, state, sv, reserve=reserve)
        ref = model.action_step(cache, x, sig)
    name = torch.cuda.get_device_name(dev)
    out = {"device": name, "torch": torch.__version__, "triton": triton.__version__,
           "preset": a.preset, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "what": "knock-out timings (CUDA-graph replay, median ms); knocked-out variants "
                   "compute wrong numbers on purpose"}
    path = bench.card_path(a.out, "step_anatomy", name)

    def dump():
        bench.write_json(path, out)

    parts = a.parts.split(",")
    if "step" in parts:
        _step_part(model, cache, x, sig, ref, a.iters, a.blocks, out, dump)
    if "prefill" in parts:
        _prefill_part(model, counts, lat, ids, tmask, state, sv, reserve, a.iters, out, dump,
                      cache)
    if "prefill_profile" in parts:
        _prefill_profile_part(model, counts, lat, ids, tmask, state, sv, reserve, out, dump)
    if "gemms" in parts:
        _gemm_part(model, a.iters, out, dump)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
