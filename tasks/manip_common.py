"""Shared parts of the manipulation tasks: props, fixtures, the task base class and predicates.

A manipulation task lays its props out in a **work frame** W on a table top:

- fixed robots (dual FR3, single arm): W is the world frame shifted up to the table top
  (z = 0.75), x pointing away from the robot mount;
- the Cobot Magic (mobile base): W sits on the front-edge midpoint of the table it works at,
  x pointing into the table (away from the robot), z up, origin at the table-top height.

The layout (every prop's work-frame ``(x, y, yaw)`` plus fixture poses) is drawn from the
episode seed, stored in ``initial_config`` and replayed exactly from
``options["initial_config"]``. Props are free bodies with ``condim=4`` contacts (torsional
friction keeps grasped props from spinning in the parallel grippers); fixtures (trays, racks,
machines) are static bodies compiled into the scene.

Scene-side units: metres, radians, kilograms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from uniwam_sim import geometry as geo

__all__ = [
    "COLORS", "Fixture", "ManipTask", "Prop", "add_prop", "add_tray", "empty_table_scene", "in_box",
    "prop_pose", "sample_positions", "yaw_T",
]

COLORS = {
    "red": (0.85, 0.15, 0.12, 1.0), "green": (0.15, 0.7, 0.2, 1.0), "blue": (0.15, 0.3, 0.9, 1.0),
    "yellow": (0.95, 0.8, 0.1, 1.0), "white": (0.92, 0.92, 0.9, 1.0), "orange": (0.95, 0.5, 0.1, 1.0),
    "purple": (0.55, 0.2, 0.7, 1.0), "grey": (0.55, 0.56, 0.58, 1.0), "black": (0.12, 0.12, 0.13, 1.0),
    "silver": (0.75, 0.76, 0.8, 1.0), "brown": (0.45, 0.3, 0.18, 1.0), "clear": (0.75, 0.85, 0.95, 0.6),
}
PROP_FRICTION = (1.2, 0.05, 0.002)  # torsional 0.05: grasped props do not swing about the finger axis
PROP_CONTYPE = 3  # collides with the robot/table (bit 1) and the floor (bit 2)


@dataclass(frozen=True)
class Prop:
    """A free-body prop. ``shape``: box (size = half extents), cylinder (radius, half height),
    sphere (radius,), cup (outer radius, half height, wall thickness; open at the top)."""

    name: str
    shape: str
    size: tuple[float, ...]
    color: str = "red"
    mass: float = 0.08
    kind: str = ""  # task-level category (e.g. "medicine", "part", "cube")

    @property
    def half_height(self) -> float:
        return self.size[0] if self.shape == "sphere" else self.size[-1] if self.shape == "box" else self.size[1]

    @property
    def grip_width(self) -> float:
        """Width between the fingers for a top-down grasp across the prop's y axis [m]."""
        return 2 * (self.size[1] if self.shape == "box" else self.size[0])


@dataclass(frozen=True)
class Fixture:
    """A static fixture placed at work-frame (x, y, yaw); ``build(body)`` adds its geoms."""

    name: str
    pose: tuple[float, float, float]
    params: dict = field(default_factory=dict)


def yaw_T(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return geo.make_T(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), [x, y, z])


def _quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def empty_table_scene() -> mujoco.MjSpec:
    """A floor and lights: the fixed robots bring their own table."""
    spec = mujoco.MjSpec()
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    wb = spec.worldbody
    floor = wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05], rgba=[0.5, 0.5, 0.52, 1])
    floor.contype = floor.conaffinity = 2
    wb.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=[0.3, 0.2, -1.0], pos=[0, 0, 3.0],
                 diffuse=[0.5, 0.5, 0.5], specular=[0.1, 0.1, 0.1], castshadow=False)
    return spec


def _geom(body, name, gtype, size, pos=(0, 0, 0), rgba=(1, 1, 1, 1), quat=None, **kw):
    g = body.add_geom(name=name, type=gtype, size=list(size) + [0] * (3 - len(size)), pos=list(pos), rgba=list(rgba), **kw)
    if quat is not None:
        g.quat = list(quat)
    return g


