"""The training objective (report eq. uniwam-objective) on a collated batch.

The batch holds each stream's targets in its own layout (``target_<s>`` (B_s, H, dim_s), see
``uniwam_policy.data.collate``). For the joint-row architectures ("unified", "concat") a row's
vector is the joint ``[nav | manip]`` one: the stream's targets go into its slice, and the other
stream's slice holds that stream's targets of the same trajectory and frame where joint sampling
paired the row (``partner_target_<s>``); without a partner they are zero targets, noised like the
rest and masked out of the loss (a row of one stream supervises only that stream). Each group loss ``<s>_act`` / ``<s>_aux`` reads the
dims of stream s in every row that carries them; rows without valid supervision do not count.
Ablations that remove auxiliary dims (``nav_aux_bbox`` / ``nav_aux_map`` False) change the
width of ``<s>_aux``; with no nav aux dim left ``nav_aux`` is exactly 0.
"""

from __future__ import annotations

import torch

from .config import MANIP_ACT_DIM, NAV_ACT_DIM, STREAMS, UniWAMConfig, other_stream
from .flow import group_loss, sample_prefix_len, sample_sigma
from .model import UniWAM, pack_order
from .tokenizer import frames_to_float

__all__ = ["training_losses", "encode_batch_video", "draw_noise", "noised_inputs", "group_losses", "ACT_SPLIT"]

ACT_SPLIT = {"nav": NAV_ACT_DIM, "manip": MANIP_ACT_DIM}  # default config (see model.layout)


@torch.no_grad()
def encode_batch_video(tokenizer, frames_u8: torch.Tensor, cfg: UniWAMConfig) -> torch.Tensor:
    """uint8 (B, n_frames, H, W, 3) -> latents (B, C, n_latents, h, w) with the frozen tokenizer."""
    x = frames_to_float(frames_u8, cfg.tokenizer.canvas_hw)  # (B, n_frames, 3, H, W)
    return tokenizer.encode(x)


def draw_noise(cfg: UniWAMConfig, counts: dict[str, int], generator: torch.Generator) -> dict:
    """Every random draw of one training step for a batch of ``counts`` rows, in a fixed order.

    ``sig_v`` (B,) video noise level, ``eps_v`` (B, C, Lf, h, w), ``sig_a`` (B,) action level
    (shared by the act and aux dims of a vector), ``P`` (B,) committed-prefix length, and
    ``eps_<s>`` (B_s, H, row_dim) per present stream, rows packed in ``pack_order``. Distributed
    training draws these once for the global batch and slices each rank's rows.
    """
    from .model import action_layout

    tc, t = cfg.train, cfg.tokenizer
    B = sum(counts.values())
    lh, lw = t.latent_hw
    lay = action_layout(cfg)
    out = {"sig_v": sample_sigma(B, tc.sigma_k, generator)}
    out["eps_v"] = torch.randn((B, t.latent_channels, t.n_latents - 1, lh, lw), generator=generator)
    out["sig_a"] = sample_sigma(B, tc.sigma_k, generator)
    out["P"] = sample_prefix_len(B, tc.p_prefix, tc.prefix_min, tc.prefix_max, generator)
    for s in pack_order():
        if counts.get(s, 0):
            out[f"eps_{s}"] = torch.randn((counts[s], cfg.model.horizon, lay.row_dim(s)), generator=generator)
    return out


def noised_inputs(lay, batch: dict, x_fut: torch.Tensor, noise: dict, device):
    """Flow-matching inputs and targets from clean latents/actions and ``noise`` (``draw_noise``).

    -> ``noisy_fut`` and ``v_star_v`` (B, C, Lf, h, w); ``tok_sig`` (B, H) per-token action level
    (0 on the clean committed prefix); per stream ``noisy[s]`` (present streams only),
    ``vstar[s]`` and ``valid[s]`` (B_s, H, row_dim; the prefix excluded from ``valid``).
    """
    counts = batch["counts"]
    B = sum(counts.values())
    sig_v = noise["sig_v"].to(device)
    eps_v = noise["eps_v"].to(device)
    sv = sig_v.view(B, 1, 1, 1, 1)
    noisy_fut = (1 - sv) * x_fut + sv * eps_v  # current observation stays clean (not in x_fut)
    v_star_v = eps_v - x_fut
    sig_a = noise["sig_a"].to(device)
    P = noise["P"].to(device)
    H = batch[f"target_{pack_order()[0]}"].shape[1]
    is_prefix = torch.arange(H, device=device)[None] < P[:, None]  # (B, H)
    tok_sig = torch.where(is_prefix, torch.zeros_like(sig_a)[:, None], sig_a[:, None])
    noisy, vstar, valid = {}, {}, {}
    off = 0
    for s in pack_order():
        n = counts.get(s, 0)
        x = lay.to_row(s, batch[f"target_{s}"].to(device))  # (B_s, H, row_dim)
        v = lay.to_row(s, batch[f"valid_{s}"].to(device))
        if f"partner_target_{s}" in batch:  # joint sampling: the row's other stream is supervised
            o = other_stream(s)
            lay.put(s, o, x, batch[f"partner_target_{s}"].to(device))
            lay.put(s, o, v, batch[f"partner_valid_{s}"].to(device))
        if n:
            e = noise[f"eps_{s}"].to(device)
            ts = tok_sig[off: off + n, :, None]
            noisy[s] = (1 - ts) * x + ts * e
            vstar[s] = e - x
            valid[s] = v & ~is_prefix[off: off + n, :, None]
        else:
            vstar[s], valid[s] = x, v  # (0, H, row_dim)
        off += n
    return noisy_fut, v_star_v, tok_sig, noisy, vstar, valid


