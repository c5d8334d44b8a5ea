"""Scripted manipulation expert: task plans -> per-tick EEF targets -> 20-D camera-frame chunks.

The task's ``plan(env)`` returns a list of steps (:class:`PickPlace`, :class:`Press`,
:class:`Pour`). Each step is expanded, when it starts, into a stream of per-tick world targets
(both arms; the idle arm holds its last target), computed from the *current* prop poses. Every
chunk row is then expressed in the main camera's OpenCV frame at chunk start, with
:func:`uniwam_sim.geometry.T_to_pose10`, exactly the interface a learned policy uses.

Mobile tasks are driven by :class:`MobileManipExpert`: the navigation expert first (privileged
reference path to the MAP), then, once the base has stopped, this expert (with zero ``nav``
chunks so the base holds its pose).

Speeds: Cartesian moves at ``speed`` m/s (default 0.25), wrist rotations at 1.5 rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from uniwam_tasks.nav_expert import NavExpert

from uniwam_sim import geometry as geo

__all__ = ["ManipExpert", "MobileManipExpert", "PickPlace", "Pour", "Press", "side_R", "top_down_R"]


def top_down_R(yaw: float, T_world_work: np.ndarray | None = None) -> np.ndarray:
    """Gripper rotation pointing straight down, finger-opening axis at ``yaw`` in the work frame
    (yaw 0: fingers open along the work y axis, EEF x toward the robot)."""
    c, s = math.cos(yaw), math.sin(yaw)
    y = np.array([-s, c, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    R = np.column_stack([np.cross(y, z), y, z])
    if T_world_work is not None:
        R = T_world_work[:3, :3] @ R
    return R


def _log_R(R: np.ndarray) -> np.ndarray:
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = math.acos(cos)
    if th < 1e-9:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if math.pi - th < 1e-6:  # 180 deg: axis from the symmetric part
        A = (R + np.eye(3)) / 2
        ax = A[:, int(np.argmax(np.diag(A)))]
        return th * ax / np.linalg.norm(ax)
    return th * w / (2 * math.sin(th))


def _exp_R(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def interpolate(T0: np.ndarray, T1: np.ndarray, speed: float, ang_speed: float, dt: float) -> list[np.ndarray]:
    """Poses from ``T0`` (excluded) to ``T1`` (included) at bounded linear/angular speed,
    with smoothstep timing."""
    d = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    w = _log_R(T0[:3, :3].T @ T1[:3, :3])
    n = max(1, int(math.ceil(max(d / speed, float(np.linalg.norm(w)) / ang_speed) / dt * 1.3)))
    out = []
    for k in range(1, n + 1):
        s = k / n
        s = s * s * (3 - 2 * s)
        out.append(geo.make_T(T0[:3, :3] @ _exp_R(s * w), (1 - s) * T0[:3, 3] + s * T1[:3, 3]))
    return out


@dataclass
class PickPlace:
    """Pick ``prop`` top-down with ``arm`` and put its centre at ``place`` (world xyz) with the
    prop's yaw turned to ``place_yaw`` (work frame; None keeps it). ``clearance``: travel height
    above the higher of pick and place [m]; ``release_dz``: drop height [m]; ``grasp_yaw``: gripper
    yaw override (work frame); ``drop_yaw``: gripper yaw at the drop (work frame; overrides
    ``place_yaw``: the prop turns with the gripper).

    ``pick_from`` / ``place_from``: work-frame horizontal direction (dx, dy) the gripper comes
    down from, at 45 deg, to the grasp / drop pose and leaves by (None: straight down and up).
    Where the arm cannot reach straight above a spot at travel height (the Piper near the
    table's midline) it still reaches a point beside it. A grasp coming in from the side needs the
    fingers to open across that direction (``grasp_yaw``)."""

    prop: str
    arm: int
    place: np.ndarray
    place_yaw: float | None = None
    clearance: float = 0.12
    release_dz: float = 0.004
    grasp_yaw: float | None = None
    grasp_depth: float | None = None  # TCP below the prop top [m]; None: at the centre
    descend_speed: float = 0.12
    drop_yaw: float | None = None
    pick_from: tuple[float, float] | None = None
    place_from: tuple[float, float] | None = None


@dataclass
class Press:
    """Press down on ``point`` (world xyz) by ``depth`` with a closed gripper."""

    arm: int
    point: np.ndarray
    depth: float = 0.02
    clearance: float = 0.08


@dataclass
class Pour:
    """Pour from the cup ``prop`` into the cup whose mouth centre is ``target`` (world xyz), by
    wrist roll, and set the cup down at ``rest`` (world xyz of its centre).

    The cup is grasped from the side, the approach axis in the arm's vertical plane through the
    cup (azimuth from the arm's first joint) and pitched ``pitch`` rad below horizontal, the TCP on
    the cup axis ``grasp_height`` above its bottom (None: mid-height). Carried upright beside the
    target, the cup is then rolled by ``roll`` rad about the approach axis (the last wrist joint),
    its lowest rim point ending ``height`` above ``target``; held ``hold_ticks``, rolled back and
    put down. A top-down grasp cannot pour on a 6-DoF arm like the Piper: tilting the cup by
    ~100 deg about a horizontal axis would point the gripper sideways, out of the wrist's reach."""

    prop: str
    arm: int
    target: np.ndarray
    rest: np.ndarray
    roll: float = 2.0
    pitch: float = 0.37
    hold_ticks: int = 45
    height: float = 0.02  # lowest rim point above the target mouth [m]
    grasp_height: float | None = None
    approach: float = 0.07  # pre-grasp distance back along the approach axis [m]
    clearance: float = 0.1  # lift above the grasp before carrying [m]


def side_R(yaw: float, pitch: float, T_world_work: np.ndarray | None = None) -> np.ndarray:
    """Gripper rotation approaching horizontally at work-frame azimuth ``yaw``, pitched ``pitch``
    below horizontal, finger-opening axis horizontal (EEF y), EEF x = y cross z."""
    z = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)])
    y = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    R = np.column_stack([np.cross(y, z), y, z])
    if T_world_work is not None:
        R = T_world_work[:3, :3] @ R
    return R


