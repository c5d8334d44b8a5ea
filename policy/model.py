"""UniWAM network: video DiT + action DiT coupled by mixture-of-transformers joint attention.

Each layer holds separate weights per expert (video, action): adaLN-modulated norms, QKV,
output projection, text/state cross-attention and FFN. The two experts meet in one joint
self-attention over the concatenated token sequence of a row, under the mask of report
eq. uniwam-mask (see :func:`build_mask`). Rows of both streams are packed along the batch
(eq. batch-packing, manipulation rows first); attention never crosses rows.

Per-token noise levels drive the adaLN modulation: the current observation, the learnable
tokens and a clean committed action prefix have sigma = 0, future video latents sigma_v, and
the noisy actions sigma_a (shared by the action and auxiliary dims of a vector).

Because current-frame and learnable tokens read neither future video nor actions, and are
clean, their per-layer keys/values are identical at every denoising step; :meth:`UniWAM.prefill`
computes them once and :meth:`UniWAM.action_step` runs only the action tokens against that cache.

Architecture variants (``ModelConfig.arch``; report: Comparison of Unified Architectures). All
share the video DiT, its per-stream learnable video tokens, the data and the auxiliary targets;
they differ in the action side only:

- ``"mixed"`` (d, UniWAM): one action DiT; per-stream action encoder, head and learnable action
  tokens; a row holds one stream's H action tokens.
- ``"unified"`` (a, pi0.5 / GR00T / FastWAM-like): one token per horizon step carries the
  concatenated [nav act | nav aux | manip act | manip aux] vector; one encoder, one head, one
  learnable action bank, one action DiT. Under joint sampling a row of a paired trajectory is
  supervised on both streams' dims; a row without a partner has the other stream's dims noised
  like the rest and masked out of the loss.
- ``"separate"`` (b): two action DiTs, one per stream (separate weights in every action layer,
  and separate action time embedding, positions and output modulation), sharing the video DiT.
- ``"concat"`` (c): both streams' action sequences in one row, ``[T_action^s | nav a_1..a_H |
  manip a_1..a_H]``, with per-stream encoders and heads and one action DiT; the two sequences
  attend to each other, causally in the horizon step (a token of step j reads both streams'
  tokens of steps <= j). A row still has the canvas of one stream (a paired sample gives a nav row
  and a manip row, each with both sequences supervised); the other stream's tokens are noised
  placeholders masked out of the loss when the window has no targets for it.

For ``"unified"`` and ``"concat"`` a row's action vector is the joint one of both streams
(:class:`ActionLayout`, ``joint=True``); the objective and the policy put a stream's vector into
it and take it back out with :meth:`ActionLayout.to_row` / :meth:`ActionLayout.from_row`.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import (
    MANIP_ACT_DIM,
    MANIP_AUX_DIM,
    NAV_ACT_DIM,
    NAV_AUX_DIM,
    STREAMS,
    UniWAMConfig,
)
from .text import TextEncoder

__all__ = ["UniWAM", "build_mask", "TokenType", "STREAM_DIMS", "KVCache", "pack_order",
           "ActionLayout", "action_layout", "ATTENTION_IMPLS", "attention", "with_action_slots"]

# Widths of the default configuration (``action_layout(cfg)`` gives those of any config).
STREAM_DIMS = {"nav": NAV_ACT_DIM + NAV_AUX_DIM, "manip": MANIP_ACT_DIM + MANIP_AUX_DIM}
ACT_DIMS = {"nav": NAV_ACT_DIM, "manip": MANIP_ACT_DIM}


@dataclass(frozen=True)
class ActionLayout:
    """Per-stream action vector ``[act | aux]`` of a config and the layout of a row's vector.

    ``aux_parts[s]`` lists the auxiliary groups in order as ``(name, width)``. With ``joint``
    (arch "unified" / "concat") every row carries ``[nav vector | manip vector]``.
    """

    act: dict
    aux_parts: dict
    joint: bool = False

    def aux(self, s: str) -> int:
        return sum(w for _, w in self.aux_parts[s])

    def dim(self, s: str) -> int:
        return self.act[s] + self.aux(s)

    def row_dim(self, s: str) -> int:
        return sum(self.dim(g) for g in STREAMS) if self.joint else self.dim(s)

    def offset(self, row: str, s: str) -> int | None:
        """Where stream ``s``'s vector starts in a row of stream ``row`` (None: not there)."""
        if not self.joint:
            return 0 if row == s else None
        return 0 if s == STREAMS[0] else self.dim(STREAMS[0])

    def to_row(self, s: str, x):
        """(..., dim_s) stream vector (tensor or array) -> (..., row_dim_s), zeros elsewhere."""
        if not self.joint:
            return x
        o, d = self.offset(s, s), self.dim(s)
        shape = (*x.shape[:-1], self.row_dim(s))
        if isinstance(x, torch.Tensor):
            out = x.new_zeros(shape)
        else:
            out = np.zeros(shape, x.dtype)
        out[..., o: o + d] = x
        return out

    def put(self, row: str, s: str, out, x):
        """Write stream ``s``'s (..., dim_s) vector ``x`` into its slice of ``out`` (..., row_dim)
        of a ``row``-stream row, in place (joint layouts: a row's partner stream)."""
        o = self.offset(row, s)
        if o is None:
            raise ValueError(f"a {row} row has no {s} slice in this layout")
        out[..., o: o + self.dim(s)] = x
        return out

    def get(self, row: str, s: str, y):
        """Stream ``s``'s (..., dim_s) slice of ``y`` (..., row_dim) of a ``row``-stream row (a
        view; joint layouts: a row's partner stream too)."""
        o = self.offset(row, s)
        if o is None:
            raise ValueError(f"a {row} row has no {s} slice in this layout")
        return y[..., o: o + self.dim(s)]

    def from_row(self, s: str, y):
        """(..., row_dim_s) -> the (..., dim_s) vector of stream ``s``."""
        return y if not self.joint else self.get(s, s, y)


