"""Base controller: turns navigation chunks into base velocity commands, under limits.

The report's navigation action is a chunk of H planar pose increments (dx, dy, dtheta); waypoint k
is the base pose after k+1 control ticks, expressed in the base frame at chunk start. A low-level
controller converts them into velocity targets for the base. Baseline interfaces are converted to
the same per-tick form:

- ``pose``      (H, 3) relative poses                       -> tracked per tick
- ``waypoint``  (H, 2) or (H, 3) relative positions           -> headings from the path, tracked
- ``velocity``  (H, 2) body velocities (v m/s, omega rad/s)  -> held for one tick each
- ``primitive`` (H,) codes: 0 stop, 1 forward, 2 turn left, 3 turn right -> pose targets at
  nominal speed; the chunk ends at the first stop token.

The diff-drive kinematic model (no lateral body velocity) is enforced here: the MJCF base has
world-frame x/y slides and a yaw hinge with velocity actuators, and the controller only ever
commands world velocities along the current heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import se2
from ..embodiments import BaseSpec
from ..se2 import waypoints_to_poses  # re-exported: the env and the stop rule share it

__all__ = ["BaseController", "PrimitiveSpec", "TrackingGains", "primitives_to_poses", "waypoints_to_poses"]

STOP, FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3


@dataclass(frozen=True)
class TrackingGains:
    """Kanayama-style unicycle tracking gains. kx [1/s], ky [1/m^2], ktheta [1/m], kh [1/s]."""

    kx: float = 3.0
    ky: float = 12.0
    ktheta: float = 4.0
    kh: float = 3.0


@dataclass(frozen=True)
class PrimitiveSpec:
    """Discrete primitives (Uni-NaVid-style): forward ``forward_m`` metres, turn ``turn_rad``."""

    forward_m: float = 0.25
    turn_rad: float = math.radians(30.0)
    v: float = 0.4  # cruise speeds used to time-parameterize a primitive [m/s], [rad/s]
    w: float = 0.8
    a: float = 0.8  # accelerations of the trapezoidal profile [m/s^2], [rad/s^2]
    alpha: float = 1.6


def _trapezoid(total: float, v: float, a: float, dt: float) -> np.ndarray:
    """Distance covered at the end of each tick of a rest-to-rest trapezoidal profile, (T,)."""
    t_acc = v / a
    if a * t_acc**2 > total:  # triangle: never reaches cruise speed
        t_acc = math.sqrt(total / a)
        v = a * t_acc
    t_total = 2 * t_acc + (total - a * t_acc**2) / v
    t = np.arange(1, max(1, math.ceil(t_total / dt)) + 1) * dt
    t = np.minimum(t, t_total)
    acc = 0.5 * a * np.minimum(t, t_acc) ** 2
    cruise = v * np.clip(t - t_acc, 0, t_total - 2 * t_acc)
    dec_t = np.clip(t - (t_total - t_acc), 0, t_acc)
    dec = v * dec_t - 0.5 * a * dec_t**2
    return np.minimum(acc + cruise + dec, total)


def primitives_to_poses(codes, spec: PrimitiveSpec, dt: float, settle_ticks: int = 8) -> np.ndarray:
    """Primitive codes -> (T, 3) relative poses, one per tick, ending at the first STOP.

    The last pose is held for ``settle_ticks`` more ticks, so the base comes to rest on it.
    """
    poses = [np.zeros(3)]
    for code in np.asarray(codes).astype(int).ravel():
        if code == STOP:
            break
        if code == FORWARD:
            steps = [np.array([d, 0.0, 0.0]) for d in _trapezoid(spec.forward_m, spec.v, spec.a, dt)]
        elif code in (TURN_LEFT, TURN_RIGHT):
            sign = 1.0 if code == TURN_LEFT else -1.0
            steps = [np.array([0.0, 0.0, sign * d]) for d in _trapezoid(spec.turn_rad, spec.w, spec.alpha, dt)]
        else:
            raise ValueError(f"unknown primitive code {code}; valid: 0 stop, 1 forward, 2 left, 3 right")
        start = poses[-1]
        poses.extend(se2.compose(start, s) for s in steps)
    if len(poses) > 1:
        poses.extend([poses[-1]] * settle_ticks)
    return np.array(poses[1:]).reshape(-1, 3)


class BaseController:
    """Per-tick velocity commands for a planar base, with velocity and acceleration limits.

    ``control_dt`` is the policy tick [s] (1/15 s); the physics runs ``substeps`` steps per tick
    and :meth:`write` is called before each, so acceleration limits act at physics rate.
    """

    def __init__(self, spec: BaseSpec, control_dt: float = 1.0 / 15.0, gains: TrackingGains | None = None):
        if spec.kind not in ("diff_drive", "omni"):
            raise ValueError(f"BaseController needs a mobile base; got kind={spec.kind!r}")
        self.spec = spec
        self.control_dt = control_dt
        self.gains = gains or TrackingGains()
        self.cmd = np.zeros(3)  # rate-limited body command (vx, vy, w) actually applied
        self.desired = np.zeros(3)  # body command the tracking law asks for this tick

    def reset(self) -> None:
        self.cmd[:] = 0.0
        self.desired[:] = 0.0

    def track(self, pose_now, ref_now, ref_next) -> None:
        """Set this tick's desired command to move from ``pose_now`` along the reference.

        ``ref_now`` is where the base should be at the start of this tick and ``ref_next`` at its
        end (world poses). The feed-forward is the reference motion over the tick; feedback
        acts on the error to ``ref_now``.
        """
        dt = self.control_dt
        d = se2.relative(ref_now, ref_next)  # reference motion this tick, in ref_now's frame
        e = se2.relative(pose_now, ref_now)  # error, in the current body frame
        g = self.gains
        if self.spec.kind == "omni":
            # Holonomic: the reference velocity rotated into the body frame, plus proportional
            # feedback on the error. (Aiming straight at ref_next, a deadbeat gain of 1/dt, is
            # underdamped against the acceleration limit: 0.3 m steps overshot by ~90 %.)
            c, s_ = math.cos(e[2]), math.sin(e[2])
            ff = np.array([c * d[0] - s_ * d[1], s_ * d[0] + c * d[1], d[2]]) / dt
            self.desired = ff + np.array([g.kx * e[0], g.kx * e[1], g.kh * math.sin(e[2])])
            return
        vr = math.hypot(d[0], d[1]) / dt * (1.0 if d[0] >= 0 else -1.0)
        wr = d[2] / dt
        ex, ey, eth = e
        # e is the reference pose in the body frame: rotate the reference velocity into it.
        v = vr * math.cos(eth) + g.kx * ex
        w = wr + vr * (g.ky * ey + g.ktheta * math.sin(eth)) + g.kh * math.sin(eth)
        self.desired = np.array([v, 0.0, w])

    def hold_velocity(self, v: float, w: float) -> None:
        """Velocity interface: hold body velocity (v, w) for this tick."""
        self.desired = np.array([v, 0.0, w])

    def stop(self) -> None:
        self.desired = np.zeros(3)

    def write(self, data, *, yaw: float, substep_dt: float, ctrl_ids) -> None:
        """Advance the rate-limited command by one physics step and write world velocities."""
        s = self.spec
        lim = np.array([s.v_max, s.v_max if s.kind == "omni" else 0.0, s.w_max])
        target = np.clip(self.desired, -lim, lim)
        # Scale linear and angular together so the path shape survives saturation.
        if s.kind == "diff_drive":
            scale = 1.0
            for i in (0, 2):
                if abs(self.desired[i]) > lim[i] > 0:
                    scale = min(scale, lim[i] / abs(self.desired[i]))
            target = self.desired * scale
            target[1] = 0.0
        acc = np.array([s.a_max, s.a_max, s.alpha_max]) * substep_dt
        self.cmd += np.clip(target - self.cmd, -acc, acc)
        c, sn = math.cos(yaw), math.sin(yaw)
        vx_w = c * self.cmd[0] - sn * self.cmd[1]
        vy_w = sn * self.cmd[0] + c * self.cmd[1]
        data.ctrl[ctrl_ids[0]] = vx_w
        data.ctrl[ctrl_ids[1]] = vy_w
        data.ctrl[ctrl_ids[2]] = self.cmd[2]
