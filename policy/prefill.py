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

Each expert's QKV phase writes its keys / values straight into one buffer holding every layer's
K/V (with the action slots zeroed once), instead of the joint attention concatenating video and
action K/V and then the static-KV slots onto them (three copies a layer); SDPA gets the masks as
additive biases made once (:func:`additive_mask`) instead of converting and padding the bool
masks in 87 kernels a call. H100, same machine, new / old / new: the prefill 7.76 / 8.06 / 7.77
ms, the paper call 23.89 / 24.25 / 23.90 ms (``benchmarks/results/prefill_2026-12-22.json``).
"""

from __future__ import annotations

import contextlib

import torch

from .model import KVCache, MoTLayer, UniWAM, attention

__all__ = ["TwoStreamPrefill", "additive_mask", "ffn_gelu_epilogue"]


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


def _expert_qkv(ex, x: torch.Tensor, mod: torch.Tensor, kv: torch.Tensor, at: int):
    """adaLN-modulated norm and QKV of one expert; its keys / values are written straight into
    the layer's cache ``kv`` (2, B, h, Nbuf, hd) at key positions at:at + N (in the q/k norm's
    kernel, not by a concatenation after it) -> q (B, h, N, hd) and the modulation."""
    h, mods = MoTLayer._pre(ex, x, mod)
    q, k, v = ex.qkv_heads(h)
    N = x.shape[1]
    kv[0, :, :, at:at + N].copy_(k)
    kv[1, :, :, at:at + N].copy_(v)
    return q, mods


def _joint_attention(layer: MoTLayer, q_v, q_a, kv: torch.Tensor, n_ctx: int, mask):
    """The two experts' joint attention (video tokens first, as ``MoTLayer.forward`` orders
    them) over the layer's cached keys / values ``kv[:, ..., :n_ctx, :]`` -> o (B, h, Nv + Na,
    hd)."""
    return attention(torch.cat([q_v, q_a], 2), kv[0, :, :, :n_ctx], kv[1, :, :, :n_ctx], mask,
                     layer.attn_impl)


class TwoStreamPrefill:
    """``UniWAM.prefill(..., reserve, ctx_kv)`` with the action expert on a side CUDA stream.

    Arch "separate" (two action experts, rows routed between them) and models without learnable
    action tokens (nothing for the side stream) are refused. ``ctx_kv`` (the packed context K/V
    weights of :meth:`UniWAM.pack_context_kv`) is required: the action expert then reads its
    cross-attention keys from the one GEMM before the streams fork."""

    def __init__(self, model: UniWAM, compile: bool = True, options: dict | None = None,
                 gelu_epilogue: bool = True):
        if model.arch == "separate":
            raise ValueError("TwoStreamPrefill runs one action expert a layer; arch 'separate' "
                             "has two (use UniWAM.prefill)")
        if not model.cfg.model.n_learnable:
            raise ValueError("TwoStreamPrefill needs learnable action tokens (n_learnable > 0): "
                             "without them the prefill has no action expert work to overlap")
        self.model = model
        # the experts' outputs (o, cross-attention, FFN) are MoTLayer._post, taking the layer
        fns = (model.prefill_inputs, _expert_qkv, _joint_attention, MoTLayer._post)
        if compile:
            fns = tuple(torch.compile(f, dynamic=False, options=options) for f in fns)
        self._inputs, self._qkv, self._attend, self._out = fns
        # on CUDA, each FFN's up projection + GELU as one cuBLASLt GEMM (ffn_gelu_epilogue)
        self.gelu_epilogue = bool(gelu_epilogue) and _epilogue_ok(model)
        self._side: dict[torch.device, torch.cuda.Stream] = {}
        self._biases: dict = {}  # (device, dtype) -> the prefill mask as an additive bias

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

        Nv = xv.shape[1]
        n_ctx = Nv + xa.shape[1]
        # every layer's K/V in one buffer (layers, 2, B, h, n_ctx + reserve, hd): each expert's
        # QKV phase writes its keys / values into place, and the action slots are zeroed once
        ex = m.layers[0].video
        kv_all = torch.empty(len(m.layers), 2, xv.shape[0], ex.heads, n_ctx + reserve,
                             ex.head_dim, dtype=ex.qkv.weight.dtype, device=dev)
        if reserve:
            kv_all[..., n_ctx:, :].zero_()
        ks, vs, cks, cvs = [], [], [], []
        # Tensors one stream made and the other read (the first xa, each layer's o, the side's
        # q) stay referenced until the final join: the caching allocator reuses a freed block
        # for its own stream's next tensor, which could be written while the other stream's
        # read of the old one is still pending.
        hold = [xa]
        wait(side, main)  # the inputs above
        last = len(m.layers) - 1
        for i, layer in enumerate(m.layers):
            ex_v, ex_a = layer.video, layer.action
            (ck_v, cv_v), cross_a = packed[i][0], packed[i][1:]
            ck_a, cv_a = cross_a[0] if cross_a else (None, None)
            kv = kv_all[i]
            with on_side():
                q_a, mods_a = self._qkv(ex_a, xa, mod_a, kv, Nv)
            q_v, mods_v = self._qkv(ex_v, xv, mod_v, kv, 0)
            wait(main, side)
            ks.append(kv[0])
            vs.append(kv[1])
            if after_layer is not None:
                after_layer(i, ks[i], vs[i])
            hold.append(q_a)
            cks.append(ck_a)
            cvs.append(cv_a)
            if i == last:  # the last layer's attention and outputs feed no K/V
                break
            o = self._attend(layer, q_v, q_a, kv, n_ctx, mask)
            wait(side, main)
            with on_side():
                xa = self._out(layer, ex_a, xa, o[:, :, Nv:], mods_a, ck_a, cv_a, attn_ctx_mask,
                               ffn=ffn)
            xv = self._out(layer, ex_v, xv, o[:, :, :Nv], mods_v, ck_v, cv_v, attn_ctx_mask,
                           ffn=ffn)
            hold.append(o)
        wait(main, side)
        del hold
        return KVCache(ks, vs, cks, cvs, ctx_mask, dict(counts), n_ctx if reserve else None)
