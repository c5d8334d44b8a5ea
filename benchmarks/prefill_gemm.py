"""The paper prefill's video-expert GEMMs (M = 2 x 124 = 248 token rows) under cuBLAS against the
fused step's Triton GEMM (``policy/fused.py`` ``_matmul_kernel``, bias in the epilogue) over tile
configurations. The split-K configurations in ``results/prefill_gemm_H100.json`` ran on that
kernel as it was at ef7d525, when it could split K; it no longer can, so they are not offered.

    python benchmarks/prefill_gemm.py --out benchmarks/results/prefill_gemm_<card>.json

Why: on an H100 (2026-12-22) the prefill's largest item was 119 calls of one cuBLAS kernel
(96x64 tiles) at about 22 us each, against 5.6 us to stream a 3072 x 3072 weight. At M = 248
those tiles give 3 row tiles x 48 column tiles = 144 programs for 132 SMs (a second wave of 12)
and make every program re-read its slice of the activations; a larger row tile reads each weight
byte once, and split-K fills the SMs.

Each case is a CUDA graph of ``--reps`` calls, each on another copy of the weight (the copies
together exceed the L2, so every call streams its weight from HBM as in the prefill): the
reported time is the replay's median divided by the calls. GPU only, bf16.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import inference as bench  # noqa: E402  (also makes uniwam_policy importable from a checkout)
from uniwam_policy import fused  # noqa: E402

# (N, K) of the paper preset's video expert: QKV, the 3072-wide projections (self-attention
# output, cross-attention q and output), FFN up and down
SHAPES = {"qkv": (9216, 3072), "o": (3072, 3072), "up": (14336, 3072), "down": (3072, 14336)}


def _cdiv(a: int, b: int) -> int:
    return -(-a // b)


def _configs():
    """(BM, BN, BK, num_warps, num_stages) candidates: every pair of tile sizes."""
    out = []
    for bm in (64, 128, 256):
        for bn in (64, 128, 256):
            warps = 8 if bm * bn >= 128 * 128 else 4
            stages = 3 if bm * bn >= 128 * 256 else 4
            out.append((bm, bn, 64, warps, stages))
    return out


def _triton_linear(a, w, b, out, cfg, pdl: bool):
    """out = a @ w^T + b through the fused step's GEMM kernel with the tiles of ``cfg``."""
    bm, bn, bk, warps, stages = cfg
    M, K = a.shape
    N = w.shape[0]
    fused._matmul_kernel[(_cdiv(N, bn), _cdiv(M, bm))](
        a, a.stride(0), w, b, out, out.stride(0), M, N, K, GELU=False, BM=bm, BN=bn, BK=bk,
        PRE_EPI=False, PDL=pdl, num_warps=warps, num_stages=stages,
        **({"launch_pdl": True} if pdl else {}))


def _inductor_case(x, weights, bias, ref, per_call) -> dict:
    """F.linear compiled with inductor's GEMM autotuning (cuBLAS, Triton templates and, on
    sm90, the persistent TMA templates; the autotune log names the winner) -> its row."""
    from torch._inductor import config as ind

    ind.max_autotune_gemm = True
    ind.max_autotune_gemm_backends = "ATEN,TRITON"
    ind.triton.enable_persistent_tma_matmul = True
    lin = torch.compile(F.linear, dynamic=False)
    try:
        t0 = time.time()
        y = lin(x, weights[0], bias)
        item = {"compile_s": round(time.time() - t0, 1),
                "max_abs_diff": float((y.float() - ref.float()).abs().max())}
        item["us"], item["min_us"] = per_call(lambda w: lin(x, w, bias))
    except Exception as e:  # report, don't hide
        item = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
    finally:
        ind.max_autotune_gemm = False
    return item