def action_layout(cfg) -> ActionLayout:
    """The :class:`ActionLayout` of a ``UniWAMConfig`` or ``ModelConfig``."""
    m = getattr(cfg, "model", cfg)
    nav_aux = []
    if m.nav_aux_bbox:
        nav_aux.append(("bbox", 4))
    if m.nav_aux_map:
        nav_aux.append(("map_uv", 2))
    return ActionLayout(
        act={"nav": 2 if m.nav_action == "velocity" else NAV_ACT_DIM, "manip": MANIP_ACT_DIM},
        aux_parts={"nav": tuple(nav_aux), "manip": (("tracks", 4), ("vis", 2))},
        joint=m.arch in ("unified", "concat"),
    )


def _call(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return module(x)


def pack_order() -> tuple[str, str]:
    """Row order of a packed batch (report eq. batch-packing: manipulation rows first)."""
    return ("manip", "nav")


class TokenType:
    CUR = 0  # current-observation video tokens V_t
    TV = 1  # learnable video tokens of the row's stream
    FUT = 2  # future-frame video tokens
    TA = 3  # learnable action tokens of the row's stream
    ACT = 4  # action tokens a_1..a_H


def build_mask(
    q_type: torch.Tensor, q_idx: torch.Tensor, k_type: torch.Tensor, k_idx: torch.Tensor,
    causal: bool = True,
) -> torch.Tensor:
    """Boolean attention mask (Nq, Nk), True = may attend (report eq. uniwam-mask).

    - V_t reads V_t only (the current observation never reads future frames);
    - learnable tokens (both banks of the stream) read V_t and one another;
    - future-frame tokens read the whole visual sequence (V_t, video learnable tokens, future);
    - a_j reads V_t, the learnable tokens and a_k for k <= j (all a_k when ``causal`` is False).
    """
    T = TokenType
    qt, kt = q_type[:, None], k_type[None, :]
    learn_q = (qt == T.TV) | (qt == T.TA)
    learn_k = (kt == T.TV) | (kt == T.TA)
    cur_k = kt == T.CUR
    m = (qt == T.CUR) & cur_k
    m |= learn_q & (cur_k | learn_k)
    m |= (qt == T.FUT) & (cur_k | (kt == T.TV) | (kt == T.FUT))
    act_ok = (kt == T.ACT) & ((q_idx[:, None] >= k_idx[None, :]) if causal else True)
    m |= (qt == T.ACT) & (cur_k | learn_k | act_ok)
    return m


ATTENTION_IMPLS = ("sdpa", "flex")


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None,
              impl: str = "sdpa") -> torch.Tensor:
    """Masked attention: q (B, h, Nq, hd), k / v (B, h, Nk, hd), ``mask`` a bool tensor
    broadcastable to (B, h, Nq, Nk), True = may attend -> (B, h, Nq, hd).

    ``impl="sdpa"``: ``F.scaled_dot_product_attention`` (cuDNN / mem-efficient kernels on GPU).
    ``impl="flex"``: ``torch.nn.attention.flex_attention`` with the mask applied as a score_mod;
    under ``torch.compile`` it becomes one generated Triton kernel. For inference graphs only:
    uncompiled it runs an unfused reference implementation.
    """
    if impl == "sdpa":
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    if impl != "flex":
        raise ValueError(f"attention impl must be one of {ATTENTION_IMPLS}; got {impl!r}")
    from torch.nn.attention.flex_attention import flex_attention

    if q.device.type == "cpu":  # inductor's CPU flex template cannot take strided views
        q, k, v = q.contiguous(), k.contiguous(), v.contiguous()
    if mask is None:
        return flex_attention(q, k, v)
    B, h, Nq, _ = q.shape
    # index the two layouts the model uses directly (inductor's templates want the captured
    # buffer as it is, not a broadcast view): (Nq, Nk) layout masks, (B, 1, 1, Nk) key padding
    if mask.dim() == 2:
        def keep(b, hh, qi, ki):
            return mask[qi, ki]
    elif mask.dim() == 4 and mask.shape[1] == 1 and mask.shape[2] == 1:
        pad = mask[:, 0, 0]  # (B or 1, Nk)
        row = (lambda b: b) if pad.shape[0] == B else (lambda b: 0)

        def keep(b, hh, qi, ki):
            return pad[row(b), ki]
    else:
        m4 = mask.expand(B, h, Nq, k.shape[2]).contiguous()

        def keep(b, hh, qi, ki):
            return m4[b, hh, qi, ki]

    def score_mod(score, b, hh, qi, ki):
        return torch.where(keep(b, hh, qi, ki), score, -float("inf"))

    return flex_attention(q, k, v, score_mod=score_mod)


