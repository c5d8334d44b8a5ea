"""Named architecture variants and ablations of UniWAM (report: Comparison of Unified
Architectures; ablation tables), as config overrides of a preset.

``apply(cfg, *names)`` returns ``cfg`` with each named override applied in order, e.g.
``apply(get_preset("small"), "no_causal_mask", "learnable_8")``. ``uniwam-sim train --variant
NAME`` (repeatable) does the same from the command line. Every name maps to sections for
:meth:`UniWAMConfig.replace`, so a variant is fully described by the config it writes into the
checkpoint.
"""

from __future__ import annotations

from .config import UniWAMConfig

__all__ = ["VARIANTS", "ABLATIONS", "NAMES", "apply"]

# Architecture variants (a)-(d). All share the video DiT, data, budget and auxiliary targets.
VARIANTS: dict[str, dict] = {
    "d_mixed_independent": {"train": {"joint_sampling": False}},  # UniWAM as in the report
    "d_mixed_joint": {"train": {"joint_sampling": True}},
}

# The report's ablations, each relative to the default UniWAM configuration.
ABLATIONS: dict[str, dict] = {
    "no_causal_mask": {"model": {"causal_actions": False}},
    "learnable_0": {"model": {"n_learnable": 0}},
    "learnable_4": {"model": {"n_learnable": 4}},
    "learnable_8": {"model": {"n_learnable": 8}},
}

NAMES = (*VARIANTS, *ABLATIONS)


def apply(cfg: UniWAMConfig, *names: str) -> UniWAMConfig:
    """``cfg`` with the overrides of ``names`` applied left to right; records them in the name."""
    for n in names:
        table = VARIANTS if n in VARIANTS else ABLATIONS if n in ABLATIONS else None
        if table is None:
            raise ValueError(f"unknown variant {n!r}; valid: {', '.join(NAMES)}")
        cfg = cfg.replace(**table[n])
    if names:
        cfg = cfg.replace(name=f"{cfg.name}+{'+'.join(names)}")
    return cfg
