"""Random UniWAM forward inputs for a config and per-stream row counts (shared by model tests)."""

from __future__ import annotations

import torch
from uniwam_policy.model import action_layout


def model_inputs(cfg, counts: dict[str, int], seed: int = 0) -> dict:
    """Keyword arguments of ``UniWAM.forward`` with random latents, actions (in the config's row
    layout), text and state; action level 0.7, video level 0.5."""
    g = torch.Generator().manual_seed(seed)
    lay = action_layout(cfg)
    B = sum(counts.values())
    C = cfg.tokenizer.latent_channels
    lh, lw = cfg.tokenizer.latent_hw
    m = cfg.model
    return dict(
        counts=counts,
        lat_cur=torch.randn(B, C, 1, lh, lw, generator=g),
        actions={s: torch.randn(n, m.horizon, lay.row_dim(s), generator=g)
                 for s, n in counts.items() if n},
        act_sigma=torch.full((B, m.horizon), 0.7),
        text_ids=torch.randint(2, m.text_vocab, (B, m.text_len), generator=g),
        text_mask=torch.ones(B, m.text_len, dtype=torch.bool),
        state=torch.randn(B, m.state_dim, generator=g),
        state_valid=torch.ones(B, dtype=torch.bool),
        lat_fut=torch.randn(B, C, cfg.n_future_latents, lh, lw, generator=g),
        sigma_v=torch.full((B,), 0.5),
    )
