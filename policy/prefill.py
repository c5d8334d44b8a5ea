"""The static-KV prefill with each layer's two experts on two CUDA streams.

In the prefill a layer's video expert runs V_t and the learnable video tokens (2 x 124 rows of
the paper preset) through GEMMs of 3072 x 3072 to 3072 x 14336, large enough to keep the GPU
busy; its action expert runs the learnable action tokens (2 x 4 rows) through about 20 kernels
so small that each costs its fixed launch and drain time, not its work (``paper-noax``, without
the action cross-attention's 7 of them, prefills 1.1 ms faster than ``paper``). The two experts
meet only in the joint attention, so between attentions they are independent:

    main stream:  video LN + QKV  -> join -> attention -> video o / cross / FFN   -> ...
    side stream:  action LN + QKV ----^                -> action o / cross / FFN  -> ...

:class:`TwoStreamPrefill` runs the action expert's kernels on a side stream, where they fill the
SMs the video GEMMs leave idle; captured in a CUDA graph the two streams become parallel
branches. It returns the cache of :meth:`UniWAM.prefill` with ``reserve`` / ``ctx_kv``, the
same values (off CUDA the phases run one after another, which the tests compare). Each phase
is one compiled function shared by all layers (``compile=True``), so inductor still fuses each
phase's elementwise work, but no longer across layer boundaries as the whole-graph prefill does.

Measured on an H100 (2026-12-22, ``benchmarks/results/fused_H100.json``): the paper preset's
prefill 8.18 against 9.26 ms for the whole-graph one; ``ActionSampler`` uses it by default in the
CUDA-graph static-KV modes on a GPU. Its ``after_layer`` hook is what lets the sampler start the
first Euler step layer by layer on a third stream before the prefill has finished.

On CUDA each expert's FFN runs its up projection, bias and GELU (tanh) as one cuBLASLt GEMM
(:func:`ffn_gelu_epilogue`) instead of a GEMM and a GELU kernel that reads back its (B, N, ffn)
output: the paper preset's prefill 8.37 -> 8.12 ms on an H100
(``benchmarks/results/step_anatomy_2026-12-22.json``).

Three cuts of the prefill's small kernels (H100, new against old on one machine each time,
``benchmarks/results/prefill_2026-12-22.json``):

- each expert's queries, keys and values are written straight into the layer's joint query
  buffer and one buffer holding every layer's K/V (action slots zeroed once), instead of the
  joint attention concatenating them and then the static-KV slots onto them; SDPA gets the
  masks as additive biases made once (:func:`additive_mask`) instead of converting and padding
  the bool masks in 87 kernels a call: the prefill 8.06 -> 7.76 ms, the call 24.25 -> 23.89 ms;
- on CUDA the head split, q/k RMSNorm and those writes are one Triton kernel
  (:func:`split_heads_into`) where inductor made four: 7.89 -> 7.38 ms, 24.08 -> 23.56 ms
  against the first cut alone;
- every prefill token is clean (sigma 0), so the adaLN bases are one row a batch row,
  broadcast, and the output phase adds its gates up where it reads them instead of the QKV
  phase materializing six modulation rows a token. This and the kernel against the first cut
  alone, on a third machine: 7.98 -> 7.10 ms, 23.95 -> 23.17 ms. (Timed with the bases made
  one row a batch row by :meth:`UniWAM.prefill_inputs`; they are now made per token as before
  and sliced here, so that the model's own prefill keeps its numbers: a GEMM of 2 rows instead
  of 256 rounds differently on a CPU and moved the shipped checkpoint's closed-loop score.
  That costs one 256-row GEMM a call, untimed.)
"""

from __future__ import annotations

import contextlib

import torch

try:
    import triton
    import triton.language as tl
except ImportError:  # the CPU paths need no Triton
    triton = None

from .model import KVCache, MoTLayer, UniWAM, attention

if triton is not None:
    from .fused import _head_rms, _vec

__all__ = ["TwoStreamPrefill", "additive_mask", "ffn_gelu_epilogue", "split_heads_into"]


