"""The paper prefill's video-expert GEMMs (M = 2 x 124 = 248 token rows) under cuBLAS against the
fused step's Triton GEMM (``policy/fused.py`` ``_matmul_kernel``: split-K with the deterministic
last-arriver sum, bias in the epilogue) over tile configurations.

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


def _configs(M: int, N: int, K: int, sms: int):
    """(BM, BN, BK, split, num_warps, num_stages) candidates: each tile with no split and with
    the splits that bring the program count nearest the SM count from below and above."""
    out = []
    for bm in (64, 128, 256):
        for bn in (64, 128, 256):
            tiles = _cdiv(M, bm) * _cdiv(N, bn)
            warps = 8 if bm * bn >= 128 * 128 else 4
            stages = 3 if bm * bn >= 128 * 256 else 4
            for split in sorted({1, max(1, sms // tiles), max(1, _cdiv(sms, tiles))}):
                if split > 1 and K // split < 256:
                    continue
                out.append((bm, bn, 64, split, warps, stages))
    return out


def _triton_linear(a, w, b, out, ws, locks, cfg, pdl: bool):
    bm, bn, bk, split, warps, stages = cfg
    M, K = a.shape
    N = w.shape[0]
    k_split = _cdiv(_cdiv(K, split), bk) * bk
    split = _cdiv(K, k_split)
    grid = (_cdiv(N, bn), _cdiv(M, bm), split)
    fused._matmul_kernel[grid](
        a, a.stride(0), w, b, out, out.stride(0), ws, locks, M, N, K, k_split,
        k_ptr=a, v_ptr=a, skb=0, skh=0, skn=0, o_ptr=a, km_ptr=a, skm=0, hlock_ptr=locks,
        n_rows=0, Nq=0, Nk=0, heads=0, scale=0.0, GELU=False, SPLIT=split, BM=bm, BN=bn,
        BK=bk, pf_ptr=w, pf_bytes=0, PREFETCH=0, PDL=pdl, num_warps=warps, num_stages=stages,
        **({"launch_pdl": True} if pdl else {}))


def _shape_case(shape, a, dev, g, l2, sms, pdl, name, deadline) -> dict:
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
        def seq():
            for r in range(a.reps):
                fn(weights[r % copies])
        med, best = bench._graph_ms(seq, a.iters, 3)
        return med * 1e3 / a.reps, best * 1e3 / a.reps

    peak_bytes = bench.PEAKS["H200" if "H200" in name else "H100"][1]
    row = {"N": N, "K": K, "weight_copies": copies,
           "bytes_floor_us": N * K * 2 / peak_bytes * 1e6,
           "flops_at_989_tflops_us": 2 * M * N * K / 989e12 * 1e6}
    row["cublas_us"], row["cublas_min_us"] = per_call(
        lambda w: torch.addmm(bias, x, w.t(), out=out))
    row["triton"] = []
    print(f"{shape} (N={N}, K={K}): cuBLAS {row['cublas_us']:.1f} us", flush=True)
    for cfg in _configs(M, N, K, sms):
        if time.time() > deadline:
            row["triton"].append({"cfg": cfg, "skipped": "budget"})
            continue
        bm, bn, bk, split, warps, stages = cfg
        tiles = _cdiv(N, bn) * _cdiv(M, bm)
        ws = torch.empty(split * M * N if split > 1 else 1, device=dev, dtype=torch.float32)
        locks = torch.zeros(tiles, device=dev, dtype=torch.int32)
        item = {"cfg": dict(zip(("bm", "bn", "bk", "split", "num_warps", "num_stages"), cfg,
                                strict=True)), "programs": tiles * split}
        try:
            _triton_linear(x, weights[0], bias, out, ws, locks, cfg, pdl)
            item["max_abs_diff"] = float((out.float() - ref.float()).abs().max())
            item["us"], item["min_us"] = per_call(
                lambda w, ws=ws, locks=locks, cfg=cfg: _triton_linear(x, w, bias, out, ws, locks,
                                                                      cfg, pdl))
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
        res["shapes"][shape] = _shape_case(shape, a, dev, g, l2, sms, pdl, name, deadline)
        dump()
        torch.cuda.empty_cache()
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
