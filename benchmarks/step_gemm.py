"""The fused action step's six GEMM shapes (paper preset: M = 2 x 32 = 64 token rows) one at a
time: the step's Triton kernels with the launch shapes ``FusedActionStep`` plans, cuBLAS, and a
plain streaming read of the same weight bytes, one and four programs an SM (what a single
kernel reaches, launch and ramp included).

    python benchmarks/step_gemm.py --out benchmarks/results/step_gemm_<card>.json

Why: the step's GEMMs run at about half the HBM bandwidth (1.04 of 1.6 ms a step stream 1.64 GB
on an H100). Whether a kernel of one such GEMM can stream its 6-19 MB faster at all, or whether
only work across kernel boundaries (a weight prefetch before the previous kernel ends) can,
decides where to work next.

Each case is a CUDA graph of ``--reps`` launches, each on another copy of the weight (together
past the L2, so each launch streams its weight from HBM as in the step), with programmatic
dependent launch where the kernel supports it; the time is the replay's median over the
launches. GPU only, bf16.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import inference as bench  # noqa: E402  (also makes uniwam_policy importable from a checkout)
from uniwam_policy import fused  # noqa: E402

try:
    import triton
    import triton.language as tl
except ImportError:
    triton = None

if triton is not None:

    @triton.jit
    def _stream_read_kernel(w_ptr, out_ptr, n, per_prog, BLOCK: tl.constexpr,
                            PDL: tl.constexpr):
        """Sum this program's ``per_prog`` elements of w (bf16) in fp32 -> out[pid]; a pure
        read at the kernel's best (vector loads, one pass)."""
        fused._enter(PDL)
        pid = tl.program_id(0)
        acc = tl.zeros([BLOCK], dtype=tl.float32)
        lo = pid * per_prog
        for i in range(lo, lo + per_prog, BLOCK):
            offs = i + tl.arange(0, BLOCK)
            acc += tl.load(w_ptr + offs, mask=offs < n, other=0.0).to(tl.float32)
        tl.store(out_ptr + pid, tl.sum(acc, 0))


def _shapes(m) -> dict:
    """name -> (N, K, kind) of one action layer's GEMMs; kind picks the step's kernel."""
    A, D, F_ = m.heads * m.head_dim, m.action_dim, m.action_ffn
    return {"qkv": (3 * A, D, "qkv"), "o": (D, A, "residual"), "cq": (A, D, "matmul"),
            "co": (D, A, "residual"), "up": (F_, D, "gelu"), "down": (D, F_, "residual")}


