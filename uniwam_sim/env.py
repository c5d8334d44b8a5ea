"""The simulation env: one robot (mobile or fixed) in one scene, stepped a chunk at a time.

Data contract (one ``step`` executes one action chunk):

- observation ``{"images": {role: uint8 (H, W, 3)}, "state": float32 (S,), "instruction": str}``
  (with the manip stream also ``"T_base_cam"`` float32 (4, 4): the main camera pose in the robot
  base frame)
  plus ``"privileged"`` (world base pose, MAP, reference path) when the env is made with
  ``privileged=True`` (scripted experts only). Roles: ``nav``, ``manip``, ``wrist_left``,
  ``wrist_right`` on mobile robots. ``state`` = per arm [joint positions (rad), gripper opening
  (0 closed .. 1 open)], then base body velocity (v m/s, omega rad/s).
- action ``{"nav": (H, 3)}`` for the ``pose`` interface (see :mod:`uniwam_sim.controllers.base`
  for ``velocity`` (H, 2), ``waypoint`` (H, 2|3) and ``primitive`` (H,) codes), and/or
  ``{"manip": (H, 20)}``: per arm [xyz (3), rot6d (6), gripper in [0, 1]] x 2, each row a target
  end-effector pose in the main camera's OpenCV frame (x right, y down, z forward) at chunk
  start (``manip_frame="base"``: the robot base frame). Single-arm robots ignore slot 1. Both
  streams run in the same ticks when both are given; the camera is rigid on the robot, so while
  a nonzero nav chunk drives the base the arm targets ride with it (``arms_ride_base``; False:
  they stay world-fixed over the chunk, the execution before 2026-12-18). Fixed robots take
  ``manip`` only.
- ``info``: ``base_pose`` (world x, y, theta), ``map`` (x, y, theta), ``start_distance`` (m),
  ``range``, ``pos_error_m``, ``head_error_rad``, ``ticks``, ``max_ticks``, ``success`` (None where
  the task defines none) and ``initial_config`` (enough to replay the episode's start exactly);
  with the manip stream also ``eef_cam`` (2, 10), each arm's EEF pose in the action's
  representation and frame (absent arm zeros), and ``arm_residual`` (n_arms, 2) [m, rad].

Time: policy ticks at ``control_hz`` (15 Hz); each tick runs ``substeps`` physics steps.
A chunk's first ``execute_steps`` waypoints are executed (all of them when None).
"""

from __future__ import annotations

import math
import string
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from . import embodiments, se2
from .controllers.base import BaseController, PrimitiveSpec, primitives_to_poses, waypoints_to_poses
from .errors import check_name
from .render import Renderer

__all__ = ["NAV_INTERFACES", "MobileEnv", "SimEnv"]

NAV_INTERFACES = {"pose": 3, "velocity": 2, "waypoint": None, "primitive": 0}
MAX_HORIZON = 256
IGNORED_ACTION_KEYS = frozenset({"aux", "server_timing", "policy_timing"})  # predictions and timing


def _quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


