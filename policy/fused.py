"""The action expert's Euler step as hand-written Triton kernels (``FusedActionStep``; the
sampler's ``fused+cudagraph`` mode).

Why: at M = rows x H = 64 tokens the step is latency-bound, not bandwidth-bound. inductor, cuBLAS
and cuDNN run about 23 kernels per action layer (2.70 ms a step for the paper preset on an H200,
against 0.34 ms to read its weights once). Here one action layer is 11 kernels (7 without
text/state cross-attention), and the step takes 1.78-2.02 ms on the same card
(``benchmarks/results/fused_H200.json``):

1. LayerNorm + adaLN modulation of the fp32 residual stream, one program per token;
2. QKV GEMM with bias and per-head q/k RMSNorm in its epilogue, which writes q to a buffer and
   k/v straight into the static KV cache's action slots;
3. attention of the action tokens over [context | action slots], causal over the actions;
4. output GEMM (split-K) whose epilogue adds the gated result into the residual stream;
5.-8. the same four for the text/state cross-attention (affine LayerNorm, no gate);
9. LayerNorm + modulation; 10. FFN up GEMM -> GELU (tanh); 11. FFN down GEMM (split-K) -> gated
   residual.

Split-K is deterministic by default: every split stores its fp32 partial tile, and the split
that arrives last at the tile's counter sums the partials in split order and runs the epilogue
(then resets the counter, so CUDA-graph replays start from zero). ``Blocks(atomic=1)`` instead
adds each split into the residual with fp32 atomics: 12 % faster a step, but the order of the
adds, and so the last bits, change from run to run.

Tried and removed, each slower on the GPU (``benchmarks/results/fused_H100.json``,
``fused_overlap_2026-12-22.json``; the code is in the history at 1aa1bd8, 38846bc and
5e5b64b): split-K in the QKV and up-projection GEMMs too (2.36 against 2.06 ms a step, H100);
each head's attention in the tail of the GEMM that makes its q (2.50 ms); L2 prefetches of the
next GEMM's weights (2.13 / 2.52 ms), or of each kernel's own operands, before the PDL wait (1.83
against 1.65 ms, H200); the cross-attention's projections folded into the context keys / values,
as one kernel for the sublayer (2.02-2.52 against 1.80 ms, H100: 1.5M fp32 atomic adds a layer)
or as two (2.00-2.05 ms: the folded output GEMM is slower than the one it replaces).

A first version fused each LayerNorm into the next GEMM's prologue (8 kernels a layer). It was
slower (3.3 ms a step): every GEMM program re-read the fp32 rows and both modulation rows of
all 64 tokens, three times the bytes of its weight slice.

Numerics: the residual stream stays fp32 through the step; the eager model rounds it to the
weights' dtype after every op. GEMM and attention inputs are in the weights' dtype with fp32
accumulation. Only arch "mixed" (UniWAM itself) is supported.

Tests run these kernels on CPU through Triton's interpreter (``TRITON_INTERPRET=1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

try:
    import triton
    import triton.language as tl
except ImportError:  # the sampler's other modes need no Triton
    triton = None

__all__ = ["Blocks", "FusedActionStep"]


@dataclass(frozen=True)
class Blocks:
    """Tile sizes and launch shapes (tuned with ``benchmarks/fused_step.py``).

    ``target_ctas``: split-K GEMMs are split until tiles x splits reaches about this many
    programs (an H100/H200 has 132 SMs)."""

    bm: int = 64
    bk: int = 128
    bn: int = 32
    bkv: int = 64
    target_ctas: int = 128
    num_warps: int = 4
    num_stages: int = 4
    atomic: int = 0  # 1: split-K sums by fp32 atomics (faster, not bitwise repeatable)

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
        for name in ("bm", "bk", "bn", "bkv"):
            v = getattr(self, name)
            if v < 16 or v & (v - 1):
                raise ValueError(f"Blocks.{name} must be a power of two >= 16, got {v}")
        if self.atomic not in (0, 1):
            raise ValueError(f"Blocks.atomic must be one of (0, 1), got {self.atomic}")
        if self.target_ctas < 1 or self.num_warps < 1 or self.num_stages < 1:
            raise ValueError(f"Blocks counts must be >= 1, got {self}")


def _pow2(n: int, lo: int = 16) -> int:
    return max(lo, 1 << (int(n) - 1).bit_length())


if triton is not None:

    @triton.jit
    def _enter(PDL: tl.constexpr):
        """Every kernel's start: with programmatic dependent launch, wait for the kernel before
        this one to finish (its writes visible), then let the next one launch."""
        if PDL:
            tl.extra.cuda.gdc_wait()
            tl.extra.cuda.gdc_launch_dependents()

    @triton.jit
    def _split_sum(acc, ws_ptr, lock_ptr, tile, pid_s, offs_m, offs_n, n_ok, M, N,
                   SPLIT: tl.constexpr):
        """Deterministic split-K: store this split's fp32 partial of the (M, N) product in
        ws[pid_s] (columns offs_n where n_ok); the split that arrives last at ``tile``'s counter
        gets the sum of all partials in split order (others: zeros) and resets the counter for
        the next replay. -> (sum, is_last)."""
        ok = (offs_m[:, None] < M) & n_ok[None, :]
        part = ws_ptr + offs_m[:, None] * N + offs_n[None, :]
        tl.store(part + pid_s * M * N, acc, mask=ok)
        tl.debug_barrier()  # every thread's partial is written before the release below
        last = tl.atomic_add(lock_ptr + tile, 1, sem="acq_rel") == SPLIT - 1
        tot = tl.zeros_like(acc)
        if last:
            for s in tl.static_range(SPLIT):  # split order: deterministic sums
                tot += tl.load(part + s * M * N, mask=ok, other=0.0, cache_modifier=".cg")
            tl.atomic_xchg(lock_ptr + tile, 0)
        return tot, last

    @triton.jit
    def _ln_mod_kernel(x_ptr, stride_xm, mod_ptr, stride_modm, modp_ptr, lnw_ptr, lnb_ptr,
                       out_ptr, stride_om, K, eps, SH: tl.constexpr, SC: tl.constexpr,
                       AFFINE: tl.constexpr, BK: tl.constexpr, PDL: tl.constexpr):
        """Row m: out = LayerNorm(x)[* w + b][* (1 + scale) + shift], in out's dtype; the adaLN
        shift / scale are the token's time modulation (M, 6, K) plus the layer's own (6, K)."""
        _enter(PDL)
        m = tl.program_id(0)
        k = tl.arange(0, BK)
        kk = k < K
        x = tl.load(x_ptr + m * stride_xm + k, mask=kk, other=0.0)
        mean = tl.sum(x, 0) / K
        xc = tl.where(kk, x - mean, 0.0)
        h = xc / tl.sqrt(tl.sum(xc * xc, 0) / K + eps)
        if AFFINE:
            h = (h * tl.load(lnw_ptr + k, mask=kk, other=0.0).to(tl.float32)
                 + tl.load(lnb_ptr + k, mask=kk, other=0.0).to(tl.float32))
        if SH >= 0:
            row = mod_ptr + m * stride_modm + k
            sh = (tl.load(row + SH * K, mask=kk, other=0.0).to(tl.float32)
                  + tl.load(modp_ptr + SH * K + k, mask=kk, other=0.0).to(tl.float32))
            sc = (tl.load(row + SC * K, mask=kk, other=0.0).to(tl.float32)
                  + tl.load(modp_ptr + SC * K + k, mask=kk, other=0.0).to(tl.float32))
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
    def _matmul_kernel(a_ptr, stride_am, w_ptr, b_ptr, out_ptr, stride_om, M, N, K,
                       GELU: tl.constexpr, BM: tl.constexpr, BN: tl.constexpr,
                       BK: tl.constexpr, PDL: tl.constexpr):
        """out (M, N) = [GELU](a @ W^T + b), W (N, K); program (n-tile, m-tile)."""
        _enter(PDL)
        offs_n = tl.program_id(0) * BN + tl.arange(0, BN)
        offs_m = tl.program_id(1) * BM + tl.arange(0, BM)
        n_ok = offs_n < N
        acc = _dot_tile(a_ptr, stride_am, w_ptr, offs_m, offs_n, n_ok, M, K, 0, K, BM, BN, BK)
        acc += tl.load(b_ptr + offs_n, mask=n_ok, other=0.0).to(tl.float32)[None, :]
        if GELU:  # tanh approximation, written with exp (portable to the interpreter)
            u = 0.7978845608028654 * (acc + 0.044715 * acc * acc * acc)
            acc = 0.5 * acc * (2.0 - 2.0 / (tl.exp(2.0 * u) + 1.0))
        tl.store(out_ptr + offs_m[:, None] * stride_om + offs_n[None, :],
                 acc.to(out_ptr.dtype.element_ty), mask=(offs_m[:, None] < M) & n_ok[None, :])

    @triton.jit
    def _qkv_kernel(a_ptr, stride_am, w_ptr, b_ptr, qn_ptr, kn_ptr, q_ptr, stride_qm, k_ptr,
                    skb, skh, skn, v_ptr, svb, svh, svn, kv_at, M, K, Na, heads, qk_eps,
                    QK_NORM: tl.constexpr, HD: tl.constexpr, BM: tl.constexpr,
                    BN: tl.constexpr, BK: tl.constexpr, PDL: tl.constexpr):
        """QKV projection. Program (t, m-tile): head t % heads of q, k or v (t // heads), with
        bias and q/k RMSNorm; q -> q (M, heads * HD), k / v -> cache[b, head, kv_at + j] for
        row m = b * Na + j."""
        _enter(PDL)
        t = tl.program_id(0)
        offs_m = tl.program_id(1) * BM + tl.arange(0, BM)
        d = tl.arange(0, BN)
        dd = d < HD
        acc = _dot_tile(a_ptr, stride_am, w_ptr, offs_m, t * HD + d, dd, M, K, 0, K, BM, BN, BK)
        _qkv_epilogue(acc, b_ptr, qn_ptr, kn_ptr, q_ptr, stride_qm, k_ptr, skb, skh, skn, v_ptr,
                      svb, svh, svn, kv_at, M, Na, heads, qk_eps, t, offs_m, d, QK_NORM, HD)

    @triton.jit
    def _qkv_epilogue(acc, b_ptr, qn_ptr, kn_ptr, q_ptr, stride_qm, k_ptr, skb, skh, skn,
                      v_ptr, svb, svh, svn, kv_at, M, Na, heads, qk_eps, t, offs_m, d,
                      QK_NORM: tl.constexpr, HD: tl.constexpr):
        dd = d < HD
        acc += tl.load(b_ptr + t * HD + d, mask=dd, other=0.0).to(tl.float32)[None, :]
        which = t // heads  # 0 q, 1 k, 2 v
        hh = t % heads
        b = offs_m // Na
        j = offs_m % Na
        ok = (offs_m[:, None] < M) & dd[None, :]
        if QK_NORM:
            if which < 2:
                acc = tl.where(ok, acc, 0.0)
                acc = acc / tl.sqrt(tl.sum(acc * acc, 1) / HD + qk_eps)[:, None]
                if which == 0:
                    acc = acc * tl.load(qn_ptr + d, mask=dd, other=0.0).to(tl.float32)[None, :]
                else:
                    acc = acc * tl.load(kn_ptr + d, mask=dd, other=0.0).to(tl.float32)[None, :]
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
    def _gated(acc, bias_w, offs_m, offs_n, b_ptr, mod_ptr, stride_modm, modp_ptr, M, N,
               G: tl.constexpr):
        """[gate *] (acc + bias_w * b): the gate is column block G of the token's modulation
        (M, 6, N) plus the layer's own (6, N); G < 0: no gate."""
        acc += bias_w * tl.load(b_ptr + offs_n, mask=offs_n < N, other=0.0).to(tl.float32)[None, :]
        if G >= 0:
            ok = (offs_m[:, None] < M) & (offs_n[None, :] < N)
            g = (tl.load(mod_ptr + offs_m[:, None] * stride_modm + G * N + offs_n[None, :],
                         mask=ok, other=0.0).to(tl.float32)
                 + tl.load(modp_ptr + G * N + offs_n, mask=offs_n < N,
                           other=0.0).to(tl.float32)[None, :])
            acc = acc * g
        return acc

    @triton.jit
    def _residual_epilogue(acc, offs_m, offs_n, b_ptr, x_ptr, stride_xm, mod_ptr, stride_modm,
                           modp_ptr, M, N, G: tl.constexpr):
        """x += [gate *] (acc + b), x fp32."""
        ok = (offs_m[:, None] < M) & (offs_n[None, :] < N)
        acc = _gated(acc, 1.0, offs_m, offs_n, b_ptr, mod_ptr, stride_modm, modp_ptr, M, N, G)
        at = x_ptr + offs_m[:, None] * stride_xm + offs_n[None, :]
        tl.store(at, tl.load(at, mask=ok, other=0.0) + acc, mask=ok)

    @triton.jit
    def _matmul_residual_kernel(a_ptr, stride_am, w_ptr, b_ptr, x_ptr, stride_xm, mod_ptr,
                                stride_modm, modp_ptr, ws_ptr, lock_ptr, M, N, K, k_split,
                                G: tl.constexpr, SPLIT: tl.constexpr, ATOMIC: tl.constexpr,
                                BM: tl.constexpr, BN: tl.constexpr, BK: tl.constexpr,
                                PDL: tl.constexpr):
        """x (M, N) fp32 += [gate *] (a @ W^T + b), a (M, K), W (N, K); split-K over axis 2.
        ATOMIC: each split adds its gated part into x with fp32 atomics (no partials, no
        reduction, but the order of the adds, so the last bits, vary from run to run)."""
        _enter(PDL)
        pid_n = tl.program_id(0)
        pid_m = tl.program_id(1)
        pid_s = tl.program_id(2)
        offs_m = pid_m * BM + tl.arange(0, BM)
        offs_n = pid_n * BN + tl.arange(0, BN)
        k_lo = pid_s * k_split
        acc = _dot_tile(a_ptr, stride_am, w_ptr, offs_m, offs_n, offs_n < N, M, K, k_lo,
                        k_lo + k_split, BM, BN, BK)
        if SPLIT == 1:
            _residual_epilogue(acc, offs_m, offs_n, b_ptr, x_ptr, stride_xm, mod_ptr,
                               stride_modm, modp_ptr, M, N, G)
        elif ATOMIC:  # the bias once, by split 0
            ok = (offs_m[:, None] < M) & (offs_n[None, :] < N)
            acc = _gated(acc, (pid_s == 0).to(tl.float32), offs_m, offs_n, b_ptr, mod_ptr,
                         stride_modm, modp_ptr, M, N, G)
            tl.atomic_add(x_ptr + offs_m[:, None] * stride_xm + offs_n[None, :], acc, mask=ok,
                          sem="relaxed")
        else:
            tot, last = _split_sum(acc, ws_ptr, lock_ptr, pid_m * tl.num_programs(0) + pid_n,
                                   pid_s, offs_m, offs_n, offs_n < N, M, N, SPLIT)
            if last:
                _residual_epilogue(tot, offs_m, offs_n, b_ptr, x_ptr, stride_xm, mod_ptr,
                                   stride_modm, modp_ptr, M, N, G)

    @triton.jit
    def _attend(q_ptr, k_ptr, v_ptr, skb, skh, skn, o_ptr, km_ptr, skm, b, hh, Nq, Nk, n_free,
                heads, scale, CAUSAL: tl.constexpr, KMASK: tl.constexpr, HD: tl.constexpr,
                BQ: tl.constexpr, BD: tl.constexpr, BKV: tl.constexpr):
        """Head hh of batch row b: softmax(q k^T * scale) v over the row's Nk keys. q and out are
        (B * Nq, heads * HD) row-major; k / v (B, heads, Nk, HD) with strides skb, skh, skn.
        Keys < n_free are always readable; with CAUSAL, key n_free + i is read by queries >= i;
        with KMASK, key i only where km[b, i] != 0."""
        A = heads * HD
        offs_q = tl.arange(0, BQ)
        d = tl.arange(0, BD)
        qk = (offs_q[:, None] < Nq) & (d[None, :] < HD)
        q = tl.load(q_ptr + (b * Nq + offs_q)[:, None] * A + hh * HD + d[None, :], mask=qk,
                    other=0.0, cache_modifier=".cg")
        m_i = tl.full([BQ], float("-inf"), dtype=tl.float32)
        l_i = tl.zeros([BQ], dtype=tl.float32)
        acc = tl.zeros([BQ, BD], dtype=tl.float32)
        head = b * skb + hh * skh
        for k0 in range(0, Nk, BKV):
            offs_k = k0 + tl.arange(0, BKV)
            kv = (offs_k[:, None] < Nk) & (d[None, :] < HD)
            at = head + offs_k[:, None] * skn + d[None, :]
            kt = tl.load(k_ptr + at, mask=kv, other=0.0, cache_modifier=".cg")  # (BKV, BD)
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
            vt = tl.load(v_ptr + at, mask=kv, other=0.0, cache_modifier=".cg")
            acc = acc * alpha[:, None] + tl.dot(p.to(vt.dtype), vt)
            m_i = m_new
        out = acc / tl.where(l_i > 0, l_i, 1.0)[:, None]
        tl.store(o_ptr + (b * Nq + offs_q)[:, None] * A + hh * HD + d[None, :],
                 out.to(o_ptr.dtype.element_ty), mask=qk)

    @triton.jit
    def _attention_kernel(q_ptr, k_ptr, v_ptr, skb, skh, skn, o_ptr, km_ptr, skm, Nq, Nk,
                          n_free, heads, scale, CAUSAL: tl.constexpr, KMASK: tl.constexpr,
                          HD: tl.constexpr, BQ: tl.constexpr, BD: tl.constexpr,
                          BKV: tl.constexpr, PDL: tl.constexpr):
        """Program (b * heads + head): :func:`_attend` of that batch row and head."""
        _enter(PDL)
        pid = tl.program_id(0)
        _attend(q_ptr, k_ptr, v_ptr, skb, skh, skn, o_ptr, km_ptr, skm, pid // heads,
                pid % heads, Nq, Nk, n_free, heads, scale, CAUSAL, KMASK, HD, BQ, BD, BKV)


class _Workspace:
    """Buffers of one (rows M, device) shape, kept across calls (fixed addresses for graphs).
    ``ws_floats``: fp32 split-K partials per row (the largest splits x N of the step's GEMMs);
    ``tiles``: split-K counters (the most output tiles of one split GEMM)."""

    def __init__(self, M: int, m, dtype: torch.dtype, dev: torch.device, ws_floats: int,
                 tiles: int):
        A = m.heads * m.head_dim
        self.h = torch.empty(M, m.action_dim, dtype=dtype, device=dev)  # LayerNorm outputs
        self.q = torch.empty(M, A, dtype=dtype, device=dev)
        self.o = torch.empty(M, A, dtype=dtype, device=dev)
        self.f = torch.empty(M, m.action_ffn, dtype=dtype, device=dev)
        self.ws = torch.empty(M * ws_floats, dtype=torch.float32, device=dev)
        self.locks = torch.zeros(tiles, dtype=torch.int32, device=dev)  # kernels re-zero


@dataclass(frozen=True)
class _Launch:
    """One GEMM's launch shape: output tiles along N and M, K splits, K per split, and the
    output's width (the fp32 partials of a split GEMM take ``split x cols`` floats a row)."""

    n_tiles: int
    m_tiles: int
    split: int
    k_split: int
    cols: int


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
        self._ws: dict = {}
        self._plans: dict = {}
        # the step's input (action encoders, time MLP and modulation) and output (norm, heads)
        # work is some 40 small eager kernels; compiled, inductor fuses them into a few
        self._inputs, self._outputs = self._step_inputs, self._step_outputs
        if compile_io:
            opts = {"triton.enable_pdl": True} if self.pdl else None
            self._inputs = torch.compile(self._step_inputs, dynamic=False, options=opts)
            self._outputs = torch.compile(self._step_outputs, dynamic=False, options=opts)

    def _step_inputs(self, actions, act_sigma, counts, ctx_mask, cross: bool):
        """-> x (M, D) fp32 residual stream, mod (M, 6 D) adaLN bases (columns c * D +
        channel), emb_a (B, Na, D) time embedding, kmask (B, Lc) int8 cross-attention key mask
        (None without cross-attention), M = B x Na action token rows."""
        model = self.model
        xa = model._encode_actions(actions, counts)  # (B, Na, D)
        B, Na, D = xa.shape
        emb_a, mod_a = model._action_time(model._tok_sigma(act_sigma), counts)  # (B, Na, 6, D)
        mod = mod_a.reshape(B * Na, 6 * D).contiguous()
        x = xa.reshape(B * Na, D).to(torch.float32, copy=True)
        kmask = ctx_mask.reshape(B, -1).to(torch.int8) if cross else None
        return x, mod, emb_a, kmask

    def _step_outputs(self, x, emb_a, counts):
        """x (M, D) fp32 after the last layer -> {stream: velocity (B_s, H, dim_s)}."""
        B, Na, D = emb_a.shape
        return self.model._decode_actions(x.view(B, Na, D).to(emb_a.dtype), emb_a, counts)

    # --- launch shapes ----------------------------------------------------------------------
    def _bm(self, M: int) -> int:
        return min(self.blocks.bm, _pow2(M))

    def _shape(self, M: int, N: int, K: int, bn: int, split_k: bool) -> _Launch:
        """Tiles of (M, N) of ``bn`` columns; ``split_k``: and K splits until tiles x splits
        reaches at most ``target_ctas``."""
        bl = self.blocks
        tiles = triton.cdiv(N, bn) * triton.cdiv(M, self._bm(M))
        split = max(1, min(bl.target_ctas // tiles, triton.cdiv(K, bl.bk))) if split_k else 1
        k_split = triton.cdiv(triton.cdiv(K, split), bl.bk) * bl.bk
        return _Launch(triton.cdiv(N, bn), triton.cdiv(M, self._bm(M)),
                       triton.cdiv(K, k_split), k_split, N)

    def _plan(self, M: int) -> dict[str, _Launch]:
        """Launch shape of each GEMM of a layer at M token rows: the three whose epilogue adds
        into the residual stream split K (their 1,024 outputs alone give too few tiles)."""
        if M not in self._plans:
            m, bl = self.m, self.blocks
            A, D, F = m.heads * m.head_dim, m.action_dim, m.action_ffn
            self._plans[M] = {
                # one program per head of q, k and v: tiles of pow2(head_dim) columns each
                "qkv": self._shape(M, 3 * m.heads * _pow2(m.head_dim), D, _pow2(m.head_dim),
                                   False),
                "cq": self._shape(M, A, D, bl.bn, False),
                "up": self._shape(M, F, D, bl.bn, False),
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
            tiles = max([s.n_tiles * s.m_tiles for s in split], default=1)
            self._ws[key] = _Workspace(M, self.m, dtype, dev, floats, tiles)
        return self._ws[key]

    # --- kernels ------------------------------------------------------------------------------
    def _ln(self, x, mod, modp, ln, out, sh, sc):
        """out = LayerNorm ``ln``(x) [modulated by columns sh, sc of mod + modp]."""
        M, K = x.shape
        w = getattr(ln, "weight", None)
        _ln_mod_kernel[(M,)](
            x, x.stride(0), mod, mod.stride(0), modp, x if w is None else w,
            x if w is None else ln.bias, out, out.stride(0), K, ln.eps, SH=sh, SC=sc,
            AFFINE=w is not None, BK=_pow2(K), num_warps=4, **self._launch)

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
                "KMASK": km is not None, "HD": self.m.head_dim, "BQ": _pow2(Nq),
                "BD": _pow2(self.m.head_dim), "BKV": min(self.blocks.bkv, _pow2(Nk))}

    def _matmul(self, a, lin, out, gelu, shape: _Launch):
        """out = [GELU](lin(a))."""
        M, K = a.shape
        bl = self.blocks
        _matmul_kernel[(shape.n_tiles, shape.m_tiles)](
            a, a.stride(0), lin.weight, lin.bias, out, out.stride(0), M, lin.weight.shape[0], K,
            GELU=gelu, BM=self._bm(M), BN=bl.bn, BK=bl.bk, num_warps=bl.num_warps,
            num_stages=bl.num_stages, **self._launch)

    def _residual(self, a, lin, x, mod, modp, ws, gate, shape: _Launch):
        """x += [gate column ``gate`` of mod + modp] * lin(a); ``gate`` -1: no gate."""
        M, K = a.shape
        N = lin.weight.shape[0]
        bl, s = self.blocks, shape
        _matmul_residual_kernel[(s.n_tiles, s.m_tiles, s.split)](
            a, a.stride(0), lin.weight, lin.bias, x, x.stride(0), mod, mod.stride(0), modp,
            ws.ws, ws.locks, M, N, K, s.k_split, G=gate, SPLIT=s.split, ATOMIC=bool(bl.atomic),
            BM=self._bm(M), BN=bl.bn, BK=bl.bk, num_warps=bl.num_warps,
            num_stages=bl.num_stages, **self._launch)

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
            QK_NORM=m.qk_norm, HD=m.head_dim, BM=self._bm(M), BN=_pow2(m.head_dim), BK=bl.bk,
            num_warps=bl.num_warps, num_stages=bl.num_stages, **self._launch)

    def _attention(self, q, out, B: int, attn: dict, n_free: int, causal: bool):
        """out = attention of q (B * Nq, heads * hd) over ``attn``'s keys (:meth:`_attn_args`)."""
        _attention_kernel[(B * self.m.heads,)](
            q_ptr=q, o_ptr=out, n_free=n_free, CAUSAL=causal, num_warps=self.blocks.num_warps,
            num_stages=2, **attn, **self._launch)

    # --- the step ------------------------------------------------------------------------------
    @torch.no_grad()
    def __call__(self, cache, actions: dict[str, torch.Tensor], act_sigma: torch.Tensor,
                 wait_layer=None):
        """``wait_layer(i)``, if given, is called before the step reads layer i's self-attention
        K/V, so it can wait for a prefill still running on another stream; ``wait_layer(0)``
        comes before anything else is read, and must also make ready the context mask and
        every layer's cross-attention K/V (the packed context GEMM, before the prefill's
        layers, makes them all at once)."""
        if cache.n_ctx is None:
            raise ValueError("FusedActionStep needs a static-KV cache: prefill(..., reserve=Na)")
        model = self.model
        counts = cache.counts
        if wait_layer is not None:
            wait_layer(0)
        x, mod, emb_a, kmask = self._inputs(actions, act_sigma, counts, cache.ctx_mask,
                                            cache.ck[0] is not None)
        B, Na, D = emb_a.shape
        M, n_ctx = B * Na, cache.n_ctx
        if cache.k[0].shape[2] != n_ctx + Na:
            raise ValueError(f"static KV cache has {cache.k[0].shape[2] - n_ctx} action slots, "
                             f"this step has {Na} action tokens")
        caches = [*cache.k, *cache.v, *(t for t in cache.ck + cache.cv if t is not None)]
        if any(t.stride(-1) != 1 for t in caches):  # the kernels step the head dim by 1
            raise ValueError("FusedActionStep needs KV caches with a unit stride in the head dim")
        ws = self._workspace(M, emb_a.dtype, x.device)
        plan = self._plan(M)
        for i, layer in enumerate(model.layers):
            if wait_layer is not None and i:
                wait_layer(i)
            ex, p = layer.action, layer.action.modulation  # p: the layer's own (6, D)
            kc, vc = cache.k[i], cache.v[i]
            self._ln(x, mod, p, ex.norm1, ws.h, 0, 1)
            self._qkv(ex, ws.h, ws, kc, vc, n_ctx, Na, plan["qkv"])
            self._attention(ws.q, ws.o, B, self._attn_args(kc, vc, None, Na, n_ctx + Na), n_ctx,
                            self.m.causal_actions)
            self._residual(ws.o, ex.o, x, mod, p, ws, 2, plan["o"])
            if ex.cross:
                self._ln(x, mod, p, ex.norm_x, ws.h, -1, -1)
                ck, cv = cache.ck[i], cache.cv[i]
                self._matmul(ws.h, ex.cq, ws.q, False, plan["cq"])
                self._attention(ws.q, ws.o, B, self._attn_args(ck, cv, kmask, Na, ck.shape[2]),
                                0, False)
                self._residual(ws.o, ex.co, x, mod, p, ws, -1, plan["co"])
            self._ln(x, mod, p, ex.norm2, ws.h, 3, 4)
            self._matmul(ws.h, ex.ffn[0], ws.f, True, plan["up"])
            self._residual(ws.f, ex.ffn[2], x, mod, p, ws, 5, plan["down"])
        return self._outputs(x, emb_a, counts)
