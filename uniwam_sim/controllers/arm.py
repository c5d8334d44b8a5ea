"""Manipulation executor: camera-frame end-effector targets -> mink IK -> position actuators.

Action (the report's "Manipulation actions"), 20 float dims, two arms of 10::

    action[10*i : 10*i + 10] = [x, y, z, r6 (6), gripper]      # arm slot i, i in {0, 1}

* ``x, y, z`` [m] and ``r6`` (first two columns of R, see :mod:`uniwam_sim.geometry`) are the
  end-effector (``Arm.eef_site``) pose in the OpenCV frame of the current main camera
  (``frame="camera"``), or in the robot's root-body frame (``frame="base"``, the frame ablation).
* ``gripper`` in [0, 1]: 0 closed .. 1 open (written to ``Arm.gripper_actuator`` as is).
* Slots follow ``embodiment.arms``. A single-arm robot uses slot 0; slot 1 is padding and is
  ignored entirely (the mask), whatever it holds.

How the IK leaves the base alone: the controller keeps its **own IK model**: the robot MJCF alone,
compiled with every joint except the arm joints removed (base x/y/yaw, torso lift, fingers), so
the root body is welded at the origin of the IK world = the robot's root-body frame. Each tick it
copies the scene's current poses of the bodies whose joints were removed (torso, fingers; relative
to their parents) into the IK model, converts the world targets into the current root-body frame,
solves mink once and integrates. The QP therefore has only arm dofs: the base cannot move, and a
dual-arm tick costs one small QP. Collision avoidance covers arm-vs-arm and arm-vs-body (geoms of
the robot outside the arms); scene objects are the physics' business.

The IK state is integrated open loop (smooth commands) and re-synced from the measured joints
when the two drift apart by more than ``resync_threshold`` (e.g. when an arm is blocked).

Typical use by the env (control rate ``dt``)::

    arm = ArmController(model, data, embodiment, prefix="robot/", frame="camera")
    arm.reset()                                    # after placing the robot
    arm.set_target(action20, T_world_cam)          # on every manipulation action
    arm.tick(dt)                                   # once per control step, before mj_step's
    info["eef_cam"] = arm.eef_pose_cam(T_world_cam)   # (2, 10)
    info["arm_residual"] = arm.residual()             # (n_arms, 2): metres, radians
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import qpsolvers

try:  # direct DAQP call: same QP as mink.solve_ik, without the qpsolvers round trip
    import daqp
except ImportError:  # pragma: no cover - falls back to qpsolvers
    daqp = None

from .. import geometry as geo
from ..embodiments import Embodiment
from ..errors import UniwamError

__all__ = ["ACTION_DIM", "ARM_DIM", "ArmController", "ArmControllerConfig", "InvalidActionError"]

ARM_DIM = 10  # xyz (3) + rot6d (6) + gripper (1)
ACTION_DIM = 2 * ARM_DIM
FRAMES = ("camera", "base")


class InvalidActionError(UniwamError, ValueError):
    """A manipulation action or camera pose that cannot be executed (state left untouched)."""


@dataclass(frozen=True)
class ArmControllerConfig:
    """IK settings. Costs are mink task weights; units in brackets."""

    position_cost: float = 1.0  # [1/m]
    orientation_cost: float = 1.0  # [1/rad]
    posture_cost: float = 1e-3  # [1/rad], pulls towards the home posture in the null space
    lm_damping: float = 1e-2  # FrameTask Levenberg-Marquardt damping
    damping: float = 1e-4  # global QP damping
    max_joint_velocity: float = 3.0  # [rad/s] (prismatic: [m/s])
    collision_min_distance: float = 0.01  # [m]
    collision_detection_distance: float = 0.06  # [m]
    distal_from_joint: int = 3  # arm bodies from this joint index (0-based) on are checked
    resync_threshold: float = 0.5  # [rad] max |q_ik - q_measured| before re-syncing
    solver: str = "daqp"

    def __post_init__(self):
        for k in ("position_cost", "orientation_cost", "max_joint_velocity", "collision_detection_distance"):
            if not getattr(self, k) > 0:
                raise ValueError(f"ArmControllerConfig.{k} must be > 0, got {getattr(self, k)!r}")
        if self.posture_cost < 0 or self.damping < 0 or self.lm_damping < 0:
            raise ValueError(f"costs and dampings must be >= 0, got {self}")


def _body_pose(data: mujoco.MjData, body: int) -> np.ndarray:
    return geo.make_T(data.xmat[body].reshape(3, 3), data.xpos[body])


def _site_pose(data: mujoco.MjData, site: int) -> np.ndarray:
    return geo.make_T(data.site_xmat[site].reshape(3, 3), data.site_xpos[site])


def _check_T(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise InvalidActionError(f"{what} must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidActionError(f"{what} has NaN or inf")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) <= 0 or np.any(T[3] != [0, 0, 0, 1]):
        raise InvalidActionError(f"{what} is not a rigid transform")
    return T


class _IKModel:
    """The robot alone, with only arm joints; world frame = robot root-body frame."""

    def __init__(self, embodiment: Embodiment):
        spec = mujoco.MjSpec.from_file(str(embodiment.mjcf_path))
        full = spec.copy().compile()
        key = mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_KEY, embodiment.home_key)
        home_q = full.key_qpos[key] if key >= 0 else full.qpos0
        arm_joints = [j for a in embodiment.arms for j in a.joints]
        self.home = {}
        for j in arm_joints:
            jid = mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_JOINT, j)
            self.home[j] = float(home_q[full.jnt_qposadr[jid]])
        # Strip everything that refers to joints we remove, then the joints themselves.
        for group in (spec.actuators, spec.sensors, spec.equalities, spec.tendons, spec.keys):
            for el in list(group):
                spec.delete(el)
        self.passive_bodies = []  # bodies whose joints were removed (pose synced from the scene)
        for j in list(spec.joints):
            if j.name not in arm_joints:
                body = j.parent
                if body.name != embodiment.root_body and body.name not in self.passive_bodies:
                    self.passive_bodies.append(body.name)
                spec.delete(j)
        # Visual-only geoms (contype = conaffinity = 0) play no part in IK: drop them (cheaper FK).
        lean = spec.copy()
        for g in list(lean.geoms):
            if g.contype == 0 and g.conaffinity == 0:
                lean.delete(g)
        try:
            self.model = lean.compile()
        except ValueError:  # e.g. a moving body left without mass: keep the visual geoms
            self.model = spec.compile()
        m = self.model
        self.removed_joints = [full.joint(j).name for j in range(full.njnt)
                               if full.joint(j).name not in arm_joints]
        if m.nv != len(arm_joints):
            raise UniwamError(f"IK model of {embodiment.name} has nv={m.nv}, expected {len(arm_joints)}")
        self.q_home = np.array([self.home[m.joint(i).name] for i in range(m.njnt)])
        self.root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, embodiment.root_body)
        if m.body_parentid[self.root] != 0 or np.any(m.body_pos[self.root] != 0) or np.any(m.body_quat[self.root] != [1, 0, 0, 0]):
            # Keep the IK world = root-body frame even if the file offsets the root body.
            m.body_pos[self.root] = 0.0
            m.body_quat[self.root] = [1.0, 0.0, 0.0, 0.0]


class _ActiveRowsCollisionLimit(mink.CollisionAvoidanceLimit):
    """mink's collision limit, passing only the rows of pairs within detection distance.

    mink returns one row per geom pair with an infinite bound for distant pairs; dropping those
    rows gives the same QP with far fewer constraints.
    """

    def compute_qp_inequalities(self, configuration, dt):
        c = super().compute_qp_inequalities(configuration, dt)
        keep = np.isfinite(c.h)
        if not keep.any():
            return mink.Constraint()
        return mink.Constraint(G=c.G[keep], h=c.h[keep])


class ArmController:
    """Camera- or base-frame EEF targets for every arm, solved with mink once per tick.

    Args:
        model, data: the scene's physics (robot attached with ``prefix``).
        embodiment: the robot's :class:`~uniwam_sim.embodiments.Embodiment`.
        prefix: attach prefix of the robot's names in ``model`` ("" if the robot file is loaded
            alone, the env uses "robot/").
        frame: "camera" (targets in the OpenCV frame of the main camera) or "base" (root body).
        config: IK settings.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        embodiment: Embodiment,
        *,
        prefix: str = "",
        frame: str = "camera",
        config: ArmControllerConfig | None = None,
    ):
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        if len(embodiment.arms) not in (1, 2):
            raise ValueError(f"{embodiment.name}: 1 or 2 arms supported, got {len(embodiment.arms)}")
        self.model, self.data, self.embodiment = model, data, embodiment
        self.prefix, self.frame = prefix, frame
        self.config = cfg = config or ArmControllerConfig()
        self.n_arms = len(embodiment.arms)

        def sid(kind, name):
            i = mujoco.mj_name2id(model, kind, prefix + name)
            if i < 0:
                raise UniwamError(f"{embodiment.name}: no {kind.name[6:].lower()} {prefix + name!r} in the scene model")
            return i

        OBJ = mujoco.mjtObj
        self._scene_root = sid(OBJ.mjOBJ_BODY, embodiment.root_body)
        self._scene_qadr = [np.array([model.jnt_qposadr[sid(OBJ.mjOBJ_JOINT, j)] for j in a.joints]) for a in embodiment.arms]
        self._scene_act = [np.array([sid(OBJ.mjOBJ_ACTUATOR, n) for n in a.actuators]) for a in embodiment.arms]
        self._scene_grip = [sid(OBJ.mjOBJ_ACTUATOR, a.gripper_actuator) for a in embodiment.arms]
        self._scene_eef = [sid(OBJ.mjOBJ_SITE, a.eef_site) for a in embodiment.arms]
        # gripper opening as the ctrl that would hold the actuator's current length:
        # force = gain * ctrl + b0 + b1 * length  ->  ctrl_eq = -(b0 + b1 * length) / gain
        self._grip_eq = []
        for g in self._scene_grip:
            gain, b0, b1 = model.actuator_gainprm[g, 0], model.actuator_biasprm[g, 0], model.actuator_biasprm[g, 1]
            if gain == 0 or b1 >= 0:
                raise UniwamError(f"{embodiment.name}: gripper actuator {model.actuator(g).name} is not position-like")
            self._grip_eq.append((gain, b0, b1))

        # ---- IK model (robot alone, arm joints only)
        ik = _IKModel(embodiment)
        self._ik = ik
        m = ik.model
        self._passive = [(mujoco.mj_name2id(m, OBJ.mjOBJ_BODY, b), sid(OBJ.mjOBJ_BODY, b),
                          sid(OBJ.mjOBJ_BODY, m.body(m.body_parentid[mujoco.mj_name2id(m, OBJ.mjOBJ_BODY, b)]).name))
                         for b in ik.passive_bodies]
        self._passive_ik = np.array([p[0] for p in self._passive], dtype=int)
        self._passive_scene = np.array([p[1] for p in self._passive], dtype=int)
        self._passive_parent = np.array([p[2] for p in self._passive], dtype=int)
        arm_joint_names = {j for a in embodiment.arms for j in a.joints} | set(embodiment.base.joints)
        self._passive_qadr = np.array([model.jnt_qposadr[sid(OBJ.mjOBJ_JOINT, j)] for j in ik.removed_joints
                                       if j not in arm_joint_names], dtype=int)
        self._passive_q = None
        self._ik_qadr = [np.array([m.jnt_qposadr[mujoco.mj_name2id(m, OBJ.mjOBJ_JOINT, j)] for j in a.joints]) for a in embodiment.arms]
        self._ik_idx = np.concatenate(self._ik_qadr)
        self._scene_idx = np.concatenate(self._scene_qadr)
        self._lo = m.jnt_range[:, 0].copy()
        self._hi = m.jnt_range[:, 1].copy()
        self.configuration = mink.Configuration(m)
        self._eef_names = [a.eef_site for a in embodiment.arms]
        self.tasks_frame = [
            mink.FrameTask(a.eef_site, "site", position_cost=cfg.position_cost,
                           orientation_cost=cfg.orientation_cost, lm_damping=cfg.lm_damping)
            for a in embodiment.arms
        ]
        self.task_posture = mink.PostureTask(m, cost=cfg.posture_cost)
        self.task_posture.set_target(ik.q_home)
        self.tasks = [*self.tasks_frame, self.task_posture]
        self.limits: list[mink.Limit] = [
            mink.ConfigurationLimit(m),
            mink.VelocityLimit(m, {m.joint(i).name: cfg.max_joint_velocity for i in range(m.njnt)}),
        ]
        pairs = self._collision_pairs(m)
        if pairs:
            self.limits.append(_ActiveRowsCollisionLimit(
                m, pairs, minimum_distance_from_collisions=cfg.collision_min_distance,
                collision_detection_distance=cfg.collision_detection_distance))
        self.collision_pairs = pairs
        # targets (world frame), per arm; None -> hold the pose at reset
        self._T_world_target: list[np.ndarray | None] = [None] * self.n_arms
        self._gripper = np.ones(self.n_arms)
        self.reset()

    # ------------------------------------------------------------------ setup
    def _collision_pairs(self, m: mujoco.MjModel):
        """Geom groups: distal links of each arm vs the other arm's, and vs the robot body."""
        arm_bodies, distal = [], []
        for a in self.embodiment.arms:
            first = m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, a.joints[0])]
            dist_b = m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, a.joints[min(self.config.distal_from_joint, len(a.joints) - 1)])]
            arm_bodies.append(self._subtree(m, first))
            distal.append(self._subtree(m, dist_b))
        all_arm = set().union(*arm_bodies)

        def geoms(bodies):
            return [g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies
                    and (m.geom_contype[g] or m.geom_conaffinity[g])]

        body_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] not in all_arm
                      and (m.geom_contype[g] or m.geom_conaffinity[g])]
        pairs = []
        dg = [geoms(d) for d in distal]
        if len(dg) == 2 and dg[0] and dg[1]:
            pairs.append((dg[0], geoms(arm_bodies[1])))
            pairs.append((geoms(arm_bodies[0]) , dg[1]))
        for d in dg:
            if d and body_geoms:
                pairs.append((d, body_geoms))
        return pairs

    @staticmethod
    def _subtree(m: mujoco.MjModel, root: int) -> set[int]:
        out = {root}
        for b in range(root + 1, m.nbody):
            if m.body_parentid[b] in out:
                out.add(b)
        return out

    # ------------------------------------------------------------------ state
    def T_world_base(self) -> np.ndarray:
        """Pose (4, 4) of the robot's root body in the scene world."""
        return _body_pose(self.data, self._scene_root)

    def _sync_passive(self, force: bool = False) -> None:
        """Copy the scene's parent-relative poses of the IK model's jointless bodies.

        Skipped while the removed joints (torso lift, fingers) have not moved by > 1e-4 (m or rad).
        """
        if not self._passive_ik.size:
            return
        d = self.data
        qj = d.qpos[self._passive_qadr]
        if not force and self._passive_q is not None and np.abs(qj - self._passive_q).max() <= 1e-4:
            return
        self._passive_q = qj.copy()
        Rp = d.xmat[self._passive_parent].reshape(-1, 3, 3)  # (n, 3, 3)
        dp = d.xpos[self._passive_scene] - d.xpos[self._passive_parent]  # (n, 3)
        m = self._ik.model
        m.body_pos[self._passive_ik] = np.einsum("nji,nj->ni", Rp, dp)  # R_parent^T dp
        a, b = d.xquat[self._passive_parent], d.xquat[self._passive_scene]  # (n, 4) wxyz
        w1, x1, y1, z1 = a[:, 0], -a[:, 1], -a[:, 2], -a[:, 3]  # conj(q_parent)
        w2, x2, y2, z2 = b.T
        q = m.body_quat
        ids = self._passive_ik
        q[ids, 0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        q[ids, 1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
        q[ids, 2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
        q[ids, 3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2

    def measured_q(self) -> np.ndarray:
        """Scene arm joint positions in IK-model order."""
        q = np.empty(self._ik.model.nq)
        q[self._ik_idx] = self.data.qpos[self._scene_idx]
        return q

    def reset(self) -> None:
        """Re-sync the IK state from the scene and hold each arm's current EEF pose."""
        self._sync_passive(force=True)
        self.configuration.update(np.clip(self.measured_q(), self._lo, self._hi))
        T_wb = self.T_world_base()
        for i, s in enumerate(self._eef_names):
            T_b_eef = self.configuration.get_transform_frame_to_world(s, "site").as_matrix()
            self._T_world_target[i] = T_wb @ T_b_eef
            self._gripper[i] = self.data.ctrl[self._scene_grip[i]]

    # ------------------------------------------------------------------ targets
    def _frame_T_world(self, T_world_cam) -> np.ndarray:
        """World pose of the action frame (OpenCV camera, or the root body for frame="base")."""
        if self.frame == "base":
            return self.T_world_base()
        if T_world_cam is None:
            raise InvalidActionError('frame="camera" needs T_world_cam (4, 4), got None')
        return _check_T(T_world_cam, "T_world_cam")

    def parse_action(self, action, T_world_cam=None) -> tuple[list[np.ndarray], np.ndarray]:
        """Validate a 20-D action; return its world targets (4, 4) per arm and grippers (n_arms,).

        Pure: nothing is stored, so a whole chunk can be checked before any of it runs.
        Raises :class:`InvalidActionError` (a ``ValueError``) naming the problem.
        """
        a = np.asarray(action, dtype=float)
        if a.shape != (ACTION_DIM,):
            raise InvalidActionError(f"manipulation action must have shape ({ACTION_DIM},), got {a.shape}")
        T_w_f = self._frame_T_world(T_world_cam)
        targets, grips = [], []
        for i, arm in enumerate(self.embodiment.arms):
            s = a[ARM_DIM * i: ARM_DIM * (i + 1)]
            if not np.all(np.isfinite(s)):
                bad = [k for k in range(ARM_DIM) if not np.isfinite(s[k])]
                raise InvalidActionError(f"arm {arm.name!r} (slot {i}) has NaN/inf at dims {[ARM_DIM * i + k for k in bad]}")
            if not 0.0 <= s[9] <= 1.0:
                raise InvalidActionError(f"arm {arm.name!r} gripper must be in [0, 1], got {s[9]!r}")
            try:
                R = geo.rot6d_to_matrix(s[3:9])
            except ValueError as e:
                raise InvalidActionError(f"arm {arm.name!r}: {e}") from None
            targets.append(T_w_f @ geo.make_T(R, s[:3]))
            grips.append(s[9])
        return targets, np.array(grips)

    def set_target(self, action, T_world_cam=None) -> None:
        """Validate a 20-D action and store its targets in the world frame.

        ``T_world_cam`` is the OpenCV pose of the main camera when the action was produced
        (required for ``frame="camera"``, ignored for ``frame="base"``). Raises
        :class:`InvalidActionError` (a ``ValueError``) naming the problem; nothing changes then.
        """
        self._T_world_target, self._gripper = self.parse_action(action, T_world_cam)

    def set_world_targets(self, T_world_eef: list[np.ndarray], gripper=None) -> None:
        """Targets given directly as world poses (tests, scripted experts)."""
        if len(T_world_eef) != self.n_arms:
            raise InvalidActionError(f"need {self.n_arms} world targets, got {len(T_world_eef)}")
        Ts = [_check_T(T, f"T_world_eef[{i}]") for i, T in enumerate(T_world_eef)]
        g = self._gripper if gripper is None else np.asarray(gripper, dtype=float).reshape(self.n_arms)
        if not np.all((g >= 0) & (g <= 1)):
            raise InvalidActionError(f"gripper must be in [0, 1], got {g}")
        self._T_world_target = Ts
        self._gripper = g.copy()

    # ------------------------------------------------------------------ control
    def tick(self, dt: float) -> np.ndarray:
        """One IK step of ``dt`` seconds; writes arm and gripper ctrl. Returns the IK q."""
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt=}")
        cfg = self.config
        self._sync_passive()
        q_meas = self.measured_q()
        q = self.configuration.data.qpos
        if np.abs(q - q_meas).max() > cfg.resync_threshold:
            q[:] = q_meas
        np.clip(q, self._lo, self._hi, out=q)
        self.configuration.update()
        T_bw = geo.invert(self.T_world_base())
        for task, T in zip(self.tasks_frame, self._T_world_target, strict=True):
            task.set_target(mink.SE3.from_matrix(T_bw @ T))
        v = self._solve(dt)
        mujoco.mj_integratePos(self._ik.model, q, v, dt)
        np.clip(q, self._lo, self._hi, out=q)
        ctrl = self.data.ctrl
        for qi, act, g, grip in zip(self._ik_qadr, self._scene_act, self._scene_grip, self._gripper, strict=True):
            ctrl[act] = q[qi]
            ctrl[g] = grip
        return q.copy()

    def _solve(self, dt: float) -> np.ndarray:
        """mink's QP (``mink.build_ik``: tasks + limits) solved once; zero velocity if infeasible.

        Equivalent to ``mink.solve_ik(..., safety_break=False)`` (q is clipped into its limits
        beforehand); with DAQP installed it is called directly, skipping qpsolvers' conversions.
        """
        cfg = self.config
        problem = mink.build_ik(self.configuration, self.tasks, dt, damping=cfg.damping, limits=self.limits)
        if daqp is not None and cfg.solver == "daqp":
            G, h = problem.G, problem.h
            if G is None:
                G, h = np.zeros((0, problem.P.shape[0])), np.zeros(0)
            x, _, flag, _ = daqp.solve(problem.P, problem.q, G, h, np.full(h.shape, -1e30))
            found = flag >= 1
        else:
            sol = qpsolvers.solve_problem(problem, solver=cfg.solver)
            x, found = sol.x, sol.found
        if not found or x is None or not np.all(np.isfinite(x)):
            return np.zeros(self._ik.model.nv)  # hold; residual() reports the error
        return x / dt

    # ------------------------------------------------------------------ readouts
    def eef_world(self) -> list[np.ndarray]:
        """Measured EEF poses (4, 4) in the world, per arm."""
        return [_site_pose(self.data, s) for s in self._scene_eef]

    def gripper_state(self) -> np.ndarray:
        """Measured opening fraction per arm: 0 closed .. 1 open."""
        L = self.data.actuator_length
        return np.array([np.clip(-(b0 + b1 * L[g]) / gain, 0.0, 1.0)
                         for g, (gain, b0, b1) in zip(self._scene_grip, self._grip_eq, strict=True)])

    def gripper_command(self) -> np.ndarray:
        """(n_arms,) commanded gripper opening in [0, 1], the position target of the last tick.

        It differs from :meth:`gripper_state` while an object is held: the fingers stop on the
        object (state ~0.3-0.4) while the command stays 0, and that gap is the grip force."""
        return np.asarray(self._gripper, dtype=float).copy()

    def eef_pose_cam(self, T_world_cam=None) -> np.ndarray:
        """(2, 10) EEF poses in the action representation and frame; absent arm zeros."""
        T_f_w = geo.invert(self._frame_T_world(T_world_cam))
        out = np.zeros((2, ARM_DIM))
        for i, (T, g) in enumerate(zip(self.eef_world(), self.gripper_state(), strict=True)):
            out[i] = geo.T_to_pose10(T_f_w @ T, g)
        return out

    def residual(self) -> np.ndarray:
        """(n_arms, 2): measured EEF vs target, position [m] and rotation [rad]."""
        out = np.zeros((self.n_arms, 2))
        for i, (T, Tt) in enumerate(zip(self.eef_world(), self._T_world_target, strict=True)):
            out[i, 0] = np.linalg.norm(T[:3, 3] - Tt[:3, 3])
            out[i, 1] = geo.rotation_angle(T[:3, :3], Tt[:3, :3])
        return out

    def ik_residual(self) -> np.ndarray:
        """(n_arms, 2): the IK model's EEF vs target (what the solver sees), [m], [rad]."""
        T_wb = self.T_world_base()
        out = np.zeros((self.n_arms, 2))
        for i, (s, Tt) in enumerate(zip(self._eef_names, self._T_world_target, strict=True)):
            T = T_wb @ self.configuration.get_transform_frame_to_world(s, "site").as_matrix()
            out[i] = np.linalg.norm(T[:3, 3] - Tt[:3, 3]), geo.rotation_angle(T[:3, :3], Tt[:3, :3])
        return out