def _sinusoid(sigma: torch.Tensor, dim: int) -> torch.Tensor:
    """sigma (...) in [0, 1] -> (..., dim) sinusoidal embedding of 1000 * sigma."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=sigma.device) / half)
    ang = (sigma.float() * 1000.0)[..., None] * freqs  # (..., half)
    return torch.cat([ang.cos(), ang.sin()], -1)


class _TimeMod(nn.Module):
    """Per-token sigma -> (..., 6, D) adaLN modulation base (shared across layers, Wan-style)."""

    def __init__(self, freq_dim: int, dim: int):
        super().__init__()
        self.freq_dim = freq_dim
        self.embed = nn.Sequential(nn.Linear(freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        self.proj = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))

    def forward(self, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e = self.embed(_sinusoid(sigma, self.freq_dim).to(self.embed[0].weight.dtype))  # (B,N,D)
        return e, self.proj(e).unflatten(-1, (6, -1))  # (B, N, D), (B, N, 6, D)


class _RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.rms_norm(x, (x.shape[-1],), self.weight.to(x.dtype), self.eps)


class _Expert(nn.Module):
    """One expert's weights inside a MoT layer."""

    def __init__(self, dim: int, ffn: int, heads: int, head_dim: int, ctx_dim: int,
                 cross: bool, qk_norm: bool):
        super().__init__()
        A = heads * head_dim
        self.heads, self.head_dim = heads, head_dim
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(dim, 3 * A)
        self.q_norm = _RMSNorm(head_dim) if qk_norm else nn.Identity()
        self.k_norm = _RMSNorm(head_dim) if qk_norm else nn.Identity()
        self.o = nn.Linear(A, dim)
        self.cross = cross
        if cross:
            self.norm_x = nn.LayerNorm(dim, eps=1e-6)
            self.cq = nn.Linear(dim, A)
            self.ck = nn.Linear(ctx_dim, A)
            self.cv = nn.Linear(ctx_dim, A)
            self.co = nn.Linear(A, dim)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn), nn.GELU(approximate="tanh"),
                                 nn.Linear(ffn, dim))
        self.modulation = nn.Parameter(torch.randn(6, dim) / dim**0.5)

    def heads_split(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, A) -> (B, h, N, hd)
        return x.unflatten(-1, (self.heads, self.head_dim)).transpose(1, 2)

    def qkv_heads(self, h: torch.Tensor):
        q, k, v = self.qkv(h).chunk(3, -1)  # (B, N, A) each
        q = self.q_norm(self.heads_split(q))  # (B, h, N, hd)
        k = self.k_norm(self.heads_split(k))
        return q, k, self.heads_split(v)

    def ctx_kv(self, ctx: torch.Tensor):
        return self.heads_split(self.ck(ctx)), self.heads_split(self.cv(ctx))  # (B, h, Lc, hd)


def with_action_slots(k: torch.Tensor, v: torch.Tensor, reserve: int):
    """A layer's context K/V (B, h, Nc, hd) -> (B, h, Nc + reserve, hd) with the tail zeroed:
    the static-KV buffers whose action slots each step overwrites (unchanged for 0)."""
    if not reserve:
        return k, v
    tail = k.new_zeros(*k.shape[:2], reserve, k.shape[3])
    return torch.cat([k, tail], 2), torch.cat([v, tail], 2)


@dataclass
class KVCache:
    """Per-layer keys/values of the clean context (V_t, T_video^s, T_action^s) + cross-attn."""

    k: list[torch.Tensor]  # each (B, h, Nc, hd)
    v: list[torch.Tensor]
    ck: list[torch.Tensor | None]  # action expert cross-attn keys (B, h, Lc, hd)
    cv: list[torch.Tensor | None]
    ctx_mask: torch.Tensor  # (B, 1, 1, Lc) bool
    counts: dict[str, int]
    # Static-KV mode (``prefill(reserve=Na)``): k/v are (B, h, n_ctx + Na, hd) buffers whose
    # tail the action step overwrites in place, so no step concatenates the context again.
    n_ctx: int | None = None