class ManipExpert:
    """Policy-like expert (``reset(env)``, ``infer(obs)``) for the tasks in :mod:`uniwam_tasks`.

    It reads the simulator state through ``env`` (scripted experts are privileged by design).
    """

    def __init__(self, env, horizon: int = 16, speed: float = 0.25, ang_speed: float = 1.5):
        self.env = env
        self.horizon = horizon
        self.speed = speed
        self.carry_speed = 0.15  # m/s while holding a prop
        self.ang_speed = ang_speed
        self.dt = env.control_dt
        self.metadata = {"name": "manip_expert", "streams": ["manip"], "privileged": True, "action_horizon": horizon}
        self._gen: Iterator | None = None
        self.done = False

    def reset(self) -> None:
        env = self.env
        self._cmd = [T.copy() for T in env.arms.eef_world()]
        self._grip = list(env.arms.gripper_state())
        self._gen = self._run()
        self.done = False

    # ------------------------------------------------------------------ target streams
    def _emit(self, arm: int, T: np.ndarray, grip: float):
        self._cmd[arm], self._grip[arm] = T, grip
        return [c.copy() for c in self._cmd], list(self._grip)

    def _move(self, arm: int, T1: np.ndarray, grip: float, speed: float | None = None):
        for T in interpolate(self._cmd[arm], T1, speed or self.speed, self.ang_speed, self.dt):
            yield self._emit(arm, T, grip)

    def _hold(self, arm: int, ticks: int, grip: float | None = None):
        g = self._grip[arm] if grip is None else grip
        for _ in range(ticks):
            yield self._emit(arm, self._cmd[arm], g)

    def _settle(self, arm: int, tol: float = 0.006, max_ticks: int = 45):
        """Hold until the measured EEF is within ``tol`` of the target (checked per chunk)."""
        for k in range(max_ticks):
            res = self.env.arms.residual()[arm]
            if k % 4 == 0 and res[0] < tol and res[1] < 0.04:
                return
            yield self._emit(arm, self._cmd[arm], self._grip[arm])

    def _run(self):
        task = self.env.task
        home = [T.copy() for T in self._cmd]
        ready = getattr(task, "ready_T", lambda env, arm: None)
        for i in range(len(home)):  # a ready pose over the table, if the task has one
            T = ready(self.env, i)
            if T is not None:
                home[i] = T
                yield from self._move(i, T, 1.0)
                yield from self._settle(i, 0.01, 30)
        prev = None
        for step in task.plan(self.env):
            if prev is not None and prev != step.arm:  # the other arm leaves the shared space
                yield from self._move(prev, home[prev], 1.0)
            yield from getattr(self, f"_do_{type(step).__name__.lower()}")(step)
            prev = step.arm
        while True:
            self.done = True
            yield self._emit(0, self._cmd[0], self._grip[0])

    def _grasp_frame(self, step: PickPlace):
        task, env = self.env.task, self.env
        T_ww = task.work_T(env)
        T_p = task.prop_T(env, step.prop)
        prop = task.prop_spec(step.prop)
        R_work = T_ww[:3, :3].T @ T_p[:3, :3]
        prop_yaw = math.atan2(R_work[1, 0], R_work[0, 0])
        if step.grasp_yaw is not None:
            gyaw = step.grasp_yaw
        elif prop.shape in ("cylinder", "sphere", "cup"):
            gyaw = 0.0
        else:  # boxes: symmetric by pi (by pi/2 when square); closest to the neutral wrist
            sym = math.pi / 2 if abs(prop.size[0] - prop.size[1]) < 1e-6 else math.pi
            gyaw = prop_yaw - sym * round(prop_yaw / sym)
        top = T_p[2, 3] + prop.half_height
        table_z = T_ww[2, 3]
        if step.grasp_depth is None:
            z = max(T_p[2, 3], table_z + 0.022)
        else:
            z = max(top - step.grasp_depth, table_z + 0.022)
        T_g = geo.make_T(top_down_R(gyaw, T_ww), [T_p[0, 3], T_p[1, 3], z])
        return T_g, gyaw - prop_yaw, T_p

    def _do_pickplace(self, s: PickPlace):
        env = self.env
        T_ww = env.task.work_T(env)
        T_g, rel_yaw, T_p = self._grasp_frame(s)
        dz = T_g[2, 3] - T_p[2, 3]
        open_g = 1.0
        place = np.asarray(s.place, float)
        if s.place_yaw is None:
            pyaw = math.atan2(*(T_ww[:3, :3].T @ T_p[:3, :3])[[1, 0], 0])
        else:
            pyaw = s.place_yaw
        gyaw_drop = pyaw + rel_yaw if s.drop_yaw is None else s.drop_yaw
        T_drop = geo.make_T(top_down_R(gyaw_drop, T_ww), place + [0, 0, dz + s.release_dz])
        travel = max(T_g[2, 3], T_drop[2, 3]) + s.clearance

        def up(T, frm=None):  # at travel height, straight above or back along ``frm`` at 45 deg
            p = np.array([T[0, 3], T[1, 3], travel])
            if frm is not None:
                d = T_ww[:3, :3] @ [frm[0], frm[1], 0.0]
                p += (travel - T[2, 3]) * d / np.linalg.norm(d)
            return geo.make_T(T[:3, :3], p)

        T_g, T_drop = self._lean(s.arm, [T_g, T_drop, up(T_g, s.pick_from), up(T_drop, s.place_from)])[:2]
        yield from self._move(s.arm, up(T_g, s.pick_from), open_g)
        yield from self._settle(s.arm)
        yield from self._move(s.arm, T_g, open_g, s.descend_speed)
        yield from self._settle(s.arm, 0.004)
        yield from self._hold(s.arm, 10, 0.0)
        yield from self._move(s.arm, up(T_g, s.pick_from), 0.0, 0.12)
        yield from self._move(s.arm, up(T_drop, s.place_from), 0.0, self.carry_speed)
        yield from self._settle(s.arm, 0.005)
        yield from self._move(s.arm, T_drop, 0.0, s.descend_speed * 0.7)
        yield from self._settle(s.arm, 0.004, 20)
        yield from self._hold(s.arm, 10, open_g)
        yield from self._move(s.arm, up(T_drop, s.place_from), open_g, 0.15)

    def _do_press(self, s: Press):
        T_ww = self.env.task.work_T(self.env)
        p = np.asarray(s.point, float)
        # The TCP is at (FR3) or ~1 cm above (Piper) the fingertips: aim the TCP ``depth`` below
        # the surface; the button's joint limit stops it.
        T_top = geo.make_T(top_down_R(0.0, T_ww), p + [0, 0, s.clearance])
        T_dn = geo.make_T(top_down_R(0.0, T_ww), p + [0, 0, -s.depth])
        yield from self._move(s.arm, T_top, 0.0)
        yield from self._settle(s.arm)
        yield from self._move(s.arm, T_dn, 0.0, 0.08)
        yield from self._hold(s.arm, 20, 0.0)
        yield from self._move(s.arm, T_top, 0.0, 0.15)

    def _shoulder(self, arm: int) -> np.ndarray:
        """World position of the arm's first joint (on its vertical axis)."""
        env = self.env
        j1 = env.model.joint(env._name(env.embodiment.arms[arm].joints[0])).id
        return env.data.xpos[env.model.jnt_bodyid[j1]].copy()

    def _arm_yaw(self, arm: int, p_world: np.ndarray) -> float:
        """Work-frame azimuth of ``p_world`` seen from the arm's first joint (its vertical axis)."""
        R = self.env.task.work_T(self.env)[:3, :3]
        d = R.T @ (np.asarray(p_world, float) - self._shoulder(arm))
        return math.atan2(d[1], d[0])

    def _lean(self, arm: int, Ts: list[np.ndarray]) -> list[np.ndarray]:
        """Top-down poses tilted about their finger axis (EEF y), the fingertips leaning away from
        the robot, by the largest tilt the task asks for to reach any of them (one tilt for all:
        the prop must not turn in the grasp between pick and place)."""
        tilt_of = getattr(self.env.task, "reach_tilt", None)
        if tilt_of is None:
            return Ts
        sh = self._shoulder(arm)
        th = 0.0
        for T in Ts:
            v = T[:3, 3] - sh
            d = float(np.hypot(v[0], v[1]))
            out = -float(T[:2, 0] @ v[:2]) / max(d, 1e-9)  # EEF x points back at the arm
            th = max(th, tilt_of(self.env, d, float(v[2])) / max(out, 0.5))
        if th <= 0.0:
            return Ts
        R_y = _exp_R(np.array([0.0, -min(th, math.radians(30.0)), 0.0]))
        return [geo.make_T(T[:3, :3] @ R_y, T[:3, 3]) for T in Ts]

    def _do_pour(self, s: Pour):
        env = self.env
        T_ww = env.task.work_T(env)
        prop = env.task.prop_spec(s.prop)
        r, hh = prop.size[0], prop.half_height
        hg = hh if s.grasp_height is None else s.grasp_height
        up = T_ww[:3, 2]
        T_p = env.task.prop_T(env, s.prop)

        def grasp_T(centre):  # TCP on the cup axis, ``hg`` above the bottom, radial side approach
            p = np.asarray(centre, float) + (hg - hh) * up
            return geo.make_T(side_R(self._arm_yaw(s.arm, p), s.pitch, T_ww), p)

        def back(T, d):  # ``d`` back along the approach axis
            return geo.make_T(T[:3, :3], T[:3, 3] - d * T[:3, 2])

        def lift(T, dz):
            return geo.make_T(T[:3, :3], T[:3, 3] + dz * up)

        T_g = grasp_T(T_p[:3, 3])
        T_pre = back(T_g, s.approach)
        yield from self._move(s.arm, lift(T_pre, s.clearance), 1.0)
        yield from self._settle(s.arm)
        yield from self._move(s.arm, T_pre, 1.0, 0.12)
        yield from self._settle(s.arm, 0.004)
        yield from self._move(s.arm, T_g, 1.0, 0.06)
        yield from self._settle(s.arm, 0.004)
        yield from self._hold(s.arm, 12, 0.0)
        yield from self._move(s.arm, lift(T_g, s.clearance), 0.0, 0.1)

        # Pour pose: roll about the approach axis (EEF z, through the TCP) so that the lowest rim
        # point lands ``height`` above the target mouth; the TCP sits beside the target. The
        # roll side is the one that keeps the TCP on the source's side of the target.
        target = np.asarray(s.target, float)
        goal = target + s.height * up

        def pour_T(sign):
            p = goal.copy()
            for _ in range(4):  # the radial azimuth depends on where the TCP ends up
                R_up = side_R(self._arm_yaw(s.arm, p), s.pitch, T_ww)
                c = R_up.T @ up  # cup axis in the EEF frame
                R = R_up @ _exp_R(np.array([0.0, 0.0, sign * s.roll]))
                cw = R @ c
                mouth = (2 * hh - hg) * cw
                u = -up + float(up @ cw) * cw  # rim direction pointing most downwards
                lip = mouth + r * u / max(np.linalg.norm(u), 1e-9)
                p = goal - lip
            return geo.make_T(R_up, p), geo.make_T(R, p)

        src = T_g[:3, 3]
        T_up, T_roll = max((pour_T(sg) for sg in (1.0, -1.0)),
                           key=lambda ts: float((ts[0][:3, 3] - target)[:2] @ (src - target)[:2]))
        travel = max(T_g[2, 3] + s.clearance, T_up[2, 3])
        yield from self._move(s.arm, geo.make_T(T_up[:3, :3], [*T_up[:2, 3], travel]), 0.0, self.carry_speed)
        yield from self._move(s.arm, T_up, 0.0, 0.08)
        yield from self._settle(s.arm, 0.005)
        for T in interpolate(self._cmd[s.arm], T_roll, self.speed, 1.2, self.dt):
            yield self._emit(s.arm, T, 0.0)
        yield from self._hold(s.arm, s.hold_ticks, 0.0)
        for T in interpolate(self._cmd[s.arm], T_up, self.speed, 1.2, self.dt):
            yield self._emit(s.arm, T, 0.0)
        yield from self._move(s.arm, geo.make_T(T_up[:3, :3], [*T_up[:2, 3], travel]), 0.0, self.carry_speed)

        T_rest = grasp_T(np.asarray(s.rest, float))
        T_rest = lift(T_rest, 0.004)
        yield from self._move(s.arm, lift(T_rest, travel - T_rest[2, 3]), 0.0, self.carry_speed)
        yield from self._move(s.arm, T_rest, 0.0, 0.08)
        yield from self._settle(s.arm, 0.004, 20)
        yield from self._hold(s.arm, 12, 1.0)
        yield from self._move(s.arm, back(T_rest, s.approach), 1.0, 0.08)
        yield from self._move(s.arm, lift(back(T_rest, s.approach), s.clearance), 1.0, 0.15)

    # ------------------------------------------------------------------ policy API
    def infer(self, obs=None) -> dict[str, np.ndarray]:
        """One (horizon, 20) chunk in the main camera frame at chunk start."""
        if self._gen is None:
            self.reset()
        T_cw = geo.invert(self.env.T_world_main_cam())
        rows = np.zeros((self.horizon, 20))
        for k in range(self.horizon):
            Ts, gs = next(self._gen)
            for i, (T, g) in enumerate(zip(Ts, gs, strict=True)):
                rows[k, 10 * i:10 * i + 10] = geo.T_to_pose10(T_cw @ T, float(np.clip(g, 0.0, 1.0)))
            if len(Ts) == 1:
                rows[k, 10:] = rows[k, :10]  # padding slot (ignored by single-arm robots)
        return {"manip": rows}