def ffn_gelu_epilogue(ex, h: torch.Tensor) -> torch.Tensor:
    """``ex.ffn(h)`` (Linear, GELU (tanh), Linear) with the up projection's bias and GELU as
    the epilogue of its GEMM (cuBLASLt; CUDA only): the (B, N, ffn) activation is written once
    instead of written, read and written again by a separate GELU kernel. The GELU is applied
    to the fp32 accumulator before rounding. h (B, N, D) -> (B, N, D)."""
    up, down = ex.ffn[0], ex.ffn[2]
    B, N, D = h.shape
    u = torch._addmm_activation(up.bias, h.reshape(B * N, D), up.weight.t(), use_gelu=True)
    return down(u.view(B, N, -1))


def additive_mask(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """A bool attention mask (..., Nk), True = may attend -> the same mask as an additive bias
    (0 / -inf) in ``dtype``, its rows stored at a stride of a multiple of 16 elements. SDPA
    turns a bool mask into such a bias, and pads a bias whose strides are not multiples of 8
    for its fused kernels, on every call: given this one it does neither (the paper prefill
    did it 87 times a call, one kernel each)."""
    Nk = mask.shape[-1]
    bias = torch.full((*mask.shape[:-1], -(-Nk // 16) * 16), float("-inf"), dtype=dtype,
                      device=mask.device)[..., :Nk]
    return bias.masked_fill_(mask, 0.0)


def _epilogue_ok(model: UniWAM) -> bool:
    """Every expert's FFN is Linear, tanh GELU, Linear (what :func:`ffn_gelu_epilogue` does)."""
    return all(isinstance(ex.ffn[1], torch.nn.GELU) and ex.ffn[1].approximate == "tanh"
               for layer in model.layers for ex in (layer.video, layer.action))


def _expert_qkv(ex, x: torch.Tensor, mod: torch.Tensor, q: torch.Tensor, kv: torch.Tensor,
                at: int) -> None:
    """adaLN-modulated norm and QKV of one expert, its per-head q / k RMSNorm, and its queries,
    keys and values written straight into the layer's joint buffers ``q`` (B, h, Nq, hd) and
    ``kv`` (2, B, h, Nbuf, hd) at token positions at:at + N (in the norm's kernel, not by
    concatenations after it)."""
    qe, k, v = ex.qkv_heads(MoTLayer._pre(ex, x, mod)[0])
    N = x.shape[1]
    q[:, :, at:at + N].copy_(qe)
    kv[0, :, :, at:at + N].copy_(k)
    kv[1, :, :, at:at + N].copy_(v)


def _expert_pre_qkv(ex, x: torch.Tensor, mod: torch.Tensor) -> torch.Tensor:
    """The first half of :func:`_expert_qkv`, for :func:`split_heads_into` -> qkv (B, N, 3A)."""
    return ex.qkv(MoTLayer._pre(ex, x, mod)[0])


def _expert_out(layer: MoTLayer, ex, x, attn_o, mod, ck, cv, ctx_mask, ffn=None):
    """``MoTLayer._post`` from the adaLN base ``mod`` itself: the gates and the second norm's
    modulation are added up in the kernels that read them, not materialized by the QKV phase
    for this one."""
    return MoTLayer._post(layer, ex, x, attn_o, MoTLayer._mods(ex, mod)[1], ck, cv, ctx_mask,
                          ffn=ffn)


if triton is not None:

    @triton.jit
    def _split_heads_kernel(qkv_ptr, q_ptr, k_ptr, v_ptr, qn_ptr, kn_ptr, M, N, at, sqb, sqh,
                            sqn, skb, skh, skn, eps, A: tl.constexpr, HD: tl.constexpr,
                            BD: tl.constexpr, BR: tl.constexpr, QK_NORM: tl.constexpr):
        """Program (row tile, head hh): q, k, v of head hh of rows r = b * N + n of qkv
        (M, 3A), q and k RMSNorm-ed over the head dim in fp32, -> q[b, hh, at + n],
        k / v[b, hh, at + n] (strides sq*, sk*; k and v share theirs)."""
        r = tl.program_id(0) * BR + tl.arange(0, BR)
        hh = tl.program_id(1)
        d = tl.arange(0, BD)
        ok = (r < M)[:, None] & (d < HD)[None, :]
        src = qkv_ptr + r[:, None] * (3 * A) + hh * HD + d[None, :]
        q = tl.load(src, mask=ok, other=0.0).to(tl.float32)
        k = tl.load(src + A, mask=ok, other=0.0).to(tl.float32)
        v = tl.load(src + 2 * A, mask=ok, other=0.0)
        if QK_NORM:
            q = _head_rms(q, _vec(qn_ptr, d, d < HD), eps, HD)
            k = _head_rms(k, _vec(kn_ptr, d, d < HD), eps, HD)
        b = r // N
        n = at + r % N
        tl.store(q_ptr + (b * sqb + hh * sqh + n * sqn)[:, None] + d[None, :],
                 q.to(q_ptr.dtype.element_ty), mask=ok)
        kv_at = (b * skb + hh * skh + n * skn)[:, None] + d[None, :]
        tl.store(k_ptr + kv_at, k.to(k_ptr.dtype.element_ty), mask=ok)
        tl.store(v_ptr + kv_at, v.to(v_ptr.dtype.element_ty), mask=ok)


def split_heads_into(ex, qkv: torch.Tensor, q: torch.Tensor, kv: torch.Tensor, at: int,
                     rows: int = 32) -> None:
    """The second half of :func:`_expert_qkv` as one Triton kernel: qkv (B, N, 3A) of expert
    ``ex`` -> its heads' q / k (RMSNorm-ed where the model has q/k norm) and v, written into
    ``q`` (B, h, Nq, hd) and ``kv`` (2, B, h, Nbuf, hd) at token positions at:at + N. Inductor
    made four kernels of it (both norms' statistics, then k and v written separately).

    The norm is computed in fp32 and rounded once, as ``F.rms_norm`` does. Triton's CPU
    interpreter truncates fp32 to bf16 instead of rounding, so the tests compare in fp32."""
    if triton is None:
        raise ImportError("split_heads_into needs the `triton` package")
    B, N, A3 = qkv.shape
    hd, heads = ex.head_dim, ex.heads
    if (A3 != 3 * heads * hd or not qkv.is_contiguous() or q.stride(-1) != 1
            or kv[0].stride() != kv[1].stride() or kv.stride(-1) != 1):
        raise ValueError(f"split_heads_into wants a contiguous (B, N, 3 x {heads} x {hd}) qkv "
                         f"and buffers with a unit head-dim stride; got qkv "
                         f"{tuple(qkv.shape)} (contiguous {qkv.is_contiguous()}), q strides "
                         f"{q.stride()}, kv strides {kv.stride()}")
    norm = not isinstance(ex.q_norm, torch.nn.Identity)
    k, v = kv[0], kv[1]
    _split_heads_kernel[(triton.cdiv(B * N, rows), heads)](
        qkv, q, k, v, ex.q_norm.weight if norm else qkv, ex.k_norm.weight if norm else qkv,
        B * N, N, at, q.stride(0), q.stride(1), q.stride(2), k.stride(0), k.stride(1),
        k.stride(2), ex.q_norm.eps if norm else 0.0, A=heads * hd, HD=hd,
        BD=max(16, triton.next_power_of_2(hd)), BR=rows, QK_NORM=norm)


def _joint_attention(layer: MoTLayer, q: torch.Tensor, kv: torch.Tensor, n_ctx: int, mask):
    """The two experts' joint attention (video tokens first, as ``MoTLayer.forward`` orders
    them) of the layer's queries ``q`` over its cached keys / values ``kv[:, ..., :n_ctx, :]``
    -> o (B, h, Nv + Na, hd)."""
    return attention(q, kv[0, :, :, :n_ctx], kv[1, :, :, :n_ctx], mask, layer.attn_impl)


class TwoStreamPrefill:
    """``UniWAM.prefill(..., reserve, ctx_kv)`` with the action expert on a side CUDA stream.

    Arch "separate" (two action experts, rows routed between them) and models without learnable
    action tokens (nothing for the side stream) are refused. ``ctx_kv`` (the packed context K/V
    weights of :meth:`UniWAM.pack_context_kv`) is required: the action expert then reads its
    cross-attention keys from the one GEMM before the streams fork."""

    def __init__(self, model: UniWAM, compile: bool = True, options: dict | None = None,
                 gelu_epilogue: bool = True, split_kernel: bool | None = None):
        if model.arch == "separate":
            raise ValueError("TwoStreamPrefill runs one action expert a layer; arch 'separate' "
                             "has two (use UniWAM.prefill)")
        if not model.cfg.model.n_learnable:
            raise ValueError("TwoStreamPrefill needs learnable action tokens (n_learnable > 0): "
                             "without them the prefill has no action expert work to overlap")
        self.model = model
        # the experts' outputs (o, cross-attention, FFN) are MoTLayer._post, taking the layer
        fns = (model.prefill_inputs, _expert_qkv, _expert_pre_qkv, _joint_attention,
               _expert_out)
        if compile:
            fns = tuple(torch.compile(f, dynamic=False, options=options) for f in fns)
        self._inputs, self._qkv, self._pre_qkv, self._attend, self._out = fns
        # each expert's head split / q-k norm / K-V write as one Triton kernel
        # (split_heads_into): None = on CUDA where Triton is installed
        if split_kernel and triton is None:
            raise ImportError("TwoStreamPrefill(split_kernel=True) needs the `triton` package")
        self.split_kernel = split_kernel
        # on CUDA, each FFN's up projection + GELU as one cuBLASLt GEMM (ffn_gelu_epilogue)
        self.gelu_epilogue = bool(gelu_epilogue) and _epilogue_ok(model)
        self._side: dict[torch.device, torch.cuda.Stream] = {}
        self._biases: dict = {}  # (device, dtype) -> the prefill mask as an additive bias

    def qkv_into(self, ex, x, mod, q, kv, at: int, split: bool) -> None:
        """One expert's QKV phase (:func:`_expert_qkv`): its queries into ``q``, keys / values
        into ``kv``, at token positions at:at + N; ``split``: the head split as the Triton
        kernel (:func:`split_heads_into`)."""
        if split:
            split_heads_into(ex, self._pre_qkv(ex, x, mod), q, kv, at)
        else:
            self._qkv(ex, x, mod, q, kv, at)

    def _stream(self, dev: torch.device):
        """The side stream of ``dev`` (None off CUDA, where the phases run in order)."""
        if dev.type != "cuda":
            return None
        if dev not in self._side:
            self._side[dev] = torch.cuda.Stream(dev)
        return self._side[dev]

    @torch.no_grad()
    def __call__(self, counts, lat_cur, text_ids, text_mask, state, state_valid,
                 reserve: int = 0, ctx_kv=None, after_layer=None) -> KVCache:
        """``after_layer(i, k, v)``, if given, is called on the main stream as soon as layer i's
        K/V (the cache's ``k[i]``, ``v[i]``) have been issued, so work on another stream can
        wait for exactly that layer. Everything else of the cache (the context mask, every
        layer's cross-attention K/V) is issued before layer 0's."""
        if ctx_kv is None:
            raise ValueError("TwoStreamPrefill needs ctx_kv=model.pack_context_kv()")
        m = self.model
        dev = lat_cur.device
        ctx, ctx_mask, xv, xa, mod_v, mod_a, packed = self._inputs(
            counts, lat_cur, text_ids, text_mask, state, state_valid, ctx_kv)
        # every prefill token is clean (sigma 0), so its adaLN base rows are all equal: one row
        # a batch row, broadcast, and the norms / gates read 6 D values a batch row, not a token
        mod_v, mod_a = mod_v[:, :1], mod_a[:, :1]
        mask = m._mask(("prefill",), dev)
        attn_ctx_mask = ctx_mask
        if all(layer.attn_impl == "sdpa" for layer in m.layers):  # flex takes bool masks
            dt = m.layers[0].video.qkv.weight.dtype
            key = (str(dev), dt)
            if key not in self._biases:  # the layout's mask is fixed: one bias per device
                self._biases[key] = additive_mask(mask, dt)
            mask, attn_ctx_mask = self._biases[key], additive_mask(ctx_mask, dt)
        ffn = ffn_gelu_epilogue if self.gelu_epilogue and dev.type == "cuda" else None
        side = self._stream(dev)
        main = torch.cuda.current_stream(dev) if side is not None else None

        def on_side():
            return torch.cuda.stream(side) if side is not None else contextlib.nullcontext()

        def wait(stream, other):
            if stream is not None:
                stream.wait_stream(other)

        split = self.split_kernel if self.split_kernel is not None else (
            dev.type == "cuda" and triton is not None)

        Nv = xv.shape[1]
        n_ctx = Nv + xa.shape[1]
        # every layer's K/V in one buffer (layers, 2, B, h, n_ctx + reserve, hd): each expert's
        # QKV phase writes its keys / values into place, and the action slots are zeroed once
        ex = m.layers[0].video
        kv_all = torch.empty(len(m.layers), 2, xv.shape[0], ex.heads, n_ctx + reserve,
                             ex.head_dim, dtype=ex.qkv.weight.dtype, device=dev)
        if reserve:
            kv_all[..., n_ctx:, :].zero_()
        # and every layer's joint queries (layers, B, h, n_ctx, hd), made here, before the side
        # stream's first wait: a query buffer allocated on the main stream inside the loop
        # could take a block the main stream had freed but whose last reads (the previous
        # layer's outputs) were still queued, and the side stream's query writes then raced
        # them: in the sampler's CUDA graph, paper-noax's call came out 4.0e-3 - 4.7e-3 from
        # the fp32 call (one stream: 3.3e-4; with this buffer: 3.7e-4; H100)
        q_all = torch.empty(len(m.layers), xv.shape[0], ex.heads, n_ctx, ex.head_dim,
                            dtype=kv_all.dtype, device=dev)
        ks, vs, cks, cvs = [], [], [], []
        # Tensors one stream made and the other read (the first xa, each layer's o) stay
        # referenced until the final join: the caching allocator reuses a freed block
        # for its own stream's next tensor, which could be written while the other stream's
        # read of the old one is still pending.
        hold = [xa]
        wait(side, main)  # the inputs above
        last = len(m.layers) - 1
        for i, layer in enumerate(m.layers):
            ex_v, ex_a = layer.video, layer.action
            (ck_v, cv_v), cross_a = packed[i][0], packed[i][1:]
            ck_a, cv_a = cross_a[0] if cross_a else (None, None)
            kv, q = kv_all[i], q_all[i]  # both experts write theirs in place
            with on_side():
                self.qkv_into(ex_a, xa, mod_a, q, kv, Nv, split)
            self.qkv_into(ex_v, xv, mod_v, q, kv, 0, split)
            wait(main, side)
            ks.append(kv[0])
            vs.append(kv[1])
            if after_layer is not None:
                after_layer(i, ks[i], vs[i])
            cks.append(ck_a)
            cvs.append(cv_a)
            if i == last:  # the last layer's attention and outputs feed no K/V
                break
            o = self._attend(layer, q, kv, n_ctx, mask)
            wait(side, main)
            with on_side():
                xa = self._out(layer, ex_a, xa, o[:, :, Nv:], mod_a, ck_a, cv_a, attn_ctx_mask,
                               ffn=ffn)
            xv = self._out(layer, ex_v, xv, o[:, :, :Nv], mod_v, ck_v, cv_v, attn_ctx_mask,
                           ffn=ffn)
            hold.append(o)
        wait(main, side)
        del hold
        return KVCache(ks, vs, cks, cvs, ctx_mask, dict(counts), n_ctx if reserve else None)