class SimEnv(gym.Env):
    """A robot in a scene, driven by navigation and/or manipulation chunks.

    The task object (see :class:`uniwam_tasks.map_nav.MapNavTask`) chooses the scene, the target
    and the start pose at reset, and scores the episode; the env owns physics, control and
    rendering. ``task.streams`` names the streams the task uses ("nav", "manip").
    ``observe_images=False`` leaves the camera images out of every observation (``obs["images"]``
    is ``{}``): for policies that never look at them (stand still, the scripted experts), whose
    episodes then cost no rendering; ``render()`` and the recorders still render.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}
    ROBOT_PREFIX = "robot/"

    def __init__(
        self,
        task,
        embodiment: str = "cobot_magic",
        *,
        seed: int | None = None,
        image_size: tuple[int, int] = (384, 320),
        cameras: tuple[str, ...] | None = None,
        render_quality: str = "fast",
        control_hz: float = 15.0,
        substeps: int = 16,
        execute_steps: int | None = 16,
        nav_interface: str = "pose",
        primitive_spec: PrimitiveSpec | None = None,
        privileged: bool = False,
        manip_frame: str = "camera",
        meshes: bool | str = False,
        observe_images: bool = True,
        arms_ride_base: bool = True,
    ):
        super().__init__()
        self.task = task
        self.embodiment = embodiments.load(embodiment)
        self.streams = tuple(getattr(task, "streams", ("nav",)))
        if "nav" in self.streams and not self.embodiment.is_mobile:
            raise ValueError(f"task {task.name!r} navigates, but {embodiment!r} has a fixed base; "
                             f"mobile embodiments: {[n for n in embodiments.names() if embodiments.load(n).is_mobile]}")
        self.manip_frame = check_name("manipulation frame", manip_frame, ("camera", "base"))
        if meshes not in (True, False, "auto"):
            raise ValueError(f"meshes must be True, False or 'auto'; got {meshes!r}")
        self.meshes = meshes  # Menagerie visual meshes (from disk, never downloaded)
        self.nav_interface = check_name("navigation interface", nav_interface, NAV_INTERFACES)
        roles = tuple(self.embodiment.cameras) if cameras is None else tuple(cameras)
        for role in roles:
            check_name(f"camera role of {embodiment}", role, self.embodiment.cameras)
        self.roles = roles
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.render_quality = render_quality
        self.control_dt = 1.0 / float(control_hz)
        self.substeps = int(substeps)
        if execute_steps is not None and execute_steps < 1:
            raise ValueError(f"execute_steps must be >= 1 or None; got {execute_steps}")
        self.execute_steps = execute_steps
        self.primitive_spec = primitive_spec or PrimitiveSpec()
        self.privileged = privileged
        if not isinstance(observe_images, bool):
            raise ValueError(f"observe_images must be True or False; got {observe_images!r}")
        self.observe_images = observe_images
        if not isinstance(arms_ride_base, bool):
            raise ValueError(f"arms_ride_base must be True or False; got {arms_ride_base!r}")
        self.arms_ride_base = arms_ride_base
        self.controller = BaseController(self.embodiment.base, self.control_dt) if "nav" in self.streams else None
        self.arms = None  # ArmController, built with the scene when the task has the manip stream
        self.tick_hooks: list[Callable[[MobileEnv], None]] = []
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.renderer: Renderer | None = None
        self._scene_key: Any = None
        self._seed = seed
        self._episode_index = 0
        self.episode: dict[str, Any] = {}
        self.trajectory: list[np.ndarray] = []  # world base pose after every tick
        w, h = self.image_size
        obs_spaces = {
            "images": gym.spaces.Dict({r: gym.spaces.Box(0, 255, (h, w, 3), np.uint8)
                                       for r in (roles if observe_images else ())}),
            "state": gym.spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float32),
            "instruction": gym.spaces.Text(max_length=512, charset=string.printable),
        }
        if "manip" in self.streams:  # main camera pose (OpenCV axes) in the robot base (root-body) frame
            obs_spaces["T_base_cam"] = gym.spaces.Box(-np.inf, np.inf, (4, 4), np.float32)
        self.observation_space = gym.spaces.Dict(obs_spaces)
        spaces = {}
        if "nav" in self.streams:
            spaces["nav"] = self._nav_space()
        if "manip" in self.streams:
            spaces["manip"] = gym.spaces.Box(-np.inf, np.inf, (32, 20), np.float32)
        self.action_space = gym.spaces.Dict(spaces)

    # ------------------------------------------------------------------ spaces and names
    def _nav_space(self):
        h = MAX_HORIZON
        if self.nav_interface == "primitive":
            return gym.spaces.MultiDiscrete([4] * 32)
        d = NAV_INTERFACES[self.nav_interface] or 3
        return gym.spaces.Box(-np.inf, np.inf, (min(h, 32), d), np.float32)

    @property
    def state_dim(self) -> int:
        return sum(len(a.joints) + 1 for a in self.embodiment.arms) + (2 if self.embodiment.is_mobile else 0)

    def renderer_quality_shadows(self) -> bool:
        from .render import RENDER_QUALITY

        return RENDER_QUALITY[self.render_quality].shadows

    def _name(self, name: str) -> str:
        return self.ROBOT_PREFIX + name

    # ------------------------------------------------------------------ scene
    def _build(self, scene_spec: mujoco.MjSpec, mount_pose=(0.0, 0.0, 0.0)) -> None:
        """Attach the robot and compile. Mobile robots sit at the origin and move by their base
        joints; fixed ones are mounted at ``mount_pose`` (x, y, yaw)."""
        from .menagerie import robot_spec

        robot = robot_spec(self.embodiment.name, meshes=self.meshes)
        home, home_ctrl = self._home_key(robot)
        x, y, yaw = (0.0, 0.0, 0.0) if self.embodiment.is_mobile else mount_pose
        frame = scene_spec.worldbody.add_frame(pos=[x, y, 0.0], quat=_quat_yaw(yaw))
        scene_spec.attach(robot, prefix=self.ROBOT_PREFIX, frame=frame)
        for key in list(scene_spec.keys):  # the robot's keyframes do not cover the scene
            scene_spec.delete(key)
        scene_spec.option.timestep = self.control_dt / self.substeps
        if self.renderer is not None:
            self.renderer.close()
        self.model = scene_spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, self._name(n))  # noqa: E731
        aid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, self._name(n))  # noqa: E731
        b = self.embodiment.base
        if self.embodiment.is_mobile:
            self._base_qadr = np.array([m.jnt_qposadr[jid(j)] for j in b.joints])
            self._base_vadr = np.array([m.jnt_dofadr[jid(j)] for j in b.joints])
            self._base_ctrl = np.array([aid(a) for a in b.actuators])
        self._root_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self._name(self.embodiment.root_body))
        self._arm_qadr = [np.array([m.jnt_qposadr[jid(j)] for j in arm.joints]) for arm in self.embodiment.arms]
        self._grip_ctrl = [aid(arm.gripper_actuator) for arm in self.embodiment.arms]
        self._arm_ctrl = [np.array([aid(a) for a in arm.actuators]) for arm in self.embodiment.arms]
        self._home = {self._name(k): v for k, v in home.items()}
        self._home_ctrl = {aid(k): v for k, v in home_ctrl.items() if aid(k) >= 0}
        self._cameras = {r: self._name(self.embodiment.cameras[r]) for r in self.roles}
        self.renderer = Renderer(m, *self.image_size, quality=self.render_quality)
        if "manip" in self.streams:
            from .calibration import main_camera_role
            from .controllers.arm import ArmController

            self.arms = ArmController(m, self.data, self.embodiment, prefix=self.ROBOT_PREFIX, frame=self.manip_frame)
            self._main_cam = self._name(self.embodiment.cameras[main_camera_role(self.embodiment)])

    def _home_key(self, robot_spec: mujoco.MjSpec) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """The robot's ``home`` keyframe: joint name -> qpos slice, actuator name -> ctrl."""
        m = robot_spec.copy().compile()
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, self.embodiment.home_key)
        qpos = m.key_qpos[key] if key >= 0 else m.qpos0
        out = {}
        for j in range(m.njnt):
            adr = m.jnt_qposadr[j]
            n = {0: 7, 1: 4, 2: 1, 3: 1}[int(m.jnt_type[j])]
            out[m.joint(j).name] = np.array(qpos[adr:adr + n])
        ctrl = {m.actuator(a).name: float(m.key_ctrl[key][a]) for a in range(m.nu)} if key >= 0 else {}
        return out, ctrl

    def _place_robot(self, pose) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for j in range(m.njnt):
            name = m.joint(j).name
            if name in self._home:
                adr = m.jnt_qposadr[j]
                d.qpos[adr:adr + len(self._home[name])] = self._home[name]
        if self.embodiment.is_mobile:
            d.qpos[self._base_qadr] = pose
        # Position actuators hold the home posture (torso lifts included: keyframe ctrl).
        for a, v in self._home_ctrl.items():
            d.ctrl[a] = v
        for arm_q, arm_c, g in zip(self._arm_qadr, self._arm_ctrl, self._grip_ctrl, strict=True):
            d.ctrl[arm_c] = d.qpos[arm_q]
            d.ctrl[g] = 1.0
        mujoco.mj_forward(m, d)
        if self.controller is not None:
            self.controller.reset()
        if self.arms is not None:
            self.arms.reset()

    # ------------------------------------------------------------------ state
    @property
    def base_pose(self) -> np.ndarray:
        """World base pose (x, y, theta), metres and radians (fixed robots: the root body's)."""
        if not self.embodiment.is_mobile:
            x, y = self.data.xpos[self._root_body][:2]
            R = self.data.xmat[self._root_body].reshape(3, 3)
            return np.array([x, y, math.atan2(R[1, 0], R[0, 0])])
        q = self.data.qpos[self._base_qadr]
        return np.array([q[0], q[1], se2.wrap_angle(q[2])])

    def T_world_main_cam(self) -> np.ndarray:
        """(4, 4) pose of the main camera (manip head camera on mobile robots), OpenCV frame."""
        from .calibration import T_world_cam

        return T_world_cam(self.model, self.data, self._main_cam)

    def _body_velocity(self) -> np.ndarray:
        v = self.data.qvel[self._base_vadr]
        yaw = self.data.qpos[self._base_qadr[2]]
        return np.array([math.cos(yaw) * v[0] + math.sin(yaw) * v[1], v[2]])

    def _state(self) -> np.ndarray:
        parts = []
        m = self.model
        for arm_q, g in zip(self._arm_qadr, self._grip_ctrl, strict=True):
            parts.append(self.data.qpos[arm_q])
            lo, hi = m.actuator_ctrlrange[g]
            parts.append([(self.data.ctrl[g] - lo) / max(hi - lo, 1e-9)])
        if self.embodiment.is_mobile:
            parts.append(self._body_velocity())
        return np.concatenate(parts).astype(np.float32)

    def render_images(self) -> dict[str, np.ndarray]:
        return self.renderer.render_many(self.data, self._cameras)

    def render(self):
        return self.renderer.render(self.data, self._cameras[self.roles[0]])

    def _obs(self) -> dict:
        obs = {"images": self.render_images() if self.observe_images else {}, "state": self._state(),
               "instruction": self.episode["instruction"]}
        if self.arms is not None:  # lets a base-frame policy return camera-frame targets
            from .geometry import invert

            obs["T_base_cam"] = (invert(self.arms.T_world_base()) @ self.T_world_main_cam()).astype(np.float32)
        if self.privileged:
            priv = {"base_pose": self.base_pose.astype(np.float32)}
            for key in ("map", "reference_path"):  # tasks without navigation have neither
                if self.episode.get(key) is not None:
                    priv[key] = np.asarray(self.episode[key], np.float32)
            obs["privileged"] = priv
        return obs

    def _info(self) -> dict:
        pose = self.base_pose
        info = {
            "base_pose": pose,
            "ticks": self.ticks,
            "max_ticks": self.max_ticks,
            "initial_config": self.episode["initial_config"],
        }
        if self.arms is not None:
            info["eef_cam"] = self.arms.eef_pose_cam(self.T_world_main_cam() if self.manip_frame == "camera" else None)
            info["arm_residual"] = self.arms.residual()
        info.update(self.task.info(self, pose))
        return info

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            base = 0 if self._seed is None else self._seed
            seed = int(np.random.SeedSequence([base, self._episode_index]).generate_state(1)[0])
        self._episode_index += 1
        episode = self.task.sample_episode(self, int(seed), options or {})
        key = episode["scene_key"] if self.embodiment.is_mobile else (episode["scene_key"], tuple(episode["start_pose"]))
        if key != self._scene_key:
            self._build(episode["scene_spec_fn"](), mount_pose=episode["start_pose"])
            self._scene_key = key
        self.episode = episode
        self._place_robot(episode["start_pose"])
        if hasattr(self.task, "initialize"):  # tasks place their objects here (after the robot)
            self.task.initialize(self, episode)
            mujoco.mj_forward(self.model, self.data)
        self.ticks = 0
        self.max_ticks = int(episode["max_ticks"])
        self.trajectory = [self.base_pose]
        self.last_action = None
        return self._obs(), self._info()


    def _validate_nav(self, raw) -> np.ndarray:
        arr = np.asarray(raw)
        iface = self.nav_interface
        d = NAV_INTERFACES[iface]
        expect = {"pose": "(H, 3) float", "velocity": "(H, 2) float", "waypoint": "(H, 2) or (H, 3) float",
                  "primitive": "(H,) int codes in {0, 1, 2, 3}"}[iface]
        if iface == "primitive":
            ok = arr.ndim == 1 and 1 <= len(arr) <= MAX_HORIZON and np.issubdtype(arr.dtype, np.integer)
            if not ok or not np.isin(arr, [0, 1, 2, 3]).all():
                raise ValueError(f"action['nav'] must be {expect}; got shape {arr.shape} dtype {arr.dtype}")
            return arr.astype(np.int64)
        shape_ok = arr.ndim == 2 and 1 <= arr.shape[0] <= MAX_HORIZON and (
            arr.shape[1] == d if d else arr.shape[1] in (2, 3))
        if not shape_ok or not np.issubdtype(arr.dtype, np.floating):
            raise ValueError(f"action['nav'] must be {expect} with 1 <= H <= {MAX_HORIZON}; got shape {arr.shape} dtype {arr.dtype}")
        if not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise ValueError(f"action['nav'] must be finite; got {arr[tuple(bad)]} at index {tuple(bad)}")
        return arr.astype(np.float64)

    def _validate_manip(self, raw, T_world_frame) -> list:
        """(H, 20) chunk -> per-row (world targets, grippers), every row checked before any runs."""
        arr = np.asarray(raw)
        if arr.ndim != 2 or arr.shape[1] != 20 or not 1 <= arr.shape[0] <= MAX_HORIZON or not np.issubdtype(arr.dtype, np.floating):
            raise ValueError(f"action['manip'] must be (H, 20) float with 1 <= H <= {MAX_HORIZON}; got shape {arr.shape} dtype {arr.dtype}")
        rows = []
        for k, row in enumerate(arr.astype(np.float64)):
            try:
                rows.append(self.arms.parse_action(row, T_world_frame))
            except ValueError as e:
                raise type(e)(f"action['manip'][{k}]: {e}") from None
        return rows

    def _validate(self, action) -> dict:
        if not isinstance(action, dict):
            raise ValueError(f"action must be a dict of stream chunks like {{'nav': (H, 3)}}; got {type(action).__name__}")
        unknown = set(action) - set(self.streams) - IGNORED_ACTION_KEYS
        if unknown:
            raise ValueError(f"unknown action keys {sorted(unknown)}; this env takes {list(self.streams)} "
                             f"(and ignores {sorted(IGNORED_ACTION_KEYS)})")
        if not any(k in action for k in self.streams):
            raise ValueError(f"action has no chunk for any stream of this env: {list(self.streams)}")
        if self.data is None:
            raise RuntimeError("call reset() before step()")
        out = {}
        if "nav" in action:
            out["nav"] = self._validate_nav(action["nav"])
        if "manip" in action:
            T = self.T_world_main_cam() if self.manip_frame == "camera" else None
            out["manip"] = self._validate_manip(action["manip"], T)
        return out

    def _nav_plan(self, chunk) -> tuple[str, list]:
        """Per-tick base commands for a validated nav chunk: ("track", refs) or ("hold", vels)."""
        iface = self.nav_interface
        if iface == "velocity":
            n = len(chunk) if self.execute_steps is None else min(len(chunk), self.execute_steps)
            return "hold", list(chunk[:n])
        if iface == "primitive":
            rel = primitives_to_poses(chunk, self.primitive_spec, self.control_dt)
            n = len(rel)  # primitives run to completion
        else:
            rel = chunk if iface == "pose" else waypoints_to_poses(chunk)
            n = len(rel) if self.execute_steps is None else min(len(rel), self.execute_steps)
        refs = se2.compose(self.base_pose, np.vstack([np.zeros(3), rel[:n]]))  # (n+1, 3) world targets
        return "track", [(refs[k], refs[k + 1]) for k in range(n)]

    def step(self, action):
        """Execute one chunk per stream (both in the same ticks); invalid input changes nothing."""
        chunks = self._validate(action)
        self.last_action = action
        nav = self._nav_plan(chunks["nav"]) if "nav" in chunks else None
        manip = chunks.get("manip")
        if manip is not None and self.execute_steps is not None:
            manip = manip[: self.execute_steps]
        n = max(len(nav[1]) if nav else 0, len(manip) if manip else 0)
        # Per-tick arm targets: world poses, or (in_base) poses in the base frame of the chunk
        # start, put back in the world at every tick's base pose so that they ride with a moving
        # base. The main camera is rigid on the robot, so a camera-frame arm chunk rides while a
        # nonzero nav chunk drives the base in the same step, as a real arm controller working in
        # its base frame executes it (world-fixed targets would trail the base by up to a chunk's
        # travel); with the base parked (no nav chunk, or an all-zero one) its targets stay the
        # world poses they name at chunk start. No arm chunk: the arms hold their pose on the base.
        arm_rows, in_base = manip, False
        if self.arms is not None:
            if manip is None:
                arm_rows, in_base = [(self.arms.eef_world(), None)], True
            elif self.arms_ride_base and "nav" in chunks and bool(np.any(chunks["nav"] != 0)):
                in_base = True
            if in_base:
                from .geometry import invert

                T_base_world = invert(self.arms.T_world_base())
                arm_rows = [([T_base_world @ T for T in targets], grips) for targets, grips in arm_rows]
        truncated = False
        for k in range(n):
            if self.ticks >= self.max_ticks:
                truncated = True
                break
            if nav is not None:
                if k < len(nav[1]):
                    if nav[0] == "hold":
                        self.controller.hold_velocity(*nav[1][k])
                    else:
                        self.controller.track(self.base_pose, *nav[1][k])
                elif nav[0] == "hold":
                    self.controller.stop()
                else:
                    self.controller.track(self.base_pose, nav[1][-1][1], nav[1][-1][1])  # hold the end pose
            elif self.controller is not None:
                # no nav chunk: the base is commanded to rest (not left at the last chunk's
                # velocity, which the controller would otherwise go on writing every substep)
                self.controller.stop()
            if arm_rows is not None:
                targets, grips = arm_rows[min(k, len(arm_rows) - 1)]
                if in_base:
                    T_world_base = self.arms.T_world_base()
                    targets = [T_world_base @ T for T in targets]
                self.arms.set_world_targets(targets, grips)  # grips None: the gripper keeps its command
            self._tick()
        truncated = truncated or self.ticks >= self.max_ticks
        info = self._info()
        reward = -float(info.get("pos_error_m") or 0.0)
        return self._obs(), reward, False, truncated, info

    def _tick(self) -> None:
        m, d = self.model, self.data
        sub_dt = m.opt.timestep
        yaw_adr = self._base_qadr[2] if self.controller is not None else None
        if self.arms is not None:
            self.arms.tick(self.control_dt)
        for _ in range(self.substeps):
            if self.controller is not None:
                self.controller.write(d, yaw=float(d.qpos[yaw_adr]), substep_dt=sub_dt, ctrl_ids=self._base_ctrl)
            mujoco.mj_step(m, d)
        self.ticks += 1
        self.trajectory.append(self.base_pose)
        for hook in self.tick_hooks:
            hook(self)

    def close(self):
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


MobileEnv = SimEnv  # the name the first version used