def _cublas_variants(x, w0, bias, ref, per_call) -> dict:
    """The same product through other cuBLAS problem shapes, which its heuristics tile
    differently -> {variant: {us, min_us, max_abs_diff}}: rows padded to a multiple of 128 or
    64, the transposed problem (out^T = W x^T, the weight's rows as the GEMM's M), and the rows
    in two halves."""
    M, K = x.shape
    N = bias.shape[0]
    pads = {p: torch.zeros(-(-M // p) * p, K, device=x.device, dtype=x.dtype) for p in (64, 128)}
    for xp in pads.values():
        xp[:M] = x
    out_t = torch.empty(N, M, device=x.device, dtype=x.dtype)
    h = M // 2
    out = torch.empty(M, N, device=x.device, dtype=x.dtype)
    cases = {
        "rows_pad64": lambda w: torch.addmm(bias, pads[64], w.t()),
        "rows_pad128": lambda w: torch.addmm(bias, pads[128], w.t()),
        "transposed": lambda w: torch.addmm(bias[:, None], w, x.t(), out=out_t),
        "halves": lambda w: (torch.addmm(bias, x[:h], w.t(), out=out[:h]),
                             torch.addmm(bias, x[h:], w.t(), out=out[h:])),
    }
    check = {"rows_pad64": lambda y: y[:M], "rows_pad128": lambda y: y[:M],
             "transposed": lambda y: y.t(), "halves": lambda y: out}
    res = {}
    for name, fn in cases.items():
        try:
            y = check[name](fn(w0))
            diff = float((y.float() - ref.float()).abs().max())
            us, min_us = per_call(fn)
            res[name] = {"us": round(us, 2), "min_us": round(min_us, 2), "max_abs_diff": diff}
        except Exception as e:  # report, don't hide
            res[name] = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
    return res


def _shape_case(shape, a, dev, g, l2, pdl, name, deadline) -> dict:
    """cuBLAS and every Triton configuration on one weight shape -> its result row."""
    M = a.rows
    N, K = SHAPES[shape]
    copies = max(2, _cdiv(2 * l2, N * K * 2) + 1)
    weights = [torch.randn(N, K, device=dev, dtype=torch.bfloat16, generator=g) * K ** -0.5
               for _ in range(copies)]
    bias = torch.randn(N, device=dev, dtype=torch.bfloat16, generator=g)
    x = torch.randn(M, K, device=dev, dtype=torch.bfloat16, generator=g)
    out = torch.empty(M, N, device=dev, dtype=torch.bfloat16)
    ref = F.linear(x, weights[0], bias)

    def per_call(fn):
        return bench.cycled_graph_us(fn, weights, a.reps, a.iters)

    peak_bytes = bench.PEAKS["H200" if "H200" in name else "H100"][1]
    row = {"N": N, "K": K, "weight_copies": copies,
           "bytes_floor_us": N * K * 2 / peak_bytes * 1e6,
           "flops_at_989_tflops_us": 2 * M * N * K / 989e12 * 1e6}
    row["cublas_us"], row["cublas_min_us"] = per_call(
        lambda w: torch.addmm(bias, x, w.t(), out=out))
    if a.cublas_variants:
        row["cublas_variants"] = _cublas_variants(x, weights[0], bias, ref, per_call)
        print(f"  cuBLAS variants: {row['cublas_variants']}", flush=True)
    if a.inductor:
        row["inductor"] = _inductor_case(x, weights, bias, ref, per_call)
        print(f"  inductor max-autotune: {row['inductor']}", flush=True)
    row["triton"] = []
    print(f"{shape} (N={N}, K={K}): cuBLAS {row['cublas_us']:.1f} us", flush=True)
    for cfg in [] if a.no_triton else _configs():
        if time.time() > deadline:
            row["triton"].append({"cfg": cfg, "skipped": "budget"})
            continue
        bm, bn = cfg[:2]
        item = {"cfg": dict(zip(("bm", "bn", "bk", "num_warps", "num_stages"), cfg, strict=True)),
                "programs": _cdiv(N, bn) * _cdiv(M, bm)}
        try:
            _triton_linear(x, weights[0], bias, out, cfg, pdl)
            item["max_abs_diff"] = float((out.float() - ref.float()).abs().max())
            item["us"], item["min_us"] = per_call(
                lambda w, cfg=cfg: _triton_linear(x, w, bias, out, cfg, pdl))
        except Exception as e:  # report, don't hide (shared memory, registers)
            item["error"] = f"{type(e).__name__}: {str(e)[:200]}"
        row["triton"].append(item)
        print(f"  {item}", flush=True)
    ok = [t for t in row["triton"] if "us" in t and t["max_abs_diff"] < 0.25]
    if ok:
        best = min(ok, key=lambda t: t["us"])
        row["best_triton"] = best
        print(f"  best {best['cfg']}: {best['us']:.1f} us against cuBLAS "
              f"{row['cublas_us']:.1f} us", flush=True)
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--rows", type=int, default=248, help="token rows M (paper prefill: 248)")
    p.add_argument("--shapes", default=",".join(SHAPES), help=f"subset of {list(SHAPES)}")
    p.add_argument("--reps", type=int, default=24, help="GEMM calls per graph")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--budget-s", type=float, default=240.0, help="stop starting cases after")
    p.add_argument("--inductor", action="store_true",
                   help="also time F.linear under inductor's GEMM autotuning (persistent TMA)")
    p.add_argument("--no-triton", action="store_true", help="skip the fused kernel's tiles")
    p.add_argument("--cublas-variants", action="store_true",
                   help="also time cuBLAS on padded, transposed and halved problem shapes")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if not torch.cuda.is_available():
        raise SystemExit("benchmarks/prefill_gemm.py needs a CUDA GPU")
    torch.set_grad_enabled(False)
    dev = torch.device("cuda")
    name = torch.cuda.get_device_name(dev)
    sms = torch.cuda.get_device_properties(dev).multi_processor_count
    l2 = getattr(torch.cuda.get_device_properties(dev), "L2_cache_size", 50 << 20)
    pdl = torch.cuda.get_device_capability(dev)[0] >= 9
    deadline = time.time() + a.budget_s
    res = {"device": name, "torch": torch.__version__, "sms": sms, "rows": a.rows,
           "reps": a.reps, "pdl": pdl, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "what": "median us per GEMM call (out = a @ W^T + b, bf16), weights cycled past L2",
           "shapes": {}}
    path = bench.card_path(a.out, "prefill_gemm", name)

    def dump():
        bench.write_json(path, res)

    g = torch.Generator(device=dev).manual_seed(0)
    for shape in a.shapes.split(","):
        if time.time() > deadline:
            res["shapes"][shape] = {"skipped": "budget"}
            continue
        res["shapes"][shape] = _shape_case(shape, a, dev, g, l2, pdl, name, deadline)
        dump()
        torch.cuda.empty_cache()
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
