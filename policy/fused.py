"""The action expert's Euler step as hand-written Triton kernels (``FusedActionStep``; the
sampler's ``fused+cudagraph`` mode).

Why: at M = rows x H = 64 tokens the step is latency-bound, not bandwidth-bound. inductor, cuBLAS
and cuDNN run about 23 kernels per action layer (2.70 ms a step for the paper preset on an H200,
against 0.34 ms to read its weights once). Here one action layer is 11 kernels (7 without
text/state cross-attention), and the step takes 1.78-2.02 ms on the same card
(``benchmarks/results/fused_H200.json``; 1.52 ms on an H100 with the defaults and ``bn=64,
atomic=1``):

1. LayerNorm + adaLN modulation of the fp32 residual stream, one program per token;
2. QKV GEMM with bias and per-head q/k RMSNorm in its epilogue, which writes q to a buffer and
   k/v straight into the static KV cache's action slots;
3. attention of the action tokens over [context | action slots], causal over the actions;
4. output GEMM (split-K) whose gated result goes into the residual stream (below);
5.-8. the same four for the text/state cross-attention (affine LayerNorm, no gate);
9. LayerNorm + modulation; 10. FFN up GEMM -> GELU (tanh); 11. FFN down GEMM (split-K) -> gated
   residual, its partials added by the next layer's first LayerNorm (or, after the last layer,
   the I/O kernel or the step's end).

Split-K is deterministic by default: every split stores its gated fp32 partial tile, and the
next kernel to read the residual stream (the LayerNorm after, the I/O kernel between Euler
steps, or the step's end) adds the partials of its row in split order, all loads in flight at
once, before it uses the row. ``Blocks(atomic=1)`` instead adds each split into the residual
with fp32 atomics: 0.07 ms a step faster still, but the order of the adds, and so the last bits,
change from run to run. Measured on one H100 (``benchmarks/results/split_sums_2026-12-24.json``
run 3; paper preset, the whole call): partials summed by the next reader 22.77 ms, fp32
atomics 22.18 ms, and the reduction this replaced, in which the split that arrived last at a
tile's counter summed the partials (a counter round trip and a serial tail in every split GEMM),
24.95 ms; 16 K splits of 64 columns 25.24 ms (two waves of 128 KB programs). Tried on other
machines and removed (code at f4a6ea0): int64 fixed-point atomics (integer adds commute, so also
repeatable) folded by the next reader, 23.98 ms at 32-column tiles and 24.96 ms at 64 against
22.03 for fp32 atomics (run 1: a 64-bit red costs more than an fp32 one); the fold's partials
loaded one after another, 22.86-22.93 ms against 21.97 (run 2). One step
(run 5): 1.57-1.59 ms, fp32 atomics 1.51; 96 or 64 programs a split GEMM 1.59 / 1.60, the
LayerNorms in 16 / 4 warps 1.57 / 1.63. The whole call on the default again (run 4): 22.77-22.80
ms, atomics 22.26-22.27; ``paper-noax`` 18.05-18.06 against 17.65-17.71 ms.

Each LayerNorm loads its affine weights and adaLN modulation (which no kernel of the step writes)
before the PDL wait (``Blocks.ln_pre``, the default): a step 1.567-1.582 -> 1.551-1.567 ms, with
atomics 1.483 -> 1.474; the call 22.45 -> 22.36 ms, with atomics 21.67 -> 21.49 (run 7); at the
new default (run 8, the same machine) 22.43 against 22.52 ms with ``ln_pre=0``, atomics 21.51-21.57
ms, ``paper-noax`` 17.77-17.88 against 17.94 ms, atomics 17.21-17.26.

Tried and removed, each slower on the GPU (``benchmarks/results/fused_H100.json``,
``fused_overlap_2026-12-22.json``; the code is in the history at 1aa1bd8, 38846bc and
5e5b64b): split-K in the QKV and up-projection GEMMs too (2.36 against 2.06 ms a step, H100);
each head's attention in the tail of the GEMM that makes its q (2.50 ms); L2 prefetches of the
next GEMM's weights (2.13 / 2.52 ms), or of each kernel's own operands, before the PDL wait (1.83
against 1.65 ms, H200); the cross-attention's projections folded into the context keys / values,
as one kernel for the sublayer (2.02-2.52 against 1.80 ms, H100: 1.5M fp32 atomic adds a layer)
or as two (2.00-2.05 ms: the folded output GEMM is slower than the one it replaces); each
LayerNorm but the first in the tail of the residual GEMM before it, the last programs to finish
waiting on a counter for the rest and then normalizing a row each (3 kernels fewer a layer, at
7f86c95): 1.745 against 1.552 ms a step, 24.58 against 22.49-22.58 ms a call (H100, run 1 of
``attention_q_blocks_2026-12-22.json``), since the wait (a release fence, a counter round trip,
the poll) costs more than the kernel boundary it replaces. The first Euler step beside the
prefill with its split-K GEMMs in 16-64 programs and its cross-q / FFN-up GEMMs in ``bn``
columns, to hold fewer SMs the prefill's GEMMs want (183694c): 22.45-22.51 against 22.47-22.62
ms a call (H100, ``io_kernel_2026-12-24.json`` run 4).

Loads before the PDL wait (``Blocks.kv_preload``, ``pre_epi``): with programmatic dependent
launch a kernel's programs are resident while the kernel before still runs, so what they read
that no kernel of the step writes can be in flight by then: an attention program's context
key / value blocks (the prefill's), a GEMM's bias, adaLN gate and q/k norm weights. Weight
tiles loaded before the wait (1.83-2.09 ms) and earlier launches of the next kernel (1.77-1.79
ms) lost and were removed: a GEMM's programs hold 128-192 KB of shared memory, so the next
GEMM's cannot be resident beside them, and the LayerNorm before a GEMM is too short to hide its
first loads.

The defaults (``benchmarks/results/step_anatomy_2026-12-22.json``, one H100, with ``bn=64,
atomic=1`` and PDL; where the step's time goes by knock-out is there too): two context blocks
before the wait, attention in 8 warps and 3 stages, LayerNorm in 8 warps take the step from
1.79 to 1.71 ms; the epilogue vectors before the wait to 1.63; cross-q / FFN-up column tiles of
16 (``wide_bn``; 192 and 256 programs instead of 48 and 64) to 1.59. Then attention programs
of 16 query rows (``attn_bq``: two a head, 96 an attention instead of 48; a causal one stops at
the key block of its last query) in 4 warps and 1 stage: a step 1.569 -> 1.519 ms, the call
22.68 -> 22.07 ms, then 22.60 -> 22.04-22.12 ms on a rerun, and with the deterministic split-K
25.64 -> 24.96 ms (H100, ``benchmarks/results/attention_q_blocks_2026-12-22.json`` runs 2-4;
beside it: 2 stages 1.534 ms, 8 warps 1.529, 32-row programs 1.561, key blocks of 32 / 128
1.578 / 1.558, one / no context block before the wait 1.564 / 1.629). Slower, so not defaults:
QKV row tiles of 32 (1.86 ms), more K splits (``target_ctas`` 192 / 256: 1.81-1.83), K tiles of
64 (1.75), 3 GEMM stages (1.71), and QKV column tiles across heads with the q/k RMSNorm moved
into the attention kernel (1.63-1.74 ms; code at c7e4a1f).

A step called alone (``__call__``; ``io_kernel=0`` in the sampler) runs its input / output
work around the layers (action encoders, time MLP, output norm and heads) compiled. The
encoders and heads, 9 or 26 features wide, are fp32 multiply-sums (``narrow_linear``: cuBLAS
took unaligned kernels for them), and the sampler makes every step's time terms in one pass
(``time_terms``): a step 1.596 -> 1.570 ms, a call 23.17 -> 22.90 ms and then 22.88 -> 22.64
ms (H100, each pair on one machine; ``benchmarks/results/step_gemm_race_2026-12-22.json`` runs
8-9).

Between two Euler steps (``integrate``, the sampler's loop; ``Blocks.io_kernel=1``, the
default) the output LayerNorm with its adaLN, both heads, ``x += dt * v``, the committed prefix,
both encoders with the positions, and the next step's first LayerNorm are one kernel (one
program per token row) in place of about 11 compiled by inductor. It reads the encoders'
weights transposed (one copy a call), along the 1024 model dims as it reads the heads': read as
stored, in 26- / 9-wide rows, its PTX held 1312 warp shuffles, it spilled 36 bytes and gained
nothing (21.94 against 21.85 ms a call, ``bn=64,atomic=1``). Transposed (304 shuffles, no
spills): 21.97-22.05 against 22.20-22.24 ms, the deterministic split-K 24.76-24.87 against
24.86-24.99, ``paper-noax`` 17.39-17.60 against 17.57-17.72 (H100,
``benchmarks/results/io_kernel_2026-12-24.json`` runs 2-3, one machine).

A first version fused each LayerNorm into the next GEMM's prologue (8 kernels a layer). It was
slower (3.3 ms a step): every GEMM program re-read the fp32 rows and both modulation rows of
all 64 tokens, three times the bytes of its weight slice.

Numerics: the residual stream stays fp32 through the step; the eager model rounds it to the
weights' dtype after every op. GEMM and attention inputs are in the weights' dtype with fp32
accumulation. Only arch "mixed" (UniWAM itself) is supported.

Tests run these kernels on CPU through Triton's interpreter (``TRITON_INTERPRET=1``), and
compile them for sm_90 as the paper preset launches them (``benchmarks/fused_compile.py``: shared
memory, pipelined GEMM loads), so a tile spec is vetted before it costs device time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

from .model import pack_order

try:
    import triton
    import triton.language as tl
except ImportError:  # the sampler's other modes need no Triton
    triton = None

__all__ = ["Blocks", "FusedActionStep", "narrow_linear"]


@dataclass(frozen=True)
class Blocks:
    """Tile sizes and launch shapes (tuned with ``benchmarks/fused_step.py``).

    ``target_ctas``: split-K GEMMs are split until tiles x splits reaches about this many
    programs (an H100/H200 has 132 SMs)."""

    bm: int = 64
    bk: int = 128
    bn: int = 64
    bkv: int = 64
    target_ctas: int = 128
    num_warps: int = 4
    num_stages: int = 4
    # split-K sums: 0 each split's fp32 partial stored, summed in split order by the next
    # kernel that reads the residual (bitwise repeatable); 1 fp32 atomics into the residual
    # (faster, the last bits vary from run to run)
    atomic: int = 0
    # Loads before the PDL wait, of operands no kernel of the step writes, issued while the
    # kernel before still runs: ``kv_preload`` context key / value blocks of each attention
    # program; ``pre_epi`` 1: each GEMM's epilogue operands (bias, adaLN gate, q/k norm weights).
    kv_preload: int = 2
    pre_epi: int = 1
    qkv_bm: int = 0  # the QKV GEMM's row tile (0: bm)
    # the cross-q and FFN-up GEMMs' column tile (0: bn); narrow, so that these GEMMs, which do
    # not split K, still fill the SMs (paper preset: 192 and 256 programs, not 48 and 64)
    wide_bn: int = 16
    attn_stages: int = 1
    attn_warps: int = 4
    ln_warps: int = 8
    # 1: each LayerNorm loads its affine weights and modulation before the PDL wait
    ln_pre: int = 1
    attn_bq: int = 16  # query rows of an attention program (0: all of a head's, one program)
    # 1: the sampler runs its Euler steps through ``FusedActionStep.integrate``, the work
    # between two steps (output norm, heads, update, prefix, encoders, layer 0's first
    # LayerNorm) one kernel; 0: a step a call, that work compiled by inductor (~11 kernels)
    io_kernel: int = 1
    # the between-steps kernel's warps (at 8 its programs hold a head's and an encoder's 32 x
    # 1024 weight tiles, paper preset, in 254 registers without spilling)
    io_warps: int = 8

    @classmethod
    def from_spec(cls, spec: str) -> Blocks:
        """``"bn=64,atomic=1"`` -> ``Blocks(bn=64, atomic=1)``; "" -> the defaults."""
        names = [f.name for f in fields(cls)]
        kw = {}
        for item in filter(None, spec.split(",")):
            key, eq, val = item.strip().partition("=")
            if not eq or key not in names or not val.isdigit():
                raise ValueError(f"tile spec item {item!r}: want NAME=INT with NAME one of "
                                 f"{names}")
            kw[key] = int(val)
        return cls(**kw)

    def __post_init__(self):
        for name in ("bm", "bk", "bn", "bkv", "qkv_bm", "wide_bn", "attn_bq"):
            v = getattr(self, name)
            if name in ("qkv_bm", "wide_bn", "attn_bq") and v == 0:
                continue
            if v < 16 or v & (v - 1):
                raise ValueError(f"Blocks.{name} must be a power of two >= 16, got {v}")
        for name, valid in (("atomic", (0, 1)), ("kv_preload", (0, 1, 2)), ("pre_epi", (0, 1)),
                            ("ln_pre", (0, 1)), ("io_kernel", (0, 1))):
            if getattr(self, name) not in valid:
                raise ValueError(f"Blocks.{name} must be one of {valid}, got "
                                 f"{getattr(self, name)}")
        if (self.target_ctas < 1 or self.num_warps < 1 or self.num_stages < 1
                or self.attn_stages < 1 or self.attn_warps < 1 or self.ln_warps < 1
                or self.io_warps < 1):
            raise ValueError(f"Blocks counts must be >= 1, got {self}")


def narrow_linear(lin: torch.nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``lin(x)`` as an fp32 multiply-sum over the input features, rounded to the weight's
    dtype: for the action encoders and heads, whose 9 or 26 inputs / outputs (not a multiple of
    8) make cuBLAS take unaligned kernels (4-10 us each on an H100, four a step), while under
    inductor this is one small kernel fused with the work around it. Eager, it makes the
    (..., N, K) product in fp32: for small N x K only."""
    y = (x.to(torch.float32).unsqueeze(-2) * lin.weight.to(torch.float32)).sum(-1)
    return (y + lin.bias.to(torch.float32)).to(lin.weight.dtype)