def add_prop(parent, prop: Prop, T_world=None) -> None:
    """A free body named ``prop.name`` (joint ``<name>_free``) at ``T_world`` (default: origin)."""
    T = np.eye(4) if T_world is None else T_world
    body = parent.add_body(name=prop.name, pos=list(T[:3, 3]))
    body.add_freejoint(name=f"{prop.name}_free")
    rgba = COLORS[prop.color]
    kw = dict(condim=4, friction=list(PROP_FRICTION), contype=PROP_CONTYPE, conaffinity=PROP_CONTYPE,
              solref=[0.005, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
              priority=2)  # above the fingers' priority 1: prop contacts keep condim 4 (torsional friction)
    G = mujoco.mjtGeom
    if prop.shape == "box":
        _geom(body, f"{prop.name}/g", G.mjGEOM_BOX, prop.size, rgba=rgba, mass=prop.mass, **kw)
    elif prop.shape == "cylinder":
        _geom(body, f"{prop.name}/g", G.mjGEOM_CYLINDER, prop.size, rgba=rgba, mass=prop.mass, **kw)
    elif prop.shape == "sphere":
        _geom(body, f"{prop.name}/g", G.mjGEOM_SPHERE, prop.size, rgba=rgba, mass=prop.mass, **kw)
    elif prop.shape == "cup":
        r, hh, t = prop.size
        n = 12
        m = prop.mass / (n + 1)
        _geom(body, f"{prop.name}/bottom", G.mjGEOM_CYLINDER, (r, t / 2), pos=(0, 0, -hh + t / 2), rgba=rgba, mass=m, **kw)
        half_w = r * math.tan(math.pi / n) + 1e-3
        for k in range(n):
            a = 2 * math.pi * k / n
            _geom(body, f"{prop.name}/wall{k}", G.mjGEOM_BOX, (t / 2, half_w, hh),
                  pos=((r - t / 2) * math.cos(a), (r - t / 2) * math.sin(a), 0), quat=_quat(a), rgba=rgba, mass=m, **kw)
    else:
        raise ValueError(f"unknown prop shape {prop.shape!r}; valid: box, cylinder, sphere, cup")


def add_tray(parent, name: str, T_world, half: tuple[float, float], wall_h: float = 0.03,
             color: str = "grey", wall_t: float = 0.008) -> None:
    """A static open tray (floor plate + four walls) centred at ``T_world`` (its bottom face)."""
    body = parent.add_body(name=name, pos=list(T_world[:3, 3]))
    R = T_world[:3, :3]
    body.quat = list(_quat(math.atan2(R[1, 0], R[0, 0])))
    G = mujoco.mjtGeom
    hx, hy = half
    rgba = COLORS[color]
    _geom(body, f"{name}/floor", G.mjGEOM_BOX, (hx, hy, 0.004), pos=(0, 0, 0.004), rgba=rgba)
    for k, (px, py, sx, sy) in enumerate([(hx, 0, wall_t / 2, hy), (-hx, 0, wall_t / 2, hy),
                                          (0, hy, hx, wall_t / 2), (0, -hy, hx, wall_t / 2)]):
        _geom(body, f"{name}/wall{k}", G.mjGEOM_BOX, (sx, sy, wall_h / 2), pos=(px, py, wall_h / 2), rgba=rgba)


def prop_pose(env, name: str) -> np.ndarray:
    """World pose (4, 4) of a prop body."""
    bid = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, name)
    return geo.make_T(env.data.xmat[bid].reshape(3, 3), env.data.xpos[bid])


def in_box(p_world, T_world_box, half_xy, z_range=(-0.02, 0.2)) -> bool:
    """Point inside the box region centred at ``T_world_box`` (half extents in its frame)."""
    p = geo.transform_points(geo.invert(T_world_box), np.asarray(p_world, float)[None])[0]
    return bool(abs(p[0]) <= half_xy[0] and abs(p[1]) <= half_xy[1] and z_range[0] <= p[2] <= z_range[1])


def sample_positions(rng, n: int, x_range, y_range, min_dist: float, avoid=(), tries: int = 2000) -> list[tuple[float, float]]:
    """``n`` points uniformly in the rectangle, pairwise >= ``min_dist`` apart and from ``avoid``
    (list of (x, y, radius))."""
    out: list[tuple[float, float]] = []
    for _ in range(tries):
        p = (float(rng.uniform(*x_range)), float(rng.uniform(*y_range)))
        if all(math.dist(p, q) >= min_dist for q in out) and all(math.dist(p, a[:2]) >= a[2] for a in avoid):
            out.append(p)
            if len(out) == n:
                return out
    raise RuntimeError(f"could not place {n} props {min_dist} m apart in x={x_range} y={y_range}")