def training_losses(
    model: UniWAM, tokenizer, batch: dict, cfg: UniWAMConfig, generator: torch.Generator,
    device: torch.device | str = "cpu", latents: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """-> {"loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux"} (scalars)."""
    tc = cfg.train
    counts = batch["counts"]
    if latents is None:
        latents = encode_batch_video(tokenizer, batch["frames"].to(device), cfg)
    lat = latents.to(device)  # (B, C, L, h, w)
    lat_cur, x_fut = lat[:, :, :1], lat[:, :, 1:]
    noise = draw_noise(cfg, counts, generator)
    sig_v = noise["sig_v"].to(device)
    noisy_fut, v_star_v, tok_sig, noisy, vstar, valid = noised_inputs(model.layout, batch, x_fut, noise, device)
    ids, tmask = model.text.tokenize(batch["instruction"])
    vid, vel = model(
        counts, lat_cur, noisy, tok_sig, ids.to(device), tmask.to(device),
        batch["state"].to(device), batch["state_valid"].to(device), noisy_fut, sig_v,
    )
    return group_losses(model.layout, tc, vid, vel, v_star_v, vstar, valid,
                        batch["video_valid"].to(device), absent=lat.sum() * 0.0)


def group_losses(lay, tc, vid, vel, v_star_v, vstar, valid, video_valid, absent=None) -> dict:
    """Group losses of the model's predictions (report eq. uniwam-group-loss) and their weighted
    sum: ``{"loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux"}``.

    ``vid`` (B, C, Lf, h, w) and ``vel[s]`` are the predicted velocities, ``v_star_v`` /
    ``vstar`` / ``valid`` come from :func:`noised_inputs`, ``video_valid`` (B, Lf). A stream with
    no rows in ``vel`` gets ``absent`` for its groups (one process: an exact zero, no graph into
    its encoder/head); ``absent=None`` calls ``group_loss`` anyway, on the (0, H, dim) prediction
    the distributed step module gives, because there the count all-reduce is a collective that
    every rank must join.
    """
    B, C, Lf, h, w = v_star_v.shape
    pv = vid.float().permute(0, 2, 3, 4, 1).reshape(B, Lf * h * w, C)  # (B, N, C)
    tv = v_star_v.permute(0, 2, 3, 4, 1).reshape(B, Lf * h * w, C)
    mv = video_valid[:, :, None, None].expand(B, Lf, h * w, C)
    out = {"video": group_loss(pv, tv, mv.reshape(B, Lf * h * w, C))[0]}
    for s in STREAMS:
        k = lay.act[s]
        rows = [r for r in pack_order() if r in vel and lay.offset(r, s) is not None]
        if not rows and absent is not None:
            out[f"{s}_act"] = out[f"{s}_aux"] = absent
            continue
        if not lay.joint:
            p, t, m = vel[s].float(), vstar[s], valid[s]
        else:  # the dims of stream s in every row (rows of the other stream: all invalid)
            o, d = lay.offset(rows[0], s), lay.dim(s)
            p = torch.cat([vel[r][..., o: o + d].float() for r in rows], 0)
            t = torch.cat([vstar[r][..., o: o + d] for r in rows], 0)
            m = torch.cat([valid[r][..., o: o + d] for r in rows], 0)
        out[f"{s}_act"] = group_loss(p[..., :k], t[..., :k], m[..., :k])[0]
        out[f"{s}_aux"] = group_loss(p[..., k:], t[..., k:], m[..., k:])[0]
    out["loss"] = (tc.lambda_video * out["video"]
                   + tc.lambda_nav_act * out["nav_act"] + tc.lambda_nav_aux * out["nav_aux"]
                   + tc.lambda_manip_act * out["manip_act"]
                   + tc.lambda_manip_aux * out["manip_aux"])
    return out