def _key_mask(ctx_mask: torch.Tensor, B: int, cross: bool) -> torch.Tensor | None:
    """The cross-attention's key mask as the kernels read it: (B, Lc) int8, or None without
    cross-attention (``cross`` False)."""
    return ctx_mask.reshape(B, -1).to(torch.int8) if cross else None


def _pow2(n: int, lo: int = 16) -> int:
    return max(lo, 1 << (int(n) - 1).bit_length())


if triton is not None:

    @triton.jit
    def _enter(PDL: tl.constexpr):
        """Every kernel's start: with programmatic dependent launch, wait for the kernel before
        this one to finish (its writes visible), then let the next one launch. What a kernel
        loads before this reads only what no kernel of the step writes."""
        if PDL:
            tl.extra.cuda.gdc_wait()
            tl.extra.cuda.gdc_launch_dependents()

    @triton.jit
    def _fold_row(x_ptr, ws_ptr, m, k, kk, K, PARTS: tl.constexpr):
        """Row m of the fp32 residual x (M, K; M programs) with the last split-K GEMM's PARTS
        fp32 partials ws (PARTS, M, K) added in split order, written back -> the row (fp32).
        The loop is unrolled: every partial's load is in flight at once (loaded one after
        another they cost 0.03 ms a step more, H100)."""
        x = tl.load(x_ptr + m * K + k, mask=kk, other=0.0)
        MK = tl.num_programs(0) * K
        for s in tl.static_range(PARTS):
            x = x + tl.load(ws_ptr + s * MK + m * K + k, mask=kk, other=0.0,
                            cache_modifier=".cg")
        tl.store(x_ptr + m * K + k, x, mask=kk)
        return x

    @triton.jit
    def _ln_operands(m, k, kk, K, mod_ptr, stride_modm, modp_ptr, lnw_ptr, lnb_ptr,
                     SH: tl.constexpr, SC: tl.constexpr, AFFINE: tl.constexpr):
        """fp32 (BK,) vectors of row m's LayerNorm: affine weight and bias (ones / zeros
        without AFFINE), adaLN shift and scale (zeros for SH < 0)."""
        if AFFINE:
            w = _vec(lnw_ptr, k, kk)
            b = _vec(lnb_ptr, k, kk)
        else:
            w = tl.full(k.shape, 1.0, dtype=tl.float32)
            b = tl.zeros(k.shape, dtype=tl.float32)
        if SH >= 0:
            row = mod_ptr + m * stride_modm
            sh = _vec(row + SH * K, k, kk) + _vec(modp_ptr + SH * K, k, kk)
            sc = _vec(row + SC * K, k, kk) + _vec(modp_ptr + SC * K, k, kk)
        else:
            sh = tl.zeros(k.shape, dtype=tl.float32)
            sc = tl.zeros(k.shape, dtype=tl.float32)
        return w, b, sh, sc

    @triton.jit
    def _ln_mod_kernel(x_ptr, stride_xm, ws_ptr, mod_ptr, stride_modm, modp_ptr, lnw_ptr,
                       lnb_ptr, out_ptr, stride_om, K, eps, SH: tl.constexpr, SC: tl.constexpr,
                       AFFINE: tl.constexpr, PARTS: tl.constexpr, BK: tl.constexpr,
                       PRE: tl.constexpr, PDL: tl.constexpr):
        """Row m: out = LayerNorm(x)[* w + b][* (1 + scale) + shift], in out's dtype; the adaLN
        shift / scale are the token's time modulation (M, 6, K) plus the layer's own (6, K).
        PARTS > 0: first the last split-K GEMM's partials are added into x
        (:func:`_fold_row`; x then dense, stride K). PRE: the affine weights and modulation
        (which no kernel of the step writes) are loaded before the PDL wait."""
        m = tl.program_id(0)
        k = tl.arange(0, BK)
        kk = k < K
        if PRE:
            w, b, sh, sc = _ln_operands(m, k, kk, K, mod_ptr, stride_modm, modp_ptr, lnw_ptr,
                                        lnb_ptr, SH, SC, AFFINE)
        _enter(PDL)
        if not PRE:
            w, b, sh, sc = _ln_operands(m, k, kk, K, mod_ptr, stride_modm, modp_ptr, lnw_ptr,
                                        lnb_ptr, SH, SC, AFFINE)
        if PARTS:
            x = _fold_row(x_ptr, ws_ptr, m, k, kk, K, PARTS)
        else:
            x = tl.load(x_ptr + m * stride_xm + k, mask=kk, other=0.0)
        mean = tl.sum(x, 0) / K
        xc = tl.where(kk, x - mean, 0.0)
        h = xc / tl.sqrt(tl.sum(xc * xc, 0) / K + eps)
        if AFFINE:
            h = h * w + b
        if SH >= 0:
            h = h * (1.0 + sc) + sh
        tl.store(out_ptr + m * stride_om + k, h.to(out_ptr.dtype.element_ty), mask=kk)

    @triton.jit
    def _dot_tile(a_ptr, stride_am, w_ptr, offs_m, offs_n, n_ok, M, K, k_lo, k_hi,
                  BM: tl.constexpr, BN: tl.constexpr, BK: tl.constexpr):
        """fp32 (BM, BN) tile of a[offs_m, k_lo:k_hi] @ W[offs_n, k_lo:k_hi]^T, W (N, K)."""
        acc = tl.zeros([BM, BN], dtype=tl.float32)
        for k0 in range(k_lo, k_hi, BK):
            offs_k = k0 + tl.arange(0, BK)
            a = tl.load(a_ptr + offs_m[:, None] * stride_am + offs_k[None, :],
                        mask=(offs_m[:, None] < M) & (offs_k[None, :] < K), other=0.0)
            w = tl.load(w_ptr + offs_n[None, :] * K + offs_k[:, None],
                        mask=n_ok[None, :] & (offs_k[:, None] < K), other=0.0)  # (BK, BN)
            acc = tl.dot(a.to(w.dtype), w, acc)
        return acc

    @triton.jit
    def _vec(ptr, offs, ok):
        """fp32 ptr[offs] (0 where not ok)."""
        return tl.load(ptr + offs, mask=ok, other=0.0).to(tl.float32)

    @triton.jit
    def _head_rms(x, w, eps, HD: tl.constexpr):
        """Each row of fp32 x (R, BD; zero past HD) RMSNormed over its HD channels, times the
        fp32 weight w (BD,)."""
        return x / tl.sqrt(tl.sum(x * x, 1) / HD + eps)[:, None] * w[None, :]

    @triton.jit
    def _gate_tile(offs_m, offs_n, mod_ptr, stride_modm, modp_ptr, M, N, G: tl.constexpr,
                   BM: tl.constexpr, BN: tl.constexpr):
        """fp32 (BM, BN) adaLN gate: column block G of the token's modulation (M, 6, N) plus
        the layer's own (6, N); ones for G < 0 (no gate)."""
        if G >= 0:
            ok = (offs_m[:, None] < M) & (offs_n[None, :] < N)
            g = (tl.load(mod_ptr + offs_m[:, None] * stride_modm + G * N + offs_n[None, :],
                         mask=ok, other=0.0).to(tl.float32)
                 + _vec(modp_ptr + G * N, offs_n, offs_n < N)[None, :])
        else:
            g = tl.full([BM, BN], 1.0, dtype=tl.float32)
        return g

    @triton.jit
    def _matmul_kernel(a_ptr, stride_am, w_ptr, b_ptr, out_ptr, stride_om, M, N, K,
                       GELU: tl.constexpr, BM: tl.constexpr, BN: tl.constexpr,
                       BK: tl.constexpr, PRE_EPI: tl.constexpr, PDL: tl.constexpr):
        """out (M, N) = [GELU](a @ W^T + b), W (N, K); program (n-tile, m-tile). PRE_EPI: the
        bias is loaded before the PDL wait."""
        offs_n = tl.program_id(0) * BN + tl.arange(0, BN)
        offs_m = tl.program_id(1) * BM + tl.arange(0, BM)
        n_ok = offs_n < N
        if PRE_EPI:
            bias = _vec(b_ptr, offs_n, n_ok)
        _enter(PDL)
        acc = _dot_tile(a_ptr, stride_am, w_ptr, offs_m, offs_n, n_ok, M, K, 0, K, BM, BN, BK)
        if not PRE_EPI:
            bias = _vec(b_ptr, offs_n, n_ok)
        acc += bias[None, :]
        if GELU:  # tanh approximation, written with exp (portable to the interpreter)
            u = 0.7978845608028654 * (acc + 0.044715 * acc * acc * acc)
            acc = 0.5 * acc * (2.0 - 2.0 / (tl.exp(2.0 * u) + 1.0))
        tl.store(out_ptr + offs_m[:, None] * stride_om + offs_n[None, :],
                 acc.to(out_ptr.dtype.element_ty), mask=(offs_m[:, None] < M) & n_ok[None, :])

    @triton.jit
    def _qkv_kernel(a_ptr, stride_am, w_ptr, b_ptr, qn_ptr, kn_ptr, q_ptr, stride_qm, k_ptr,
                    skb, skh, skn, v_ptr, svb, svh, svn, kv_at, M, K, Na, heads, qk_eps,
                    QK_NORM: tl.constexpr, HD: tl.constexpr, BM: tl.constexpr,
                    BN: tl.constexpr, BK: tl.constexpr, PRE_EPI: tl.constexpr,
                    PDL: tl.constexpr):
        """QKV projection. Program (t, m-tile): head t % heads of q, k or v (t // heads), with
        bias and q/k RMSNorm; q -> q (M, heads * HD), k / v -> cache[b, head, kv_at + j] for
        row m = b * Na + j. PRE_EPI: bias and norm weight are loaded before the PDL wait."""
        t = tl.program_id(0)
        offs_m = tl.program_id(1) * BM + tl.arange(0, BM)
        d = tl.arange(0, BN)
        dd = d < HD
        which = t // heads  # 0 q, 1 k, 2 v
        if PRE_EPI:
            bias, norm_w = _qkv_vectors(b_ptr, qn_ptr, kn_ptr, t, which, d, dd, HD)
        _enter(PDL)
        acc = _dot_tile(a_ptr, stride_am, w_ptr, offs_m, t * HD + d, dd, M, K, 0, K, BM, BN, BK)
        if not PRE_EPI:
            bias, norm_w = _qkv_vectors(b_ptr, qn_ptr, kn_ptr, t, which, d, dd, HD)
        acc += bias[None, :]
        hh = t % heads
        b = offs_m // Na
        j = offs_m % Na
        ok = (offs_m[:, None] < M) & dd[None, :]
        if QK_NORM:
            if which < 2:
                acc = _head_rms(tl.where(ok, acc, 0.0), norm_w, qk_eps, HD)
        if which == 0:
            tl.store(q_ptr + offs_m[:, None] * stride_qm + hh * HD + d[None, :],
                     acc.to(q_ptr.dtype.element_ty), mask=ok)
        elif which == 1:
            at = k_ptr + (b * skb + hh * skh + (kv_at + j) * skn)[:, None] + d[None, :]
            tl.store(at, acc.to(k_ptr.dtype.element_ty), mask=ok)
        else:
            at = v_ptr + (b * svb + hh * svh + (kv_at + j) * svn)[:, None] + d[None, :]
            tl.store(at, acc.to(v_ptr.dtype.element_ty), mask=ok)

    @triton.jit
    def _qkv_vectors(b_ptr, qn_ptr, kn_ptr, t, which, d, dd, HD: tl.constexpr):
        """fp32 bias of QKV tile t and the q (which 0) or k (1) RMSNorm weight (v: unused)."""
        bias = _vec(b_ptr + t * HD, d, dd)
        norm_w = tl.where(which == 0, _vec(qn_ptr, d, dd), _vec(kn_ptr, d, dd))
        return bias, norm_w

    @triton.jit
    def _matmul_residual_kernel(a_ptr, stride_am, w_ptr, b_ptr, x_ptr, stride_xm, mod_ptr,
                                stride_modm, modp_ptr, ws_ptr, M, N, K, k_split,
                                G: tl.constexpr, SPLIT: tl.constexpr, ATOMIC: tl.constexpr,
                                BM: tl.constexpr, BN: tl.constexpr, BK: tl.constexpr,
                                PRE_EPI: tl.constexpr, PDL: tl.constexpr):
        """x (M, N) fp32 += [gate *] (a @ W^T + b), a (M, K), W (N, K); split-K over axis 2.
        One split adds into x itself. Several: each stores its gated part (the bias in split
        0's) in ws[split] (SPLIT, M, N), which the next kernel to read x adds in split order
        (:func:`_fold_row`); ATOMIC: each adds its part into x with fp32 atomics instead (the
        order of the adds, so the last bits, vary from run to run). PRE_EPI: bias and gate are
        loaded before the PDL wait."""
        pid_n = tl.program_id(0)
        pid_m = tl.program_id(1)
        pid_s = tl.program_id(2)
        offs_m = pid_m * BM + tl.arange(0, BM)
        offs_n = pid_n * BN + tl.arange(0, BN)
        n_ok = offs_n < N
        if PRE_EPI:
            bias = _vec(b_ptr, offs_n, n_ok)
            gate = _gate_tile(offs_m, offs_n, mod_ptr, stride_modm, modp_ptr, M, N, G, BM, BN)
        _enter(PDL)
        k_lo = pid_s * k_split
        acc = _dot_tile(a_ptr, stride_am, w_ptr, offs_m, offs_n, n_ok, M, K, k_lo,
                        k_lo + k_split, BM, BN, BK)
        if not PRE_EPI:
            bias = _vec(b_ptr, offs_n, n_ok)
            gate = _gate_tile(offs_m, offs_n, mod_ptr, stride_modm, modp_ptr, M, N, G, BM, BN)
        ok = (offs_m[:, None] < M) & n_ok[None, :]
        at = x_ptr + offs_m[:, None] * stride_xm + offs_n[None, :]
        if SPLIT == 1:
            tl.store(at, tl.load(at, mask=ok, other=0.0) + (acc + bias[None, :]) * gate, mask=ok)
        else:
            acc = (acc + (pid_s == 0).to(tl.float32) * bias[None, :]) * gate  # bias once
            if ATOMIC:
                tl.atomic_add(at, acc, mask=ok, sem="relaxed")
            else:
                tl.store(ws_ptr + pid_s * M * N + offs_m[:, None] * N + offs_n[None, :], acc,
                         mask=ok)

    @triton.jit
    def _kv_block(k_ptr, v_ptr, head, skn, k0, Nk, HD: tl.constexpr, BD: tl.constexpr,
                  BKV: tl.constexpr):
        """Keys and values k0:k0 + BKV (BKV, BD) of one head (offset ``head``), zero past Nk."""
        offs_k = k0 + tl.arange(0, BKV)
        d = tl.arange(0, BD)
        kv = (offs_k[:, None] < Nk) & (d[None, :] < HD)
        at = head + offs_k[:, None] * skn + d[None, :]
        return (tl.load(k_ptr + at, mask=kv, other=0.0, cache_modifier=".cg"),
                tl.load(v_ptr + at, mask=kv, other=0.0, cache_modifier=".cg"))

    @triton.jit
    def _softmax_block(q, kt, vt, k0, offs_q, m_i, l_i, acc, km_ptr, skm, b, Nk, n_free,
                       scale, CAUSAL: tl.constexpr, KMASK: tl.constexpr, BKV: tl.constexpr):
        """The online softmax of queries offs_q (q) over keys k0:k0 + BKV (kt, vt) -> (m_i,
        l_i, acc) updated."""
        offs_k = k0 + tl.arange(0, BKV)
        s = tl.dot(q, tl.trans(kt)) * scale  # (BQ, BKV)
        key = offs_k[None, :]
        ok = key < Nk
        if CAUSAL:  # action key n_free + i is read by action queries >= i
            ok = ok & ((key < n_free) | (key - n_free <= offs_q[:, None]))
        if KMASK:
            keep = tl.load(km_ptr + b * skm + offs_k, mask=offs_k < Nk, other=0)
            ok = ok & (keep != 0)[None, :]
        s = tl.where(ok, s, float("-inf"))
        m_new = tl.maximum(m_i, tl.max(s, 1))
        m_use = tl.where(m_new == float("-inf"), 0.0, m_new)  # rows with nothing readable yet
        p = tl.exp(s - m_use[:, None])
        alpha = tl.exp(m_i - m_use)
        l_i = l_i * alpha + tl.sum(p, 1)
        acc = acc * alpha[:, None] + tl.dot(p.to(vt.dtype), vt)
        return m_new, l_i, acc

    @triton.jit
    def _attention_kernel(q_ptr, k_ptr, v_ptr, skb, skh, skn, o_ptr, km_ptr, skm, Nq, Nk,
                          n_free, heads, scale, CAUSAL: tl.constexpr, KMASK: tl.constexpr,
                          HD: tl.constexpr, BQ: tl.constexpr, BD: tl.constexpr,
                          BKV: tl.constexpr, PRE: tl.constexpr, PDL: tl.constexpr):
        """Program (b * heads + hh) * cdiv(Nq, BQ) + j: softmax(q k^T * scale) v of queries
        j * BQ .. j * BQ + BQ - 1 of head hh of batch row b over the row's Nk keys. q and out
        are (B * Nq, heads * HD) row-major; k / v (B, heads, Nk, HD) with strides skb, skh,
        skn. Keys < n_free are always readable; with CAUSAL, key n_free + i is read by queries
        >= i; with KMASK, key i only where km[b, i] != 0. The first PRE key blocks are loaded
        before the PDL wait: the launcher guarantees that they hold only keys no kernel of the
        step writes (the context)."""
        n_qb = tl.cdiv(Nq, BQ)
        bh = tl.program_id(0) // n_qb
        q0 = (tl.program_id(0) % n_qb) * BQ
        b = bh // heads
        hh = bh % heads
        head = b * skb + hh * skh
        if PRE >= 1:
            k_0, v_0 = _kv_block(k_ptr, v_ptr, head, skn, 0, Nk, HD, BD, BKV)
        if PRE >= 2:
            k_1, v_1 = _kv_block(k_ptr, v_ptr, head, skn, BKV, Nk, HD, BD, BKV)
        _enter(PDL)
        A = heads * HD
        offs_q = q0 + tl.arange(0, BQ)
        d = tl.arange(0, BD)
        qk = (offs_q[:, None] < Nq) & (d[None, :] < HD)
        q = tl.load(q_ptr + (b * Nq + offs_q)[:, None] * A + hh * HD + d[None, :], mask=qk,
                    other=0.0, cache_modifier=".cg")
        m_i = tl.full([BQ], float("-inf"), dtype=tl.float32)
        l_i = tl.zeros([BQ], dtype=tl.float32)
        acc = tl.zeros([BQ, BD], dtype=tl.float32)
        if PRE >= 1:
            m_i, l_i, acc = _softmax_block(q, k_0, v_0, 0, offs_q, m_i, l_i, acc, km_ptr, skm,
                                           b, Nk, n_free, scale, CAUSAL, KMASK, BKV)
        if PRE >= 2:
            m_i, l_i, acc = _softmax_block(q, k_1, v_1, BKV, offs_q, m_i, l_i, acc, km_ptr,
                                           skm, b, Nk, n_free, scale, CAUSAL, KMASK, BKV)
        k_end = Nk
        if CAUSAL:  # this block's queries read no action key past its last query
            k_end = tl.minimum(Nk, n_free + q0 + BQ)
        for k0 in range(PRE * BKV, k_end, BKV):
            kt, vt = _kv_block(k_ptr, v_ptr, head, skn, k0, Nk, HD, BD, BKV)
            m_i, l_i, acc = _softmax_block(q, kt, vt, k0, offs_q, m_i, l_i, acc, km_ptr, skm,
                                           b, Nk, n_free, scale, CAUSAL, KMASK, BKV)
        out = acc / tl.where(l_i > 0, l_i, 1.0)[:, None]
        tl.store(o_ptr + (b * Nq + offs_q)[:, None] * A + hh * HD + d[None, :],
                 out.to(o_ptr.dtype.element_ty), mask=qk)


    @triton.jit
    def _io_row(m, j, x_ptr, ws_ptr, emb_ptr, omod_ptr, out_eps, hw_ptr, hb_ptr, ew_ptr, eb_ptr,
                pos_ptr, act_ptr, pre_ptr, dt_ptr, mod_ptr, stride_modm, modp_ptr, n1w_ptr,
                n1b_ptr, n1_eps, h_ptr, N, D, P, DECODE: tl.constexpr, ENCODE: tl.constexpr,
                AFFINE: tl.constexpr, PARTS: tl.constexpr, BD: tl.constexpr, BN: tl.constexpr,
                PDL: tl.constexpr):
        """Token row m (horizon step j) of one stream, whose action vector (N features, fp32)
        is at act_ptr: see :func:`_io_kernel`. Rounds to the weights' dtype where the model's
        own input / output work does (its encoder / head inputs and outputs, the positions)."""
        d = tl.arange(0, BD)
        dd = d < D
        n = tl.arange(0, BN)
        nn = n < N
        wdt = hw_ptr.dtype.element_ty
        # weights (no kernel of the call writes them): in flight before the PDL wait
        if DECODE:
            w_head = tl.load(hw_ptr + n[:, None] * D + d[None, :],
                             mask=nn[:, None] & dd[None, :], other=0.0)  # (BN, BD)
            b_head = _vec(hb_ptr, n, nn)
            o_sh = _vec(omod_ptr, d, dd)
            o_sc = _vec(omod_ptr + D, d, dd)
        if ENCODE:  # the encoder's weight transposed, (N, D): d across the lanes, as the head's
            w_enc = tl.load(ew_ptr + n[:, None] * D + d[None, :],
                            mask=nn[:, None] & dd[None, :], other=0.0)  # (BN, BD)
            b_enc = _vec(eb_ptr, d, dd)
            pos = _vec(pos_ptr + j * D, d, dd)
        _enter(PDL)
        a = tl.load(act_ptr + n, mask=nn, other=0.0)
        if DECODE:  # output norm, adaLN by the time embedding, head, Euler update, prefix
            if PARTS:  # the last layer's FFN down partials
                x = _fold_row(x_ptr, ws_ptr, m, d, dd, D, PARTS)
            else:
                x = tl.load(x_ptr + m * D + d, mask=dd, other=0.0)
            x = x.to(wdt).to(tl.float32)
            e = _vec(emb_ptr + m * D, d, dd)
            xc = tl.where(dd, x - tl.sum(x, 0) / D, 0.0)
            h = xc / tl.sqrt(tl.sum(xc * xc, 0) / D + out_eps)
            sc = (o_sc + e).to(wdt).to(tl.float32)
            sh = (o_sh + e).to(wdt).to(tl.float32)
            h = (h * (1.0 + sc) + sh).to(wdt).to(tl.float32)
            v = (tl.sum(w_head.to(tl.float32) * h[None, :], 1) + b_head).to(wdt)
            a = a + tl.load(dt_ptr) * v.to(tl.float32)
            is_pre = (n * 0 + j) < P  # (BN,): the interpreter takes no scalar & vector mask
            committed = tl.load(pre_ptr + n, mask=nn & is_pre, other=0.0)
            a = tl.where(is_pre, committed, a)
            tl.store(act_ptr + n, a, mask=nn)
        if ENCODE:  # encoder + position -> the fp32 residual row, then layer 0's first LN
            ab = a.to(wdt).to(tl.float32)
            xe = (tl.sum(w_enc.to(tl.float32) * ab[:, None], 0) + b_enc).to(wdt).to(tl.float32)
            xe = (xe + pos).to(wdt).to(tl.float32)
            tl.store(x_ptr + m * D + d, xe, mask=dd)
            xc = tl.where(dd, xe - tl.sum(xe, 0) / D, 0.0)
            g = xc / tl.sqrt(tl.sum(xc * xc, 0) / D + n1_eps)
            if AFFINE:
                g = g * _vec(n1w_ptr, d, dd) + _vec(n1b_ptr, d, dd)
            row = mod_ptr + m * stride_modm
            g = (g * (1.0 + _vec(row + D, d, dd) + _vec(modp_ptr + D, d, dd))
                 + _vec(row, d, dd) + _vec(modp_ptr, d, dd))
            tl.store(h_ptr + m * D + d, g.to(h_ptr.dtype.element_ty), mask=dd)

    @triton.jit
    def _io_kernel(x_ptr, ws_ptr, emb_ptr, omod_ptr, out_eps, hw0, hb0, ew0, eb0, hw1, hb1,
                   ew1, eb1, pos_ptr, act0, act1, pre0, pre1, dt_ptr, mod_ptr, stride_modm,
                   modp_ptr, n1w_ptr, n1b_ptr, n1_eps, h_ptr, B0, N0, N1, Na, P, D,
                   DECODE: tl.constexpr, ENCODE: tl.constexpr, AFFINE: tl.constexpr,
                   PARTS: tl.constexpr, BD: tl.constexpr, BN: tl.constexpr, PDL: tl.constexpr):
        """The work between two Euler steps, one program per action token row m = b * Na + j
        (every op in it is row-local). DECODE: x (M, D) fp32, the last layer's residual stream
        -> output LayerNorm modulated by emb (M, D) + omod (2, D) -> head -> velocity v;
        action += dt * v, then the committed prefix (j < P) re-imposed; the fp32 action
        vectors (B_s, Na, N_s) of the rows' stream are updated in place. ENCODE: the action
        vector -> encoder + position -> x, and x -> layer 0's first LayerNorm (``n1``,
        modulated by columns 0 / 1 of mod (M, 6 D) + modp (6, D)) -> h (M, D), the next
        step's first GEMM input. PARTS > 0 (with DECODE): the last GEMM's split-K partials
        are added into x first (:func:`_fold_row`). Rows b < B0 are stream 0's (weights
        hw0 ...), the rest stream 1's."""
        m = tl.program_id(0)
        b = m // Na
        j = m % Na
        if b < B0:
            _io_row(m, j, x_ptr, ws_ptr, emb_ptr, omod_ptr, out_eps, hw0, hb0, ew0, eb0,
                    pos_ptr, act0 + m * N0, pre0 + m * N0, dt_ptr, mod_ptr, stride_modm,
                    modp_ptr, n1w_ptr, n1b_ptr, n1_eps, h_ptr, N0, D, P, DECODE, ENCODE, AFFINE,
                    PARTS, BD, BN, PDL)
        else:
            r = m - B0 * Na
            _io_row(m, j, x_ptr, ws_ptr, emb_ptr, omod_ptr, out_eps, hw1, hb1, ew1, eb1,
                    pos_ptr, act1 + r * N1, pre1 + r * N1, dt_ptr, mod_ptr, stride_modm,
                    modp_ptr, n1w_ptr, n1b_ptr, n1_eps, h_ptr, N1, D, P, DECODE, ENCODE, AFFINE,
                    PARTS, BD, BN, PDL)