class MobileManipExpert:
    """Navigate to the MAP with :class:`NavExpert`, stop, then run :class:`ManipExpert`."""

    def __init__(self, env, horizon: int = 16):
        self.env = env
        self.horizon = horizon
        self.nav = NavExpert(horizon=32)
        self.manip = ManipExpert(env, horizon=horizon)
        self.metadata = {"name": "mobile_manip_expert", "streams": ["nav", "manip"], "privileged": True,
                         "action_horizon": horizon}
        self.reset()

    def reset(self) -> None:
        self.nav.reset()
        self.phase = "nav"
        self._still = 0

    @property
    def done(self) -> bool:
        return self.phase == "manip" and self.manip.done

    def infer(self, obs: dict) -> dict[str, np.ndarray]:
        env = self.env
        if self.phase == "nav":
            chunk = self.nav.infer(obs)["nav"]
            small = float(np.abs(chunk[-1, :2]).max()) < 0.01 and abs(float(chunk[-1, 2])) < 0.02
            speed = float(np.abs(obs["state"][-2:]).max())
            self._still = self._still + 1 if small and speed < 0.02 else 0
            if self._still < 2 and env.ticks < env.episode["nav_tick_budget"]:
                # No arm chunk while driving: the env then holds the arms' pose relative to the
                # base, so they ride along (as an arm chunk now does too; with
                # arms_ride_base=False a camera-frame chunk is world-fixed over the chunk and
                # trails the moving base by 3-33 cm). Kept so the demos stay as recorded.
                return {"nav": chunk[: self.horizon]}
            self.phase = "manip"
            env.task.mark_base_stopped(env)
            self.manip.reset()
        out = self.manip.infer(obs)
        out["nav"] = np.zeros((self.horizon, 3), np.float32)
        return out