class MoTLayer(nn.Module):
    """One mixture-of-transformers layer: the video expert and the action expert (arch
    "separate": one action expert per stream, ``action["nav"]`` / ``action["manip"]``)."""

    def __init__(self, cfg: UniWAMConfig):
        super().__init__()
        m = cfg.model
        ctx = m.text_dim
        self.video = _Expert(m.video_dim, m.video_ffn, m.heads, m.head_dim, ctx, True, m.qk_norm)

        def action_expert():
            return _Expert(m.action_dim, m.action_ffn, m.heads, m.head_dim, ctx,
                           m.action_cross_attn, m.qk_norm)

        if m.arch == "separate":
            self.action = nn.ModuleDict({s: action_expert() for s in STREAMS})
        else:
            self.action = action_expert()
        self.attn_impl = "sdpa"  # see :func:`attention`; set through UniWAM.attention_impl

    def action_groups(self, rows: dict | None) -> list:
        """[(expert, row range or None = all rows)] for the action tokens of a packed batch."""
        if not isinstance(self.action, nn.ModuleDict):
            return [(self.action, None)]
        if rows is None:
            raise ValueError("arch 'separate' needs the per-stream row counts (rows=counts)")
        out, off = [], 0
        for s in pack_order():
            n = rows.get(s, 0)
            if n:
                out.append((self.action[s], slice(off, off + n)))
            off += n
        return out

    @property
    def action_cross(self) -> bool:
        ex = self.action
        return next(iter(ex.values())).cross if isinstance(ex, nn.ModuleDict) else ex.cross

    def action_ctx_kv(self, ctx: torch.Tensor, rows: dict | None = None):
        """Cross-attention keys/values of the action expert(s) for the context, or None."""
        if not self.action_cross:
            return None
        groups = self.action_groups(rows)
        if len(groups) == 1 and groups[0][1] is None:
            return groups[0][0].ctx_kv(ctx)
        kv = [ex.ctx_kv(ctx[sl]) for ex, sl in groups]
        return torch.cat([k for k, _ in kv], 0), torch.cat([v for _, v in kv], 0)

    @staticmethod
    def _mods(ex: _Expert, mod: torch.Tensor):
        """adaLN base (B, N, 6, D) plus the expert's own -> (shift, scale) of the first norm and
        (gate, shift, scale, gate) of the attention output and second norm, each (B, N, D)."""
        sh1, sc1, g1, sh2, sc2, g2 = (mod + ex.modulation).unbind(2)
        return (sh1, sc1), (g1, sh2, sc2, g2)

    @staticmethod
    def _pre(ex: _Expert, x: torch.Tensor, mod: torch.Tensor):
        (sh1, sc1), post = MoTLayer._mods(ex, mod)
        return ex.norm1(x) * (1 + sc1) + sh1, post

    def _post(self, ex: _Expert, x, attn_o, mods, ck, cv, ctx_mask, ffn=None):
        """The expert's output projection, cross-attention and FFN after the joint attention;
        ``ffn(ex, h)`` replaces ``ex.ffn(h)`` (the same function computed another way)."""
        g1, sh2, sc2, g2 = mods
        B, h, N, hd = attn_o.shape
        x = x + g1 * ex.o(attn_o.transpose(1, 2).reshape(B, N, h * hd))
        if ex.cross:
            q = ex.heads_split(ex.cq(ex.norm_x(x)))  # (B, h, N, hd)
            c = attention(q, ck, cv, ctx_mask, self.attn_impl)  # (B, h, N, hd)
            x = x + ex.co(c.transpose(1, 2).reshape(B, N, h * hd))
        h = ex.norm2(x) * (1 + sc2) + sh2
        x = x + g2 * (ex.ffn(h) if ffn is None else ffn(ex, h))
        return x

    def forward(self, xv, xa, mod_v, mod_a, ctx, ctx_mask, mask, past=None, ctx_a_kv=None,
                rows=None, kv_at=None, ctx_v_kv=None):
        """Joint step. xv (B, Nv, Dv) or None, xa (B, Na, Da) or None.

        ``past`` = (k, v) (B, h, Np, hd) of already-computed context tokens placed *before* the
        keys of this call. With ``kv_at`` = Np, ``past`` is instead a (B, h, Np + N, hd) buffer
        pair and this call's keys/values are written into its tail in place. ``rows`` =
        {stream: B_s} routes action rows to their expert (arch "separate" only). ``ctx_a_kv`` /
        ``ctx_v_kv``: the action / video expert's cross-attention keys and values of ``ctx``,
        each (B, h, Lc, hd), where already computed. Returns (xv, xa, k_all, v_all).
        """
        qs, ks, vs, parts = [], [], [], []
        if past is not None and kv_at is None:
            ks.append(past[0])
            vs.append(past[1])
        todo = []
        if xv is not None:
            todo.append(("v", xv, mod_v, [(self.video, None)]))
        if xa is not None:
            todo.append(("a", xa, mod_a, self.action_groups(rows)))
        for name, x, mod, groups in todo:
            gq, gk, gv, gm = [], [], [], []
            for ex, sl in groups:
                xs, ms = (x, mod) if sl is None else (x[sl], mod[sl])
                h, md = self._pre(ex, xs, mod=ms)
                q, k, v = ex.qkv_heads(h)  # (B, h, N, hd)
                gq.append(q)
                gk.append(k)
                gv.append(v)
                gm.append(md)
            qs.append(gq[0] if len(gq) == 1 else torch.cat(gq, 0))
            ks.append(gk[0] if len(gk) == 1 else torch.cat(gk, 0))
            vs.append(gv[0] if len(gv) == 1 else torch.cat(gv, 0))
            parts.append((name, x, x.shape[1], groups, gm))
        q = torch.cat(qs, 2) if len(qs) > 1 else qs[0]  # (B, h, Nq, hd)
        k = torch.cat(ks, 2) if len(ks) > 1 else ks[0]  # (B, h, Nk, hd)
        v = torch.cat(vs, 2) if len(vs) > 1 else vs[0]
        if kv_at is not None:  # static KV: overwrite the buffers' tail, attend over all of it
            past[0][:, :, kv_at:].copy_(k)
            past[1][:, :, kv_at:].copy_(v)
            k, v = past
        o = attention(q, k, v, mask, self.attn_impl)  # (B, h, Nq, hd)
        out = {"v": None, "a": None}
        off = 0
        for name, x, n, groups, gm in parts:
            res = []
            for (ex, sl), md in zip(groups, gm, strict=True):
                rs = slice(None) if sl is None else sl
                if name == "v":
                    ck, cv = ctx_v_kv if ctx_v_kv is not None else ex.ctx_kv(ctx)
                elif ex.cross:
                    if ctx_a_kv is not None:
                        ck, cv = ctx_a_kv if sl is None else (ctx_a_kv[0][sl], ctx_a_kv[1][sl])
                    else:
                        ck, cv = ex.ctx_kv(ctx if sl is None else ctx[sl])
                else:
                    ck = cv = None
                xs = x if sl is None else x[sl]
                cm = ctx_mask if sl is None else ctx_mask[sl]
                res.append(self._post(ex, xs, o[rs, :, off: off + n], md, ck, cv, cm))
            out[name] = res[0] if len(res) == 1 else torch.cat(res, 0)
            off += n
        return out["v"], out["a"], k, v