class _Workspace:
    """Buffers of one (rows M, device) shape, kept across calls (fixed addresses for graphs).
    ``ws_floats``: fp32 split-K partials per row (the largest splits x N of the step's
    GEMMs)."""

    def __init__(self, M: int, m, dtype: torch.dtype, dev: torch.device, ws_floats: int):
        A = m.heads * m.head_dim
        self.h = torch.empty(M, m.action_dim, dtype=dtype, device=dev)  # LayerNorm outputs
        self.x = torch.empty(M, m.action_dim, dtype=torch.float32, device=dev)  # integrate's
        self.q = torch.empty(M, A, dtype=dtype, device=dev)
        self.o = torch.empty(M, A, dtype=dtype, device=dev)
        self.f = torch.empty(M, m.action_ffn, dtype=dtype, device=dev)
        self.ws = torch.empty(M * ws_floats, dtype=torch.float32, device=dev)


@dataclass(frozen=True)
class _Launch:
    """One GEMM's launch shape: output tiles along N and M, K splits, K per split, the
    output's width (the fp32 partials of a split GEMM take ``split x cols`` floats a row), and
    the tile's rows and columns."""

    n_tiles: int
    m_tiles: int
    split: int
    k_split: int
    cols: int
    bm: int
    bn: int


class FusedActionStep:
    """``UniWAM.action_step`` on a static-KV cache (``prefill(reserve=Na)``), each action layer
    run as the Triton kernels above. Call it as ``step(cache, actions, act_sigma)``; it returns
    {stream: velocity (B_s, H, dim_s)} like the model's method and writes the same cache slots."""

    def __init__(self, model, blocks: Blocks | None = None, pdl: bool = False,
                 compile_io: bool = False):
        if triton is None:
            raise ImportError("FusedActionStep needs the `triton` package (pip install triton)")
        if model.arch != "mixed":
            raise ValueError(f"FusedActionStep supports arch 'mixed' only; got {model.arch!r}")
        # the kernels index weights as dense row-major (N, K) and vectors as dense
        bad = [n for n, p in model.layers.named_parameters() if ".action." in f".{n}"
               and not p.is_contiguous()]
        if bad:
            raise ValueError(f"FusedActionStep needs contiguous action-expert weights; "
                             f"not contiguous: {bad[:4]}")
        self.model = model
        self.blocks = blocks or Blocks()
        self.m = model.cfg.model
        self.pdl = bool(pdl)
        # programmatic dependent launch (sm90+): each kernel launches while the one before drains
        self._launch = {"PDL": self.pdl, **({"launch_pdl": True} if self.pdl else {})}
        self._gemm = {**self._launch, "PRE_EPI": bool(self.blocks.pre_epi)}
        self._ws: dict = {}
        self._plans: dict = {}
        # the step's input (action encoders, time MLP and modulation) and output (norm, heads)
        # work is some 40 small eager kernels; compiled, inductor fuses them into a few
        self._time = self._step_time
        self._inputs, self._outputs = self._step_inputs, self._step_outputs
        if compile_io:
            opts = {"triton.enable_pdl": True} if self.pdl else None
            self._time = torch.compile(self._step_time, dynamic=False, options=opts)
            self._inputs = torch.compile(self._step_inputs, dynamic=False, options=opts)
            self._outputs = torch.compile(self._step_outputs, dynamic=False, options=opts)

    def _step_time(self, act_sigma, counts):
        """act_sigma (R, H) -> emb_a (R, Na, D) time embedding, mod (R x Na, 6 D) adaLN bases
        (columns c * D + channel). Arch "mixed": one time MLP for every row, whatever its
        stream, so R may hold several steps' rows."""
        model = self.model
        emb_a, mod_a = model._action_time(model._tok_sigma(act_sigma), counts)  # (R, Na, 6, D)
        R, Na, D = emb_a.shape
        return emb_a, mod_a.reshape(R * Na, 6 * D).contiguous()

    def time_terms(self, sigmas: torch.Tensor, counts) -> list[tuple]:
        """Every Euler step's time terms in one pass over the time MLP's weights (not one a
        step): sigmas (S, B, H), step s's action sigma -> S pairs (emb_a, mod), each what
        ``__call__(..., time=)`` takes for that step."""
        S, B = sigmas.shape[:2]
        emb, mod = self._time(sigmas.reshape(S * B, -1), counts)
        emb = emb.view(S, B, *emb.shape[1:])
        mod = mod.view(S, -1, mod.shape[-1])
        return [(emb[i], mod[i]) for i in range(S)]

    def _step_inputs(self, actions, counts, ctx_mask, cross: bool):
        """-> x (M, D) fp32 residual stream and kmask (B, Lc) int8 cross-attention key mask
        (None without cross-attention), M = B x Na action token rows."""
        xa = self.model._encode_actions(actions, counts, linear=narrow_linear)  # (B, Na, D)
        B, Na, D = xa.shape
        x = xa.reshape(B * Na, D).to(torch.float32, copy=True)
        return x, _key_mask(ctx_mask, B, cross)

    def _step_outputs(self, x, emb_a, counts):
        """x (M, D) fp32 after the last layer -> {stream: velocity (B_s, H, dim_s)}."""
        B, Na, D = emb_a.shape
        return self.model._decode_actions(x.view(B, Na, D).to(emb_a.dtype), emb_a, counts,
                                          linear=narrow_linear)

    # --- launch shapes ----------------------------------------------------------------------
    def _shape(self, M: int, N: int, K: int, bn: int, split_k: bool,
               bm: int = 0) -> _Launch:
        """Tiles of (M, N) of ``bm`` (0: Blocks.bm; at most pow2(M)) x ``bn``; ``split_k``: and
        K splits until tiles x splits reaches at most ``target_ctas``."""
        bl = self.blocks
        bm = min(bm or bl.bm, _pow2(M))
        tiles = triton.cdiv(N, bn) * triton.cdiv(M, bm)
        split = max(1, min(bl.target_ctas // tiles, triton.cdiv(K, bl.bk))) if split_k else 1
        k_split = triton.cdiv(triton.cdiv(K, split), bl.bk) * bl.bk
        return _Launch(triton.cdiv(N, bn), triton.cdiv(M, bm), triton.cdiv(K, k_split), k_split,
                       N, bm, bn)

    def _plan(self, M: int) -> dict[str, _Launch]:
        """Launch shape of each GEMM of a layer at M token rows: the three whose epilogue adds
        into the residual stream split K (their 1,024 outputs alone give too few tiles)."""
        if M not in self._plans:
            m, bl = self.m, self.blocks
            A, D, F = m.heads * m.head_dim, m.action_dim, m.action_ffn
            self._plans[M] = {
                # one program per head of q, k and v: tiles of pow2(head_dim) columns each
                "qkv": self._shape(M, 3 * m.heads * _pow2(m.head_dim), D, _pow2(m.head_dim),
                                   False, bl.qkv_bm),
                "cq": self._shape(M, A, D, bl.wide_bn or bl.bn, False),
                "up": self._shape(M, F, D, bl.wide_bn or bl.bn, False),
                "o": self._shape(M, D, A, bl.bn, True),
                "co": self._shape(M, D, A, bl.bn, True),
                "down": self._shape(M, D, F, bl.bn, True),
            }
        return self._plans[M]

    def _workspace(self, M: int, dtype: torch.dtype, dev: torch.device) -> _Workspace:
        key = (M, dtype, str(dev))
        if key not in self._ws:
            split = [s for s in self._plan(M).values() if s.split > 1]
            floats = max([s.split * s.cols for s in split], default=1)
            self._ws[key] = _Workspace(M, self.m, dtype, dev, floats)
        return self._ws[key]

    # --- kernels ------------------------------------------------------------------------------
    def _parts(self, x, shape: _Launch | None) -> int:
        """How many split-K partials a kernel that reads x must add in first: those of the
        residual GEMM ``shape`` run since x was last read (None: none), unless it added into
        x itself (one split, or ``Blocks.atomic``)."""
        if shape is None or shape.split == 1 or self.blocks.atomic:
            return 0
        if not x.is_contiguous():
            raise ValueError(f"adding split-K partials needs a dense residual, got strides "
                             f"{x.stride()}")
        return shape.split

    def _ln(self, x, mod, modp, ln, out, sh, sc, ws: _Workspace, after: _Launch | None):
        """out = LayerNorm ``ln``(x) [modulated by columns sh, sc of mod + modp]; ``after``:
        the residual GEMM run since x was last read (None: none), whose split-K partials (in
        the workspace ``ws``) are added into x first."""
        M, K = x.shape
        w = getattr(ln, "weight", None)
        _ln_mod_kernel[(M,)](
            x, x.stride(0), ws.ws, mod, mod.stride(0), modp,
            x if w is None else w, x if w is None else ln.bias, out, out.stride(0), K, ln.eps,
            SH=sh, SC=sc, AFFINE=w is not None, PARTS=self._parts(x, after), BK=_pow2(K),
            PRE=bool(self.blocks.ln_pre),
            num_warps=self.blocks.ln_warps, **self._launch)

    def _attn_args(self, k, v, km, Nq: int, Nk: int) -> dict:
        """The attention arguments a kernel takes (k / v: (B, heads, Nk, hd) with equal
        strides, km: (B, Nk) key mask or None)."""
        if k.stride() != v.stride():
            raise ValueError(f"K and V caches need equal strides, got {k.stride()} and "
                             f"{v.stride()}")
        return {"k_ptr": k, "v_ptr": v, "skb": k.stride(0), "skh": k.stride(1),
                "skn": k.stride(2), "km_ptr": k if km is None else km,
                "skm": 0 if km is None else km.stride(0), "Nq": Nq, "Nk": Nk,
                "heads": self.m.heads, "scale": 1.0 / math.sqrt(self.m.head_dim),
                "KMASK": km is not None, "HD": self.m.head_dim,
                "BQ": min(self.blocks.attn_bq or _pow2(Nq), _pow2(Nq)),
                "BD": _pow2(self.m.head_dim), "BKV": min(self.blocks.bkv, _pow2(Nk))}

    def _matmul(self, a, lin, out, gelu, shape: _Launch):
        """out = [GELU](lin(a))."""
        M, K = a.shape
        bl = self.blocks
        _matmul_kernel[(shape.n_tiles, shape.m_tiles)](
            a, a.stride(0), lin.weight, lin.bias, out, out.stride(0), M, lin.weight.shape[0], K,
            GELU=gelu, BM=shape.bm, BN=shape.bn, BK=bl.bk, num_warps=bl.num_warps,
            num_stages=bl.num_stages, **self._gemm)

    def _residual(self, a, lin, x, mod, modp, ws, gate, shape: _Launch):
        """x += [gate column ``gate`` of mod + modp] * lin(a); ``gate`` -1: no gate."""
        M, K = a.shape
        N = lin.weight.shape[0]
        bl, s = self.blocks, shape
        _matmul_residual_kernel[(s.n_tiles, s.m_tiles, s.split)](
            a, a.stride(0), lin.weight, lin.bias, x, x.stride(0), mod, mod.stride(0), modp,
            ws.ws, M, N, K, s.k_split, G=gate, SPLIT=s.split, ATOMIC=bool(bl.atomic),
            BM=s.bm, BN=s.bn, BK=bl.bk, num_warps=bl.num_warps,
            num_stages=bl.num_stages, **self._gemm)

    def _qkv(self, ex, a, ws, kc, vc, n_ctx, Na, shape: _Launch):
        """q -> ws.q, k / v -> the cache's action slots."""
        m, bl = self.m, self.blocks
        M, K = a.shape
        qn = ex.q_norm.weight if m.qk_norm else a  # unused without qk_norm
        kn = ex.k_norm.weight if m.qk_norm else a
        _qkv_kernel[(shape.n_tiles, shape.m_tiles)](
            a, a.stride(0), ex.qkv.weight, ex.qkv.bias, qn, kn, ws.q, ws.q.stride(0), kc,
            kc.stride(0), kc.stride(1), kc.stride(2), vc, vc.stride(0), vc.stride(1),
            vc.stride(2), n_ctx, M, K, Na, m.heads, ex.q_norm.eps if m.qk_norm else 0.0,
            QK_NORM=m.qk_norm, HD=m.head_dim, BM=shape.bm, BN=shape.bn, BK=bl.bk,
            num_warps=bl.num_warps, num_stages=bl.num_stages, **self._gemm)

    def _attention(self, q, out, B: int, attn: dict, n_free: int, causal: bool,
                   n_stable: int):
        """out = attention of q (B * Nq, heads * hd) over ``attn``'s keys (:meth:`_attn_args`);
        keys < ``n_stable`` are written by no kernel of the step (the context), so key blocks
        wholly inside them may be loaded before the PDL wait."""
        Nk, bkv = attn["Nk"], attn["BKV"]
        stable = triton.cdiv(Nk, bkv) if n_stable >= Nk else n_stable // bkv
        _attention_kernel[(B * self.m.heads * triton.cdiv(attn["Nq"], attn["BQ"]),)](
            q_ptr=q, o_ptr=out, n_free=n_free, CAUSAL=causal,
            PRE=min(self.blocks.kv_preload, stable), num_warps=self.blocks.attn_warps,
            num_stages=self.blocks.attn_stages, **attn, **self._launch)

    # --- the step ------------------------------------------------------------------------------
    def _check_cache(self, cache, Na: int) -> None:
        if cache.n_ctx is None:
            raise ValueError("FusedActionStep needs a static-KV cache: prefill(..., reserve=Na)")
        if cache.k[0].shape[2] != cache.n_ctx + Na:
            raise ValueError(f"static KV cache has {cache.k[0].shape[2] - cache.n_ctx} action "
                             f"slots, this step has {Na} action tokens")
        caches = [*cache.k, *cache.v, *(t for t in cache.ck + cache.cv if t is not None)]
        if any(t.stride(-1) != 1 for t in caches):  # the kernels step the head dim by 1
            raise ValueError("FusedActionStep needs KV caches with a unit stride in the head dim")

    def _layers(self, cache, x, mod, kmask, ws, B: int, Na: int, wait_layer=None,
                first_ln: bool = True) -> None:
        """Every action layer on the fp32 residual stream x (M, D), in place. ``first_ln``
        False: ws.h already holds layer 0's first LayerNorm (``integrate``'s I/O kernel)."""
        plan, n_ctx = self._plan(x.shape[0]), cache.n_ctx
        last = None  # the residual GEMM whose split-K partials x still lacks
        for i, layer in enumerate(self.model.layers):
            if wait_layer is not None and i:
                wait_layer(i)
            ex, p = layer.action, layer.action.modulation  # p: the layer's own (6, D)
            kc, vc = cache.k[i], cache.v[i]
            if i or first_ln:
                self._ln(x, mod, p, ex.norm1, ws.h, 0, 1, ws, last)
            self._qkv(ex, ws.h, ws, kc, vc, n_ctx, Na, plan["qkv"])
            self._attention(ws.q, ws.o, B, self._attn_args(kc, vc, None, Na, n_ctx + Na), n_ctx,
                            self.m.causal_actions, n_ctx)
            self._residual(ws.o, ex.o, x, mod, p, ws, 2, plan["o"])
            if ex.cross:
                self._ln(x, mod, p, ex.norm_x, ws.h, -1, -1, ws, plan["o"])
                ck, cv = cache.ck[i], cache.cv[i]
                self._matmul(ws.h, ex.cq, ws.q, False, plan["cq"])
                self._attention(ws.q, ws.o, B, self._attn_args(ck, cv, kmask, Na, ck.shape[2]),
                                0, False, ck.shape[2])
                self._residual(ws.o, ex.co, x, mod, p, ws, -1, plan["co"])
            self._ln(x, mod, p, ex.norm2, ws.h, 3, 4, ws, plan["co" if ex.cross else "o"])
            self._matmul(ws.h, ex.ffn[0], ws.f, True, plan["up"])
            self._residual(ws.f, ex.ffn[2], x, mod, p, ws, 5, plan["down"])
            last = plan["down"]

    @torch.no_grad()
    def __call__(self, cache, actions: dict[str, torch.Tensor], act_sigma: torch.Tensor,
                 wait_layer=None, time: tuple | None = None):
        """``wait_layer(i)``, if given, is called before the step reads layer i's self-attention
        K/V, so it can wait for a prefill still running on another stream; ``wait_layer(0)``
        comes before anything else of the cache is read, and must also make ready the context
        mask and every layer's cross-attention K/V (the packed context GEMM, before the
        prefill's layers, makes them all at once). ``time``: this step's entry of
        :meth:`time_terms` (made from ``act_sigma``), else they are made here."""
        if cache.n_ctx is None:
            raise ValueError("FusedActionStep needs a static-KV cache: prefill(..., reserve=Na)")
        counts = cache.counts
        # the time terms read no cache: ahead of the wait, they overlap a prefill still running
        emb_a, mod = time if time is not None else self._time(act_sigma, counts)
        if wait_layer is not None:
            wait_layer(0)
        x, kmask = self._inputs(actions, counts, cache.ctx_mask, cache.ck[0] is not None)
        B, Na, D = emb_a.shape
        if B * Na != x.shape[0] or mod.shape != (x.shape[0], 6 * D):
            raise ValueError(f"time terms for {B} x {Na} token rows, this step has "
                             f"{x.shape[0]}")
        self._check_cache(cache, Na)
        ws = self._workspace(B * Na, emb_a.dtype, x.device)
        self._layers(cache, x, mod, kmask, ws, B, Na, wait_layer)
        parts = self._parts(x, self._plan(x.shape[0])["down"])
        for part in ws.ws[:parts * x.numel()].view(-1, *x.shape):  # the last FFN's, in order
            x += part
        return self._outputs(x, emb_a, counts)

    # --- the sampler's loop ------------------------------------------------------------------
    def _io(self, x, ws, sets: list, B0: int, Na: int, dt, emb, mod, P: int) -> None:
        """One launch of ``_io_kernel``: DECODE where ``emb`` (the step just run's time
        embedding) is given, ENCODE where ``mod`` (the next step's modulation) is. ``sets``:
        per stream in pack order, (head weight, head bias, encoder weight transposed (N, D),
        encoder bias, fp32 actions, fp32 prefix); B0 the first stream's rows, Na the tokens a
        row."""
        model = self.model
        if len(sets) == 1:  # rows b >= B0 do not exist: the second set is never read
            sets = sets * 2
        n1 = model.layers[0].action.norm1
        w1 = getattr(n1, "weight", None)
        M, D = x.shape
        anchor = x if mod is None else mod
        # DECODE follows the last layer's FFN down GEMM: its split-K partials are added first
        parts = self._parts(x, self._plan(M)["down"]) if emb is not None else 0
        _io_kernel[(M,)](
            x, ws.ws, x if emb is None else emb, model.action_out_mod, model.action_out_norm.eps,
            *sets[0][:4], *sets[1][:4], model.action_pos, sets[0][4], sets[1][4], sets[0][5],
            sets[1][5], dt, anchor, anchor.stride(0), model.layers[0].action.modulation,
            x if w1 is None else w1, x if w1 is None else n1.bias, n1.eps, ws.h, B0,
            sets[0][0].shape[0], sets[1][0].shape[0], Na, P, D,
            DECODE=emb is not None, ENCODE=mod is not None, AFFINE=w1 is not None,
            PARTS=parts, BD=_pow2(D), BN=_pow2(max(t[0].shape[0] for t in sets)),
            num_warps=self.blocks.io_warps, **self._launch)

    @torch.no_grad()
    def integrate(self, cache, x: dict[str, torch.Tensor], sigma: torch.Tensor,
                  dt: torch.Tensor, prefix: dict[str, torch.Tensor] | None = None, P: int = 0,
                  wait_layer=None) -> dict[str, torch.Tensor]:
        """The sampler's whole Euler loop: every step's layers as the kernels above, and the
        work between steps (output norm, heads, ``x += dt * v``, the prefix, the encoders, the
        next step's first LayerNorm) as one kernel, not ~11 (``Blocks.io_kernel``).

        x {stream: (B_s, H, dim_s) fp32, contiguous}: the noise with the prefix imposed,
        integrated in place and returned; sigma (S, B, H) each step's action sigma; dt (S,)
        fp32, sigma_{i+1} - sigma_i; prefix {stream: (B_s, H, dim_s)} committed actions, of
        which the first P are re-imposed after every step. ``wait_layer`` as in
        :meth:`__call__`, for the first step."""
        model, counts = self.model, cache.counts
        streams = [s for s in pack_order() if counts.get(s, 0)]
        if sorted(streams) != sorted(x):
            raise ValueError(f"actions for streams {sorted(x)}, the cache has rows of "
                             f"{sorted(streams)}")
        for s in streams:
            t = x[s]
            want = (counts[s], sigma.shape[2], model.action_enc[s].weight.shape[1])
            if tuple(t.shape) != want or t.dtype != torch.float32 or not t.is_contiguous():
                raise ValueError(f"x[{s!r}] must be contiguous fp32 of shape {want}, got "
                                 f"{t.dtype} {tuple(t.shape)} (contiguous: {t.is_contiguous()})")
        if P and (prefix is None or any(prefix[s].shape != x[s].shape for s in streams)):
            raise ValueError(f"prefix length {P} needs prefix actions shaped like x")
        if dt.shape != (sigma.shape[0],) or dt.dtype != torch.float32:
            raise ValueError(f"dt must be fp32 of shape ({sigma.shape[0]},), got {dt.dtype} "
                             f"{tuple(dt.shape)}")
        terms = self.time_terms(sigma, counts)  # read no cache: before the wait
        B, Na, D = terms[0][0].shape
        self._check_cache(cache, Na)
        # the encoders' weights transposed once a call (a copy kernel each, ahead of the wait):
        # the kernel then reads them along d, as the heads', instead of 26 / 9-wide rows
        sets = [(model.action_head[s].weight, model.action_head[s].bias,
                 model.action_enc[s].weight.t().contiguous(), model.action_enc[s].bias, x[s],
                 prefix[s].to(torch.float32).contiguous() if P else x[s]) for s in streams]
        B0 = counts[streams[0]]
        ws = self._workspace(B * Na, terms[0][0].dtype, dt.device)
        self._io(ws.x, ws, sets, B0, Na, dt, None, terms[0][1], P)
        if wait_layer is not None:
            wait_layer(0)
        kmask = _key_mask(cache.ctx_mask, B, cache.ck[0] is not None)
        S = len(terms)
        for i, (emb, mod) in enumerate(terms):
            self._layers(cache, ws.x, mod, kmask, ws, B, Na, wait_layer if i == 0 else None,
                         first_ln=False)
            self._io(ws.x, ws, sets, B0, Na, dt[i:], emb, terms[i + 1][1] if i + 1 < S else None,
                     P)
        return x
