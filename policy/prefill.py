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
"""

from __future__ import annotations

import contextlib

import torch

from .model import KVCache, MoTLayer, UniWAM, attention, with_action_slots

__all__ = ["TwoStreamPrefill", "ffn_gelu_epilogue"]


def ffn_gelu_epilogue(ex, h: torch.Tensor) -> torch.Tensor:
    """``ex.ffn(h)`` (Linear, GELU (tanh), Linear) with the up projection's bias and GELU as
    the epilogue of its GEMM (cuBLASLt; CUDA only): the (B, N, ffn) activation is written once
    instead of written, read and written again by a separate GELU kernel. The GELU is applied
    to the fp32 accumulator before rounding. h (B, N, D) -> (B, N, D)."""
    up, down = ex.ffn[0], ex.ffn[2]
    B, N, D = h.shape
    u = torch._addmm_activation(up.bias, h.reshape(B * N, D), up.weight.t(), use_gelu=True)
    return down(u.view(B, N, -1))


def _epilogue_ok(model: UniWAM) -> bool:
    """Every expert's FFN is Linear, tanh GELU, Linear (what :func:`ffn_gelu_epilogue` does)."""
    return all(isinstance(ex.ffn[1], torch.nn.GELU) and ex.ffn[1].approximate == "tanh"
               for layer in model.layers for ex in (layer.video, layer.action))


def _expert_qkv(ex, x: torch.Tensor, mod: torch.Tensor):
    """adaLN-modulated norm and QKV of one expert -> q, k, v (B, h, N, hd) and its modulation."""
    h, mods = MoTLayer._pre(ex, x, mod)
    q, k, v = ex.qkv_heads(h)
    return q, k, v, mods


def _joint_attention(layer: MoTLayer, q_v, k_v, v_v, q_a, k_a, v_a, mask, reserve: int,
                     attend: bool = True):
    """The two experts' joint attention (video tokens first, as ``MoTLayer.forward`` orders
    them) -> o (B, h, Nv + Na, hd) (None without ``attend``), and this layer's K/V with
    ``reserve`` zeroed action slots."""
    k = torch.cat([k_v, k_a], 2)  # (B, h, Nc, hd)
    v = torch.cat([v_v, v_a], 2)
    o = attention(torch.cat([q_v, q_a], 2), k, v, mask, layer.attn_impl) if attend else None
    return (o, *with_action_slots(k, v, reserve))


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
        ffn = ffn_gelu_epilogue if self.gelu_epilogue and dev.type == "cuda" else None
        side = self._stream(dev)
        main = torch.cuda.current_stream(dev) if side is not None else None

        def on_side():
            return torch.cuda.stream(side) if side is not None else contextlib.nullcontext()

        def wait(stream, other):
            if stream is not None:
                stream.wait_stream(other)

        Nv = xv.shape[1]
        ks, vs, cks, cvs = [], [], [], []
        # Tensors one stream made and the other read (the first xa, each layer's o, the side's
        # q/k/v) stay referenced until the final join: the caching allocator reuses a freed
        # block for its own stream's next tensor, which could be written while the other
        # stream's read of the old one is still pending.
        hold = [xa]
        wait(side, main)  # the inputs above
        last = len(m.layers) - 1
        for i, layer in enumerate(m.layers):
            ex_v, ex_a = layer.video, layer.action
            (ck_v, cv_v), cross_a = packed[i][0], packed[i][1:]
            ck_a, cv_a = cross_a[0] if cross_a else (None, None)
            with on_side():
                q_a, k_a, v_a, mods_a = self._qkv(ex_a, xa, mod_a)
            q_v, k_v, v_v, mods_v = self._qkv(ex_v, xv, mod_v)
            wait(main, side)
            # the last layer's attention and outputs feed no K/V: only its keys are kept
            o, k, v = self._attend(layer, q_v, k_v, v_v, q_a, k_a, v_a, mask, reserve, i < last)
            if after_layer is not None:
                after_layer(i, k, v)
            hold += [q_a, k_a, v_a]
            ks.append(k)
            vs.append(v)
            cks.append(ck_a)
            cvs.append(cv_a)
            if i == last:
                break
            wait(side, main)
            with on_side():
                xa = self._out(layer, ex_a, xa, o[:, :, Nv:], mods_a, ck_a, cv_a, ctx_mask,
                               ffn=ffn)
            xv = self._out(layer, ex_v, xv, o[:, :, :Nv], mods_v, ck_v, cv_v, ctx_mask, ffn=ffn)
            hold.append(o)
        wait(main, side)
        del hold
        n_ctx = (ks[0].shape[2] - reserve) if reserve else None
        return KVCache(ks, vs, cks, cvs, ctx_mask, dict(counts), n_ctx)