def _shape_case(step, plan, ws, key, N, K, kind, a, dev, g, l2, sms, peak_bytes) -> dict:
    """The step's kernel, cuBLAS and a streaming read on one GEMM shape -> its result row."""
    m, M = step.m, a.rows
    # --hot: one copy, read again by every launch from the L2 (what a prefetch would give)
    copies = 1 if a.hot else max(2, -(-2 * l2 // (N * K * 2)) + 1)
    lins = [torch.nn.Linear(K, N, device=dev, dtype=torch.bfloat16) for _ in range(copies)]
    x = torch.randn(M, K, device=dev, dtype=torch.bfloat16, generator=g)
    out = torch.empty(M, N, device=dev, dtype=torch.bfloat16)
    xr = torch.zeros(M, N, device=dev, dtype=torch.float32)
    mod = torch.randn(M, 6 * N, device=dev, dtype=torch.bfloat16, generator=g)
    modp = torch.randn(6, N, device=dev, dtype=torch.bfloat16, generator=g)

    def per_launch(fn):
        return bench.cycled_graph_us(fn, lins, a.reps, a.iters)

    if kind == "qkv":
        Na = 32
        kc = torch.zeros(max(1, M // Na), m.heads, 128 + Na, m.head_dim, device=dev,
                         dtype=torch.bfloat16)
        vc = torch.zeros_like(kc)
        ex = type("Expert", (), {})()
        ex.q_norm = torch.nn.RMSNorm(m.head_dim, eps=1e-6, device=dev, dtype=torch.bfloat16)
        ex.k_norm = torch.nn.RMSNorm(m.head_dim, eps=1e-6, device=dev, dtype=torch.bfloat16)

        def tri(lin):
            ex.qkv = lin
            step._qkv(ex, x, ws, kc, vc, 128, Na, plan["qkv"])
    elif kind == "residual":
        def tri(lin):
            step._residual(x, lin, xr, mod, modp, ws, 2, plan[key])
    else:
        def tri(lin):
            step._matmul(x, lin, out, kind == "gelu", plan[key])
    if kind == "gelu":
        def cub(lin):
            torch._addmm_activation(lin.bias, x, lin.weight.t(), use_gelu=True, out=out)
    else:
        def cub(lin):
            torch.addmm(lin.bias, x, lin.weight.t(), out=out)
    numel, block = N * K, 4096
    sink = torch.empty(8 * sms, device=dev, dtype=torch.float32)

    def reader(per_sm: int):
        per_prog = -(-numel // (per_sm * sms * block)) * block

        def read(lin):
            _stream_read_kernel[(-(-numel // per_prog),)](
                lin.weight, sink, numel, per_prog, BLOCK=block, PDL=True, num_warps=8,
                launch_pdl=True)
        return read

    row = {"N": N, "K": K, "kernel": kind, "launch": dataclasses.asdict(plan[key]),
           "bytes_floor_us": numel * 2 / peak_bytes * 1e6}
    cases = (("triton", tri), ("cublas", cub), ("read", reader(1)), ("read4", reader(4)))
    for label, fn in cases:
        try:
            row[f"{label}_us"], row[f"{label}_min_us"] = per_launch(fn)
        except Exception as e:  # report, don't hide
            row[f"{label}_error"] = f"{type(e).__name__}: {str(e)[:300]}"
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="paper")
    p.add_argument("--rows", type=int, default=64, help="token rows M (paper step: 64)")
    p.add_argument("--blocks", default="bn=64,atomic=1", help="FusedActionStep tile spec")
    p.add_argument("--reps", type=int, default=24, help="launches per graph")
    p.add_argument("--iters", type=int, default=30)
    p.add_argument("--hot", action="store_true",
                   help="one weight copy, so every launch reads it from the L2, not HBM")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if not torch.cuda.is_available() or triton is None:
        raise SystemExit("benchmarks/step_gemm.py needs a CUDA GPU and Triton")
    torch.set_grad_enabled(False)
    dev = torch.device("cuda")
    name = torch.cuda.get_device_name(dev)
    props = torch.cuda.get_device_properties(dev)
    sms, l2 = props.multi_processor_count, getattr(props, "L2_cache_size", 50 << 20)
    peak_bytes = bench.PEAKS["H200" if "H200" in name else "H100"][1]
    from uniwam_policy.config import get_preset

    cfg = get_preset(a.preset.replace("-noax", ""))
    m = cfg.model
    blocks = fused.Blocks.from_spec(a.blocks)
    M = a.rows

    # the planner and launchers need only the config and the tiles, not a model
    step = object.__new__(fused.FusedActionStep)
    step.m, step.blocks, step._plans = m, blocks, {}
    step._launch = {"PDL": True, "launch_pdl": True}
    step._gemm = {**step._launch, "PRE_EPI": bool(blocks.pre_epi)}
    plan = step._plan(M)
    ws = fused._Workspace(M, m, torch.bfloat16, dev, 8 * 4096, 4096)
    g = torch.Generator(device=dev).manual_seed(0)
    res = {"device": name, "torch": torch.__version__, "triton": triton.__version__,
           "sms": sms, "rows": M, "blocks": a.blocks, "reps": a.reps, "hot_l2": a.hot,
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "what": "median us per launch, weights cycled past L2 (--hot: one copy, read from "
                   "L2), PDL on for Triton kernels",
           "shapes": {}}
    path = bench.card_path(a.out, "step_gemm", name)
    layer = {"triton": 0.0, "cublas": 0.0, "read": 0.0, "read4": 0.0, "floor": 0.0}
    for key, (N, K, kind) in _shapes(m).items():
        row = _shape_case(step, plan, ws, key, N, K, kind, a, dev, g, l2, sms, peak_bytes)
        for k in layer:
            layer[k] += row.get(f"{k}_us" if k != "floor" else "bytes_floor_us", 0.0)
        res["shapes"][key] = row
        print(f"{key} (N={N}, K={K}): triton {row.get('triton_us', float('nan')):.2f} us, "
              f"cuBLAS {row.get('cublas_us', float('nan')):.2f} us, read "
              f"{row.get('read_us', float('nan')):.2f} / {row.get('read4_us', float('nan')):.2f} "
              f"us (1 / 4 programs an SM), floor {row['bytes_floor_us']:.2f} us",
              flush=True)
        torch.cuda.empty_cache()
    res["layer_us"] = layer
    res["step_ms_at_layers"] = {k: v * m.layers / 1e3 for k, v in layer.items()}
    print(f"one layer: {layer}; x {m.layers} layers (ms): {res['step_ms_at_layers']}")
    bench.write_json(path, res)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