class UniWAM(nn.Module):
    def __init__(self, cfg: UniWAMConfig):
        super().__init__()
        self.cfg = cfg
        m, t = cfg.model, cfg.tokenizer
        C, p = t.latent_channels, m.patch
        self.arch = m.arch
        self.layout = action_layout(cfg)
        lay = self.layout
        self.patch_dim = C * p * p
        self.n_tok = cfg.tokens_per_latent
        self.n_lat = t.n_latents
        # --- video DiT I/O
        self.video_in = nn.Linear(self.patch_dim, m.video_dim)
        self.video_frame_pos = nn.Parameter(torch.randn(self.n_lat, m.video_dim) * 0.02)
        self.video_space_pos = nn.Parameter(torch.randn(self.n_tok, m.video_dim) * 0.02)
        self.video_time = _TimeMod(m.time_freq_dim, m.video_dim)
        self.video_out_norm = nn.LayerNorm(m.video_dim, elementwise_affine=False, eps=1e-6)
        self.video_out_mod = nn.Parameter(torch.randn(2, m.video_dim) / m.video_dim**0.5)
        self.video_out = nn.Linear(m.video_dim, self.patch_dim)
        # --- action DiT I/O: stream-specific linear encoders / heads (arch "unified": one of
        # each over the joint vector)
        io = ({"unified": lay.row_dim("nav")} if self.arch == "unified"
              else {s: lay.dim(s) for s in STREAMS})
        self.action_enc = nn.ModuleDict({k: nn.Linear(d, m.action_dim) for k, d in io.items()})
        self.action_head = nn.ModuleDict({k: nn.Linear(m.action_dim, d) for k, d in io.items()})
        sep = self.arch == "separate"  # one action DiT per stream: its own time MLP, positions,
        # output modulation (below) and layer experts (MoTLayer)

        def pos():
            return nn.Parameter(torch.randn(m.horizon, m.action_dim) * 0.02)

        def time_mod():
            return _TimeMod(m.time_freq_dim, m.action_dim)

        def out_mod():
            return nn.Parameter(torch.randn(2, m.action_dim) / m.action_dim**0.5)

        self.action_pos = nn.ParameterDict({s: pos() for s in STREAMS}) if sep else pos()
        self.action_time = nn.ModuleDict({s: time_mod() for s in STREAMS}) if sep else time_mod()
        self.action_out_norm = nn.LayerNorm(m.action_dim, elementwise_affine=False, eps=1e-6)
        self.action_out_mod = (nn.ParameterDict({s: out_mod() for s in STREAMS}) if sep
                               else out_mod())
        # --- four learnable token banks (arch "unified": one action bank, nothing to tell apart)
        n = m.n_learnable
        self.learn_video = nn.ParameterDict(
            {s: nn.Parameter(torch.randn(n, m.video_dim) * 0.02) for s in STREAMS})
        banks = ("unified",) if self.arch == "unified" else STREAMS
        self.learn_action = nn.ParameterDict(
            {s: nn.Parameter(torch.randn(n, m.action_dim) * 0.02) for s in banks})
        # --- conditioning: text by cross-attention, state as one context token
        self.text = TextEncoder(m.text_encoder, m.text_vocab, m.text_len, m.text_dim)
        self.state_in = nn.Linear(m.state_dim, m.text_dim)
        self.layers = nn.ModuleList([MoTLayer(cfg) for _ in range(m.layers)])
        self._init()

    def _init(self) -> None:
        for mod in self.modules():
            if isinstance(mod, nn.Linear):
                nn.init.xavier_uniform_(mod.weight)
                if mod.bias is not None:
                    nn.init.zeros_(mod.bias)
        for k in self.action_head:  # small output heads: start near zero velocity
            nn.init.normal_(self.action_head[k].weight, std=1e-3)
        nn.init.normal_(self.video_out.weight, std=1e-3)

    # --- helpers --------------------------------------------------------------------------
    def patchify(self, z: torch.Tensor) -> torch.Tensor:
        """(B, C, L, h, w) -> (B, L * n_tok, C*p*p)."""
        p = self.cfg.model.patch
        B, C, L, h, w = z.shape
        z = z.reshape(B, C, L, h // p, p, w // p, p).permute(0, 2, 3, 5, 1, 4, 6)
        return z.reshape(B, L * (h // p) * (w // p), C * p * p)

    def unpatchify(self, x: torch.Tensor, L: int) -> torch.Tensor:
        """(B, L * n_tok, C*p*p) -> (B, C, L, h, w)."""
        p = self.cfg.model.patch
        C = self.cfg.tokenizer.latent_channels
        lh, lw = self.cfg.tokenizer.latent_hw
        B = x.shape[0]
        x = x.reshape(B, L, lh // p, lw // p, C, p, p).permute(0, 4, 1, 2, 5, 3, 6)
        return x.reshape(B, C, L, lh, lw)

    def _embed_video(self, z: torch.Tensor, frame0: int) -> torch.Tensor:
        L = z.shape[2]
        x = self.video_in(self.patchify(z))  # (B, L*n_tok, Dv)
        pos = (self.video_frame_pos[frame0: frame0 + L, None] + self.video_space_pos[None])
        return x + pos.reshape(1, L * self.n_tok, -1)

    def context(self, text_ids: torch.Tensor, text_mask: torch.Tensor, state: torch.Tensor,
                state_valid: torch.Tensor):
        """-> ctx (B, Lt+1, text_dim), ctx_mask (B, 1, 1, Lt+1) bool."""
        txt = self.text(text_ids)  # (B, Lt, Dt)
        st = self.state_in(state)[:, None]  # (B, 1, Dt)
        ctx = torch.cat([txt, st], 1)
        mask = torch.cat([text_mask, state_valid[:, None].bool()], 1)  # (B, Lt+1)
        return ctx, mask[:, None, None]

    @staticmethod
    def _row_groups(counts) -> list[tuple[str, slice]]:
        out, off = [], 0
        for s in pack_order():
            n = counts.get(s, 0)
            if n:
                out.append((s, slice(off, off + n)))
            off += n
        return out

    def _learn(self, bank: nn.ParameterDict, counts: dict[str, int]) -> torch.Tensor:
        rows = [bank[s if s in bank else "unified"].expand(counts[s], -1, -1)
                for s in pack_order() if counts.get(s, 0)]
        return torch.cat(rows, 0)  # (B, n_learn, D)

    def _tok_sigma(self, act_sigma: torch.Tensor) -> torch.Tensor:
        """(B, H) per-step action sigma -> (B, Na) per action token."""
        return torch.cat([act_sigma, act_sigma], 1) if self.arch == "concat" else act_sigma

    def action_tokens(self, H: int) -> int:
        """Action tokens per row for horizon H (the static-KV slots a step writes)."""
        return 2 * H if self.arch == "concat" else H

    def _act_index(self, H: int) -> list[int]:
        """Horizon step of every action token of a row (arch "concat": nav steps, manip steps)."""
        idx = list(range(H))
        return idx + idx if self.arch == "concat" else idx

    def _action_time(self, sigma: torch.Tensor, counts) -> tuple[torch.Tensor, torch.Tensor]:
        if self.arch != "separate":
            return self.action_time(sigma)
        parts = [self.action_time[s](sigma[sl]) for s, sl in self._row_groups(counts)]
        return torch.cat([e for e, _ in parts], 0), torch.cat([m for _, m in parts], 0)

    def _encode_actions(self, actions: dict[str, torch.Tensor], counts,
                        linear=None) -> torch.Tensor:
        """{stream: (B_s, H, row_dim_s)} -> (B, Na, Da) action tokens (Na = H, or 2H concat).
        ``linear(module, x)``, if given, stands in for ``module(x)`` on the encoders."""
        enc = self.action_enc
        lin = linear or _call
        dt = next(iter(enc.values())).weight.dtype
        if self.arch == "mixed":
            rows = [lin(enc[s], actions[s].to(dt)) for s in pack_order() if counts.get(s, 0)]
            return torch.cat(rows, 0) + self.action_pos[: rows[0].shape[1]]  # (B, H, Da)
        rows = []
        for s, _ in self._row_groups(counts):
            x = actions[s].to(dt)
            H = x.shape[1]
            if self.arch == "unified":
                rows.append(lin(enc["unified"], x) + self.action_pos[:H])
            elif self.arch == "separate":
                rows.append(lin(enc[s], x) + self.action_pos[s][:H])
            else:  # concat: [nav a_1..a_H | manip a_1..a_H], both at their step's position
                o = self.layout.dim("nav")
                rows.append(torch.cat([lin(enc["nav"], x[..., :o]) + self.action_pos[:H],
                                       lin(enc["manip"], x[..., o:]) + self.action_pos[:H]], 1))
        return torch.cat(rows, 0)

    def _decode_actions(self, xa: torch.Tensor, emb: torch.Tensor, counts, linear=None) -> dict:
        """``linear(module, x)``, if given, stands in for ``module(x)`` on the heads."""
        lin = linear or _call
        if self.arch == "separate":
            hs = []
            for s, sl in self._row_groups(counts):
                sh, sc = (self.action_out_mod[s][None, None] + emb[sl][:, :, None]).unbind(2)
                hs.append(self.action_out_norm(xa[sl]) * (1 + sc) + sh)
            h = torch.cat(hs, 0)
        else:
            sh, sc = (self.action_out_mod[None, None] + emb[:, :, None]).unbind(2)
            h = self.action_out_norm(xa) * (1 + sc) + sh  # (B, Na, Da)
        out = {}
        head = self.action_head
        for s, sl in self._row_groups(counts):
            if self.arch == "unified":
                out[s] = lin(head["unified"], h[sl])  # (B_s, H, row_dim)
            elif self.arch == "concat":
                H = h.shape[1] // 2
                out[s] = torch.cat([lin(head["nav"], h[sl, :H]), lin(head["manip"], h[sl, H:])],
                                   -1)
            else:
                out[s] = lin(head[s], h[sl])  # (B_s, H, dim_s)
        return out

    def _mask(self, key: tuple, dev: torch.device) -> torch.Tensor:
        """Masks are built once per layout and device (CUDA-graph capture safe after warmup)."""
        full_key = key + (str(dev),)
        cache = self.__dict__.setdefault("_mask_cache", {})
        if full_key not in cache:
            T, n, causal = TokenType, self.cfg.model.n_learnable, self.cfg.model.causal_actions
            if key[0] == "full":
                ty, ix = self._types(key[1], key[2])
                m = build_mask(ty, ix, ty, ix, causal)
            elif key[0] == "prefill":
                ty = torch.tensor([T.CUR] * self.n_tok + [T.TV] * n + [T.TA] * n)
                ix = torch.zeros_like(ty)
                m = build_mask(ty, ix, ty, ix, causal)
            else:  # action tokens against the cached context (all readable) + themselves
                Nc, H = key[1], key[2]
                idx = torch.tensor(self._act_index(H))
                Na = len(idx)
                own = (idx[:, None] >= idx[None, :]) if causal else torch.ones(Na, Na, dtype=bool)
                m = torch.cat([torch.ones(Na, Nc, dtype=torch.bool), own], 1)
            cache[full_key] = m.to(dev)
        return cache[full_key]

    def _types(self, n_fut: int, H: int, with_cur_learn: bool = True):
        n, T = self.cfg.model.n_learnable, TokenType
        ty, ix = [], []
        if with_cur_learn:
            ty += [T.CUR] * self.n_tok + [T.TV] * n
            ix += [0] * (self.n_tok + n)
        ty += [T.FUT] * (n_fut * self.n_tok)
        ix += [0] * (n_fut * self.n_tok)
        if with_cur_learn:
            ty += [T.TA] * n
            ix += [0] * n
        act = self._act_index(H)
        ty += [T.ACT] * len(act)
        ix += act
        return torch.tensor(ty), torch.tensor(ix)

    def _rows(self, counts):
        """What MoTLayer needs to route action rows (arch "separate" only)."""
        return counts if self.arch == "separate" else None

    # --- full (uncached) forward: training and reference inference ---------------------------
    def forward(
        self,
        counts: dict[str, int],
        lat_cur: torch.Tensor,  # (B, C, 1, h, w) clean current latent
        actions: dict[str, torch.Tensor],  # stream -> (B_s, H, row_dim_s) noisy (prefix clean)
        act_sigma: torch.Tensor,  # (B, H) per-step action sigma (0 on a clean prefix)
        text_ids: torch.Tensor,  # (B, Lt)
        text_mask: torch.Tensor,  # (B, Lt)
        state: torch.Tensor,  # (B, state_dim)
        state_valid: torch.Tensor,  # (B,)
        lat_fut: torch.Tensor | None = None,  # (B, C, Lf, h, w) noisy future latents
        sigma_v: torch.Tensor | None = None,  # (B,)
    ) -> tuple[torch.Tensor | None, dict[str, torch.Tensor]]:
        """-> (video velocity (B, C, Lf, h, w) or None, {stream: velocity (B_s, H, row_dim_s)})."""
        B = lat_cur.shape[0]
        dev = lat_cur.device
        n = self.cfg.model.n_learnable
        ctx, ctx_mask = self.context(text_ids, text_mask, state, state_valid)
        xv = [self._embed_video(lat_cur, 0), self._learn(self.learn_video, counts)]
        sv = [torch.zeros(B, self.n_tok + n, device=dev)]
        n_fut = 0
        if lat_fut is not None:
            n_fut = lat_fut.shape[2]
            xv.append(self._embed_video(lat_fut, 1))
            sv.append(sigma_v[:, None].expand(B, n_fut * self.n_tok))
        xv = torch.cat(xv, 1)  # (B, Nv, Dv)
        sv = torch.cat(sv, 1)  # (B, Nv)
        xa_act = self._encode_actions(actions, counts)  # (B, Na, Da)
        H = act_sigma.shape[1]
        xa = torch.cat([self._learn(self.learn_action, counts), xa_act], 1)  # (B, n+Na, Da)
        sa = torch.cat([torch.zeros(B, n, device=dev), self._tok_sigma(act_sigma)], 1)
        _, mod_v = self.video_time(sv)
        emb_a, mod_a = self._action_time(sa, counts)
        mask = self._mask(("full", n_fut, H), dev)
        rows = self._rows(counts)
        for layer in self.layers:
            xv, xa, _, _ = layer(xv, xa, mod_v, mod_a, ctx, ctx_mask, mask, rows=rows)
        vel = self._decode_actions(xa[:, n:], emb_a[:, n:], counts)
        vid = None
        if lat_fut is not None:
            emb_v, _ = self.video_time(sv[:, -n_fut * self.n_tok:])
            sh, sc = (self.video_out_mod[None, None] + emb_v[:, :, None]).unbind(2)
            hv = self.video_out_norm(xv[:, -n_fut * self.n_tok:]) * (1 + sc) + sh
            vid = self.unpatchify(self.video_out(hv), n_fut)
        return vid, vel

    # --- cached inference --------------------------------------------------------------------
    def context_kv_linears(self) -> list[nn.Linear]:
        """The projections of the context (text + state tokens) to cross-attention keys and
        values, in the order :meth:`pack_context_kv` stacks them: per layer the video expert's
        ``ck``, ``cv``, then the action expert's where it has cross-attention (arch "separate"
        routes rows to two action experts, so its action projections stay per layer)."""
        out = []
        for layer in self.layers:
            out += [layer.video.ck, layer.video.cv]
            if self.arch != "separate" and layer.action_cross:
                out += [layer.action.ck, layer.action.cv]
        return out

    @torch.no_grad()
    def pack_context_kv(self, out: tuple[torch.Tensor, torch.Tensor] | None = None):
        """Every layer's context K/V projections stacked into one linear map, so that the
        prefill computes them all in one GEMM instead of 2-4 small ones a layer (each a kernel
        of fixed cost that far exceeds its weight streaming at Lc = Lt + 1 tokens a row).

        -> (weight (N, text_dim), bias (N,)), N = layers x (2 or 4) x heads x head_dim; a copy
        of those weights (the paper preset: 377M parameters, 755 MB in bf16), so pass ``out``,
        a pair of that shape, to refresh it in place after the model's weights changed."""
        lins = self.context_kv_linears()
        w = torch.cat([lin.weight for lin in lins], 0, out=None if out is None else out[0])
        b = torch.cat([lin.bias for lin in lins], 0, out=None if out is None else out[1])
        return w, b

    def _layer_context_kv(self, ctx: torch.Tensor, packed) -> list[list[tuple]]:
        """ctx (B, Lc, text_dim) through :meth:`pack_context_kv`'s map -> per layer
        [(ck, cv) of the video expert, then of the action expert where packed], each
        (B, h, Lc, hd), views of the one GEMM's output."""
        w, b = packed
        per = len(self.context_kv_linears()) // len(self.layers)
        A = self.cfg.model.heads * self.cfg.model.head_dim
        if w.shape != (len(self.layers) * per * A, ctx.shape[-1]) or b.shape != w.shape[:1]:
            raise ValueError(f"packed context K/V weights must be ({len(self.layers) * per * A}, "
                             f"{ctx.shape[-1]}) and ({len(self.layers) * per * A},) (see "
                             f"pack_context_kv), got {tuple(w.shape)} and {tuple(b.shape)}")
        y = F.linear(ctx, w, b)  # (B, Lc, layers * per * A)
        ex = self.layers[0].video
        out = []
        for i in range(len(self.layers)):
            kv = [ex.heads_split(y[..., (i * per + j) * A: (i * per + j + 1) * A])
                  for j in range(per)]  # each (B, h, Lc, hd)
            out.append([(kv[j], kv[j + 1]) for j in range(0, per, 2)])
        return out

    def prefill_inputs(self, counts, lat_cur, text_ids, text_mask, state, state_valid,
                       ctx_kv=None):
        """What the prefill's first layer reads: ctx (B, Lc, text_dim) and ctx_mask
        (B, 1, 1, Lc); xv (B, n_tok + n, Dv), V_t then the learnable video tokens; xa (B, n, Da),
        the learnable action tokens, or None where n = 0; their adaLN bases mod_v / mod_a
        (sigma 0: every token's row is the same); and with ``ctx_kv`` every layer's context K/V
        (:meth:`_layer_context_kv`), else None."""
        B = lat_cur.shape[0]
        dev = lat_cur.device
        n = self.cfg.model.n_learnable
        ctx, ctx_mask = self.context(text_ids, text_mask, state, state_valid)
        packed = None if ctx_kv is None else self._layer_context_kv(ctx, ctx_kv)
        xv = torch.cat([self._embed_video(lat_cur, 0), self._learn(self.learn_video, counts)], 1)
        xa = self._learn(self.learn_action, counts) if n else None  # (B, n, Da)
        _, mod_v = self.video_time(torch.zeros(B, xv.shape[1], device=dev))
        mod_a = self._action_time(torch.zeros(B, n, device=dev), counts)[1] if n else None
        return ctx, ctx_mask, xv, xa, mod_v, mod_a, packed

    @torch.no_grad()
    def prefill(self, counts, lat_cur, text_ids, text_mask, state, state_valid,
                reserve: int = 0, ctx_kv: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> KVCache:
        """Run V_t and the learnable tokens through every layer once; keep their K/V.

        ``reserve`` = Na > 0 allocates Na action slots after the context in every layer's K/V
        (static-KV mode, shapes fixed for CUDA graphs); ``action_step`` then writes there.
        ``ctx_kv``: the weights of :meth:`pack_context_kv`, to compute all layers' context K/V
        in one GEMM (the same values)."""
        ctx, ctx_mask, xv, xa, mod_v, mod_a, packed = self.prefill_inputs(
            counts, lat_cur, text_ids, text_mask, state, state_valid, ctx_kv)
        mask = self._mask(("prefill",), lat_cur.device)
        rows = self._rows(counts)
        ks, vs, cks, cvs = [], [], [], []
        for i, layer in enumerate(self.layers):
            ckv = None if packed is None else packed[i][0]
            if packed is not None and len(packed[i]) > 1:
                cka = packed[i][1]
            else:
                cka = layer.action_ctx_kv(ctx, rows)
            xv, xa, k, v = layer(xv, xa, mod_v, mod_a, ctx, ctx_mask, mask, ctx_a_kv=cka,
                                 rows=rows, ctx_v_kv=ckv)
            k, v = with_action_slots(k, v, reserve)
            ks.append(k)
            vs.append(v)
            cks.append(None if cka is None else cka[0])
            cvs.append(None if cka is None else cka[1])
        n_ctx = (ks[0].shape[2] - reserve) if reserve else None
        return KVCache(ks, vs, cks, cvs, ctx_mask, dict(counts), n_ctx)

    def action_step(self, cache: KVCache, actions: dict[str, torch.Tensor],
                    act_sigma: torch.Tensor) -> dict[str, torch.Tensor]:
        """One denoiser evaluation of the action tokens against the cached context."""
        counts = cache.counts
        xa = self._encode_actions(actions, counts)  # (B, Na, Da)
        H = act_sigma.shape[1]
        emb_a, mod_a = self._action_time(self._tok_sigma(act_sigma), counts)  # (B, Na, ...)
        Nc = cache.k[0].shape[2] if cache.n_ctx is None else cache.n_ctx
        if cache.n_ctx is not None and cache.k[0].shape[2] != Nc + xa.shape[1]:
            raise ValueError(f"static KV cache has {cache.k[0].shape[2] - Nc} action slots, "
                             f"this step has {xa.shape[1]} action tokens")
        mask = self._mask(("step", Nc, H), xa.device)
        rows = self._rows(counts)
        for i, layer in enumerate(self.layers):
            ckv = (cache.ck[i], cache.cv[i]) if cache.ck[i] is not None else None
            _, xa, _, _ = layer(None, xa, None, mod_a, None, cache.ctx_mask, mask,
                                past=(cache.k[i], cache.v[i]), ctx_a_kv=ckv, rows=rows,
                                kv_at=cache.n_ctx)
        return self._decode_actions(xa, emb_a, counts)

    @contextlib.contextmanager
    def attention_impl(self, impl: str):
        """Run every layer's attention through :func:`attention` ``impl`` inside the block
        (torch.compile guards on it, so graphs traced under one impl are not reused for the
        other)."""
        if impl not in ATTENTION_IMPLS:
            raise ValueError(f"attention impl must be one of {ATTENTION_IMPLS}; got {impl!r}")
        before = [layer.attn_impl for layer in self.layers]
        for layer in self.layers:
            layer.attn_impl = impl
        try:
            yield self
        finally:
            for layer, b in zip(self.layers, before, strict=True):
                layer.attn_impl = b

    def param_counts(self) -> dict[str, int]:
        """Parameter counts: total, video expert layers, action expert layers (all action DiTs),
        ``action_dits`` (how many action DiTs), ``other`` (I/O, embeddings, text, tokens)."""
        tot = sum(p.numel() for p in self.parameters())
        vid = sum(p.numel() for layer in self.layers for p in layer.video.parameters())
        act = sum(p.numel() for layer in self.layers for p in layer.action.parameters())
        n_dits = len(self.layers[0].action) if self.arch == "separate" else 1
        return {"total": tot, "video_expert": vid, "action_expert": act,
                "other": tot - vid - act, "action_dits": n_dits}
