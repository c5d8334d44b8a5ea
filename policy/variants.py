"""Named architecture variants and ablations of UniWAM (report: Comparison of Unified
Architectures; ablation tables), as config overrides of a preset.

``apply(cfg, *names)`` returns ``cfg`` with each named override applied in order, e.g.
``apply(get_preset("small"), "no_causal_mask", "learnable_8")``. ``uniwam-sim train --variant
NAME`` (repeatable) does the same from the command line. Every name maps to sections for
:meth:`UniWAMConfig.replace`, so a variant is fully described by the config it writes into the
checkpoint (and a checkpoint of any variant loads with ``load_checkpoint`` / ``load_policy``).

Architecture variants (all share the video DiT, data, budget and auxiliary targets; (a)-(c) use
joint sampling, as in the report):

- ``a_unified``: (a) unified action tokens: one token per horizon step carries the concatenated nav and manip vectors (3+6 | 20+6 dims); one encoder, one head, one action DiT; joint sampling (FastWAM-like).
- ``b_separate``: (b) separate action experts: one action DiT per stream (separate weights in every action layer) sharing the video DiT; joint sampling.
- ``c_concat``: (c) sequence-concatenated streams: both streams' action sequences in one row (nav tokens then manip tokens) attending to each other; joint sampling.
- ``d_mixed_joint``: (d) mixed-stream (streams in separate batch rows of shared video and action DiTs) with joint sampling ("w/o independent sampling").
- ``d_mixed_independent``: (d) mixed-stream with independent stream sampling: UniWAM-Base as reported.

Ablations (each relative to the default UniWAM configuration):

- ``velocity_actions``: nav stream predicts velocity commands (v m/s, omega rad/s) per 15 Hz tick instead of pose increments (dx, dy, dtheta) ("Velocity actions (v, omega)").
- ``no_causal_mask``: action tokens attend to all actions of the chunk, later ones included ("w/o causal mask").
- ``learnable_0``: no learnable tokens in the four banks (learnable-token table, 0 per bank).
- ``learnable_4``: four learnable tokens per bank (the default, 4 per bank).
- ``learnable_8``: eight learnable tokens per bank (8 per bank).
- ``no_bbox``: the target-box auxiliary dims are removed from the nav action vector ("w/o target box").
- ``no_map``: the projected-MAP auxiliary dims are removed from the nav action vector ("w/o image-plane MAP").
- ``no_bbox_no_map``: both nav auxiliary targets removed ("w/o both auxiliary targets"; real robots: "w/o navigation auxiliary supervision").
- ``eef_camera``: manipulation EEF targets in the current main-camera frame (the default; "Camera, ours").
- ``eef_base``: manipulation EEF targets in the robot-base frame ("Robot base"); needs ``T_base_cam`` in the manip episodes and in the observation.

The removed auxiliary dims are taken out of the vector (its width shrinks, so the encoder and
head shrink), not zero-weighted; with both removed the ``nav_aux`` loss is exactly 0.
"""

from __future__ import annotations

from .config import UniWAMConfig

__all__ = ["VARIANTS", "ABLATIONS", "NAMES", "DESCRIPTIONS", "apply", "describe"]

# Architecture variants (a)-(d). All share the video DiT, data, budget and auxiliary targets.
VARIANTS: dict[str, dict] = {
    "a_unified": {"model": {"arch": "unified"}, "train": {"joint_sampling": True}},
    "b_separate": {"model": {"arch": "separate"}, "train": {"joint_sampling": True}},
    "c_concat": {"model": {"arch": "concat"}, "train": {"joint_sampling": True}},
    "d_mixed_joint": {"model": {"arch": "mixed"}, "train": {"joint_sampling": True}},
    "d_mixed_independent": {"model": {"arch": "mixed"},  # UniWAM as in the report
                            "train": {"joint_sampling": False}},
}

# The report's ablations, each relative to the default UniWAM configuration.
ABLATIONS: dict[str, dict] = {
    "velocity_actions": {"model": {"nav_action": "velocity"}},
    "no_causal_mask": {"model": {"causal_actions": False}},
    "learnable_0": {"model": {"n_learnable": 0}},
    "learnable_4": {"model": {"n_learnable": 4}},
    "learnable_8": {"model": {"n_learnable": 8}},
    "no_bbox": {"model": {"nav_aux_bbox": False}},
    "no_map": {"model": {"nav_aux_map": False}},
    "no_bbox_no_map": {"model": {"nav_aux_bbox": False, "nav_aux_map": False}},
    "eef_camera": {"model": {"manip_frame": "camera"}},
    "eef_base": {"model": {"manip_frame": "base"}},
}

NAMES = (*VARIANTS, *ABLATIONS)


def _descriptions() -> dict[str, str]:
    out = {}
    for line in (__doc__ or "").splitlines():
        line = line.strip()
        if line.startswith("- ``") and "``: " in line:
            name, text = line[4:].split("``: ", 1)
            out[name] = text
    return out


# name -> the one-line description of the module docstring (what it changes, in report terms)
DESCRIPTIONS: dict[str, str] = _descriptions()


def describe(name: str) -> str:
    """One line: what the variant or ablation ``name`` changes, in the report's terms."""
    if name not in DESCRIPTIONS:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(NAMES)}")
    return DESCRIPTIONS[name]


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