class ManipTask:
    """Base class of the tabletop manipulation tasks (fixed robots and the Cobot Magic at a table).

    Subclasses set ``name``, ``embodiment``, ``instructions`` (five strings) and implement

    - ``sample_layout(rng) -> dict``: ``{"props": {name: [x, y, yaw]}, "fixtures": {...}, ...}``
      in the work frame (JSON-able; it *is* the replayable initial configuration);
    - ``props(layout) -> list[Prop]`` and ``build_fixtures(spec, layout, T_world_work)``;
    - ``success(env) -> bool`` and ``plan(env) -> list`` of expert steps
      (see :mod:`uniwam_tasks.experts.manip`).

    Episode dict keys beyond the env's: ``layout``, ``T_world_work`` (4, 4).
    """

    name = "manip"
    category = "manipulation"
    embodiment = "agilex_single_arm"
    streams: tuple[str, ...] = ("manip",)
    instructions: tuple[str, ...] = ()
    max_ticks = 15 * 120
    table_height = 0.75  # fixed robots' table top (site table_top)
    cobot_table = (0.6, 1.2, 0.74)  # Cobot Magic's own table (depth, width, height) in front of it
    cobot_table_gap = 0.45  # base centre to table front edge [m]

    # ------------------------------------------------------------------ to override
    def sample_layout(self, rng: np.random.Generator) -> dict:
        raise NotImplementedError

    def props(self, layout: dict) -> list[Prop]:
        raise NotImplementedError

    def build_fixtures(self, spec: mujoco.MjSpec, layout: dict, T_world_work: np.ndarray) -> None:
        pass

    def success(self, env) -> bool:
        raise NotImplementedError

    def plan(self, env) -> list:
        raise NotImplementedError

    def extra_info(self, env) -> dict:
        return {}

    # ------------------------------------------------------------------ env hooks
    def _T_world_work(self, env) -> np.ndarray:
        if env.embodiment.is_mobile:
            return yaw_T(self.cobot_table_gap, 0.0, self.cobot_table[2], 0.0)
        return yaw_T(0.0, 0.0, self.table_height, 0.0)

    def _scene(self, env, layout, T_world_work) -> mujoco.MjSpec:
        spec = empty_table_scene()
        if env.embodiment.is_mobile:  # the Cobot Magic brings no table: add one in front of it
            d, w, h = self.cobot_table
            body = spec.worldbody.add_body(name="work_table", pos=list((T_world_work @ [d / 2, 0, 0, 1])[:3]))
            _geom(body, "work_table/top", mujoco.mjtGeom.mjGEOM_BOX, (d / 2, w / 2, 0.02), pos=(0, 0, -0.02),
                  rgba=(0.55, 0.42, 0.3, 1))
            for i, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
                _geom(body, f"work_table/leg{i}", mujoco.mjtGeom.mjGEOM_BOX, (0.025, 0.025, (h - 0.04) / 2),
                      pos=(sx * (d / 2 - 0.05), sy * (w / 2 - 0.05), -h / 2 - 0.02), rgba=(0.3, 0.3, 0.3, 1))
        self._add_all(spec, layout, T_world_work)
        return spec

    def _add_all(self, spec, layout, T_world_work) -> None:
        self.build_fixtures(spec, layout, T_world_work)
        for prop in self.props(layout):
            add_prop(spec.worldbody, prop)

    def _fixture_key(self, layout) -> tuple:
        return tuple(sorted((k, tuple(np.round(v, 6))) for k, v in layout.get("fixtures", {}).items()))

    def sample_episode(self, env, seed: int, options: dict) -> dict:
        replay = options.get("initial_config")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4D41]))
        layout = replay["layout"] if replay else self.sample_layout(rng)
        k = int(replay["instruction_index"]) if replay else int(rng.integers(len(self.instructions)))
        T = self._T_world_work(env)
        return {
            "scene_key": (self.name, self._fixture_key(layout)),
            "scene_spec_fn": lambda: self._scene(env, layout, T),
            "start_pose": np.zeros(3),
            "max_ticks": self.max_ticks,
            "instructions": list(self.instructions),
            "instruction": self.instructions[k],
            "layout": layout,
            "T_world_work": T,
            "initial_config": {"layout": layout, "instruction_index": k},
        }

    def initialize(self, env, episode: dict) -> None:
        """Place every prop at its layout pose (resting on the table top), at rest."""
        m, d = env.model, env.data
        T_ww = episode["T_world_work"]
        for prop in self.props(episode["layout"]):
            x, y, yaw = episode["layout"]["props"][prop.name][:3]
            z = episode["layout"]["props"][prop.name][3] if len(episode["layout"]["props"][prop.name]) > 3 else 0.0
            T = T_ww @ yaw_T(x, y, z + prop.half_height + 0.0005, yaw)
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{prop.name}_free")
            adr, vadr = m.jnt_qposadr[jid], m.jnt_dofadr[jid]
            R = T[:3, :3]
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, R.reshape(-1))
            d.qpos[adr:adr + 7] = np.concatenate([T[:3, 3], q])
            d.qvel[vadr:vadr + 6] = 0.0
        episode["latch"] = {}
        if hasattr(self, "on_tick") and self.on_tick not in env.tick_hooks:
            env.tick_hooks.append(self.on_tick)
        self._props = {p.name: p for p in self.props(episode["layout"])}

    def info(self, env, pose) -> dict:
        out = {"success": bool(self.success(env)) if env.ticks > 0 else False}
        out.update(self.extra_info(env))
        return out

    # ------------------------------------------------------------------ helpers
    def ready_T(self, env, arm: int) -> np.ndarray | None:
        """Where an idle arm waits (world pose); None: where it starts. The Cobot Magic's folded
        home is behind the table edge, and straight moves from there sweep through the table, so
        its arms wait above the table near their own side."""
        if not env.embodiment.is_mobile:
            return None
        from uniwam_tasks.experts.manip import top_down_R

        y = 0.22 if arm == 0 else -0.22
        return geo.make_T(top_down_R(0.0, self.work_T(env)), self.work_point(env, 0.0, y, 0.14))

    def reach_tilt(self, env, d: float, dz: float) -> float:
        """Tilt [rad] a top-down gripper needs, leaning away from the arm, to reach a TCP at
        horizontal distance ``d`` from the arm's first-joint axis and ``dz`` above the shoulder
        [m]; 0 on fixed robots.

        The Cobot Magic's Pipers sit ~0.1 m above the table, about 0.3 m behind its front edge:
        straight down they reach ``0.388 - 0.7 dz`` m (fit to exact IK over MAP stand-offs
        0.42-0.50 m and table heights 0.72-0.76 m); farther out they get there leaning ~5 deg
        per 2 cm (wrist joint 5 stops at +-70 deg). The rule leans 5 deg early."""
        if not env.embodiment.is_mobile:
            return 0.0
        return math.radians(float(np.clip(250.0 * (d - (0.388 - 0.7 * dz)) + 5.0, 0.0, 30.0)))

    def work_T(self, env) -> np.ndarray:
        return env.episode["T_world_work"]

    def work_point(self, env, x, y, z=0.0) -> np.ndarray:
        return (self.work_T(env) @ [x, y, z, 1.0])[:3]

    def prop_T(self, env, name: str) -> np.ndarray:
        return prop_pose(env, name)

    def prop_at_rest(self, env, name: str, v_max: float = 0.05) -> bool:
        jid = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_free")
        v = env.data.qvel[env.model.jnt_dofadr[jid]:env.model.jnt_dofadr[jid] + 3]
        return bool(np.linalg.norm(v) < v_max)

    def prop_spec(self, name: str) -> Prop:
        return self._props[name]

    @staticmethod
    def finger_bodies(env) -> set[int]:
        """Robot bodies moved by a slide joint other than the base's (the gripper fingers)."""
        m = env.model
        key = id(m)
        cache = getattr(env, "_finger_bodies", None)
        if cache is None or cache[0] != key:
            root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, env.ROBOT_PREFIX + env.embodiment.root_body)
            fingers = {int(m.jnt_bodyid[j]) for j in range(m.njnt)
                       if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE and m.jnt_bodyid[j] != root
                       and m.joint(j).name.startswith(env.ROBOT_PREFIX)}
            env._finger_bodies = cache = (key, fingers)
        return cache[1]

    def touching(self, env, name: str, bodies: set[int]) -> bool:
        m, d = env.model, env.data
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        for c in d.contact[: d.ncon]:
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if (b1 == bid and b2 in bodies) or (b2 == bid and b1 in bodies):
                return True
        return False

    def released(self, env, name: str) -> bool:
        """No gripper finger touches the prop."""
        return not self.touching(env, name, self.finger_bodies(env))
