"""Stream windows of a trajectory (report: Independent Stream Sampling).

A mobile-manipulation trajectory is cut by rule into navigation windows and manipulation windows
(one set per stream, each covering the whole trajectory with start frames ``stride`` apart).
A second rule marks each window active or idle by whether the part of the robot its stream
controls moves within the window:

- nav window: active when the base moves (translation > ``base_eps_m`` or rotation >
  ``base_eps_rad`` between any two frames of the window);
- manip window: active when an end effector moves in its arm's base frame (> ``eef_eps_m``) or a
  gripper changes (> ``grip_eps``).

Window weights ``w_{d,i}`` (report: idle windows of mobile-manipulation trajectories are kept at
20% (arm idle during base motion) and 15% (base idle during manipulation) of their original
probability): active 1.0, idle manip 0.2, idle nav 0.15. Examples are drawn with
``q(d, i) = alpha_d / sum(alpha) * w_{d,i} / sum_j w_{d,j}`` (:func:`sampling_probabilities`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["IDLE_WEIGHT", "Window", "WindowRule", "moving_frames", "sampling_probabilities", "split_windows"]

IDLE_WEIGHT = {"manip": 0.20, "nav": 0.15}


@dataclass(frozen=True)
class WindowRule:
    horizon: int = 32  # frames per window (the action chunk)
    stride: int = 8
    base_eps_m: float = 0.01
    base_eps_rad: float = 0.02
    eef_eps_m: float = 0.005
    grip_eps: float = 0.05

    def __post_init__(self):
        if self.horizon < 2 or self.stride < 1:
            raise ValueError(f"need horizon >= 2 and stride >= 1; got {self.horizon=} {self.stride=}")


@dataclass(frozen=True)
class Window:
    stream: str  # "nav" | "manip"
    start: int  # first frame
    end: int  # one past the last frame
    active: bool
    weight: float

    def to_dict(self) -> dict:
        return asdict(self)


def _moves_base(pose: np.ndarray, rule: WindowRule) -> bool:
    d = np.hypot(*(pose[:, :2] - pose[0, :2]).T).max()
    dth = np.abs(np.angle(np.exp(1j * (pose[:, 2] - pose[0, 2])))).max()
    return bool(d > rule.base_eps_m or dth > rule.base_eps_rad)


def _moves_arm(eef_pos: np.ndarray, grip: np.ndarray, rule: WindowRule) -> bool:
    d = np.linalg.norm(eef_pos - eef_pos[0], axis=-1).max()
    g = np.abs(grip - grip[0]).max() if grip.size else 0.0
    return bool(d > rule.eef_eps_m or g > rule.grip_eps)


def moving_frames(T_base_eef: np.ndarray, grip: np.ndarray, *, step_m: float = 5e-4, step_rad: float = 0.01,
                  step_grip: float = 0.01) -> np.ndarray:
    """(T,) bool: frame t is one at which an arm moves, i.e. between t-1 and t or between t and
    t+1 some end effector moves by more than ``step_m`` (m) or turns by more than ``step_rad``
    (rad) in its arm's base frame, or its gripper target changes by more than ``step_grip``.

    ``T_base_eef``: (T, A, 4, 4); ``grip``: (T, A). The per-frame ``active`` flag of an exported
    episode: a window is active exactly when one of its frames is (``uniwam_policy.sampler``). The
    thresholds sit well below the scripted experts' slowest motion (about 2 mm and 0.08 rad per
    frame at 15 fps) and well above a held arm's jitter. Flagging every frame of a 16-frame active
    window instead, as the exporter once did, widened the active span by up to 15 frames on each
    side of a motion and so counted idle windows next to it as active.
    """
    T_base_eef, grip = np.asarray(T_base_eef, float), np.asarray(grip, float)
    if T_base_eef.ndim != 4 or T_base_eef.shape[2:] != (4, 4) or grip.shape != T_base_eef.shape[:2]:
        raise ValueError(f"need T_base_eef (T, A, 4, 4) and grip (T, A); got {T_base_eef.shape} and {grip.shape}")
    T = len(T_base_eef)
    step = np.zeros(max(T - 1, 0), bool)  # step[t]: something moves between t and t+1
    if T > 1:
        d_pos = np.linalg.norm(np.diff(T_base_eef[:, :, :3, 3], axis=0), axis=-1)  # (T-1, A)
        R0, R1 = T_base_eef[:-1, :, :3, :3], T_base_eef[1:, :, :3, :3]
        cos = (np.einsum("taji,taji->ta", R0, R1) - 1.0) / 2.0  # trace(R0^T R1) = 1 + 2 cos(angle)
        d_rot = np.arccos(np.clip(cos, -1.0, 1.0))
        d_grip = np.abs(np.diff(grip, axis=0))
        step = ((d_pos > step_m) | (d_rot > step_rad) | (d_grip > step_grip)).any(axis=1)
    out = np.zeros(T, bool)
    out[:-1] |= step
    out[1:] |= step
    return out


def split_windows(base_pose=None, eef_pos=None, grip=None, rule: WindowRule = WindowRule()) -> list[Window]:
    """Windows of one trajectory.

    ``base_pose``: (T, 3) world base poses, or None for fixed robots (no nav windows);
    ``eef_pos``: (T, A, 3) EEF positions in each arm's base frame, or None (no manip windows);
    ``grip``: (T, A) gripper openings.
    """
    T = len(base_pose) if base_pose is not None else len(eef_pos)
    out = []
    starts = range(0, max(1, T - rule.horizon + 1), rule.stride)
    for stream, present in (("nav", base_pose is not None), ("manip", eef_pos is not None)):
        if not present:
            continue
        for s in starts:
            e = min(T, s + rule.horizon)
            if stream == "nav":
                active = _moves_base(np.asarray(base_pose[s:e], float), rule)
            else:
                g = np.zeros((e - s, 0)) if grip is None else np.asarray(grip[s:e], float)
                active = _moves_arm(np.asarray(eef_pos[s:e], float), g, rule)
            out.append(Window(stream, s, e, active, 1.0 if active else IDLE_WEIGHT[stream]))
    return out


def sampling_probabilities(sources: dict[str, tuple[float, list[Window]]], stream: str) -> dict[str, np.ndarray]:
    """``{source: (alpha_d, windows)}`` -> per source, q(d, i) of its ``stream`` windows."""
    alive = {d: (a, [w for w in ws if w.stream == stream]) for d, (a, ws) in sources.items()}
    alive = {d: v for d, v in alive.items() if v[1]}
    total_alpha = sum(a for a, _ in alive.values())
    if total_alpha <= 0:
        raise ValueError(f"no {stream} windows with positive source weight in {sorted(sources)}")
    out = {}
    for d, (a, ws) in alive.items():
        w = np.array([x.weight for x in ws])
        out[d] = a / total_alpha * w / w.sum()
    return out
