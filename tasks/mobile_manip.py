"""Mobile manipulation on the Cobot Magic: navigate to the table's MAP, stop, then manipulate.

Each episode draws a room (:mod:`uniwam_sim.scenes.room`), uses its table as the target piece,
draws a start pose like ``map-nav`` (distance range, heading within +-45 deg of the bearing) and
plans the reference path to the table's MAP with the same planner. The props sit on the table
in the work frame W (origin at the table's front-edge midpoint, x into the table). E_pos / E_head
are latched when the base stops (``mark_base_stopped``, called by the expert; otherwise the first
tick after the base has moved and come to rest).

Tasks: ``mm-storage-box``, ``mm-sort-cubes``, ``mm-clear-cups`` (sorting variants) and
``mm-pour`` (particles; success: a fraction of the particles ends in the target cup).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from uniwam_tasks.experts.manip import Pour
from uniwam_tasks.manip_common import ManipTask, Prop, add_prop, in_box, sample_positions, yaw_T
from uniwam_tasks.map_nav import MapNavTask, reference_trajectory, target_maps
from uniwam_tasks.sorting import Bin, SortTask

from uniwam_sim import se2
from uniwam_sim.metrics import range_of
from uniwam_sim.scenes.room import build_spec, generate_room

__all__ = ["MobileMixin", "PourTask", "mm_clear_cups", "mm_sort_cubes", "mm_storage_box"]


class MobileMixin:
    """Turns a :class:`ManipTask` into navigate-then-manipulate on the Cobot Magic."""

    category = "mobile_manipulation"
    streams = ("nav", "manip")
    target_category = "table"

    def sample_episode(self, env, seed: int, options: dict) -> dict:
        ep = ManipTask.sample_episode(self, env, seed, options)
        replay = options.get("initial_config")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4D4D]))
        radius = env.embodiment.base.radius
        for _ in range(20):
            scene_seed = int(replay["scene_seed"]) if replay else int(rng.integers(2**31))
            room = generate_room(scene_seed, robot_radius=radius)
            maps = target_maps(room)
            names = [p.name for p in room.pieces if p.category == self.target_category and p.name in maps]
            if names or replay:
                break
        else:
            raise RuntimeError(f"no room with a reachable {self.target_category} for seed {seed}")
        target = replay["target"] if replay else names[0]
        maps = {target: maps[target]}
        if replay:
            start = np.asarray(replay["start_pose"], float)
            ref = reference_trajectory(room, start, maps[target])
        else:
            _, start, ref = MapNavTask()._sample_start(room, maps, rng, options.get("range"))
        piece = room.piece(target)
        fm, n = piece.front_midpoint, piece.front_normal
        yaw = math.atan2(-n[1], -n[0])  # work x into the table
        T = yaw_T(float(fm[0]), float(fm[1]), float(piece.spec.height), yaw)
        mp = np.array(maps[target])
        layout = ep["layout"]
        ep.update({
            "scene_key": (self.name, scene_seed, self._fixture_key(layout)),
            "scene_spec_fn": lambda: self._room_scene(env, room, layout, T),
            "room": room, "target": target, "category": piece.category, "map": mp, "start_pose": start,
            "start_distance": float(np.hypot(*(start[:2] - mp[:2]))), "reference_path": ref,
            "reference_ticks": len(ref) - 1, "nav_tick_budget": 2 * (len(ref) - 1),
            "max_ticks": 2 * (len(ref) - 1) + self.max_ticks, "T_world_work": T,
        })
        ep["range"] = range_of(ep["start_distance"])
        ep["initial_config"].update({"scene_seed": scene_seed, "target": target, "start_pose": [float(v) for v in start]})
        return ep

    def _room_scene(self, env, room, layout, T):
        spec = build_spec(room, shadows=env.renderer_quality_shadows())
        self._add_all(spec, layout, T)
        return spec

    def mark_base_stopped(self, env) -> None:
        if "stop" not in env.episode["latch"]:
            pose, mp = env.base_pose, env.episode["map"]
            env.episode["latch"]["stop"] = {"tick": env.ticks, "pos_error_m": float(np.hypot(*(pose[:2] - mp[:2]))),
                                            "head_error_rad": float(abs(se2.wrap_angle(pose[2] - mp[2])))}

    def info(self, env, pose) -> dict:
        out = ManipTask.info(self, env, pose)
        ep = env.episode
        mp = ep["map"]
        speed = float(np.abs(env._body_velocity()).max())
        if env.ticks > 30 and speed < 0.005 and len(env.trajectory) > 2 and np.hypot(*(pose[:2] - ep["start_pose"][:2])) > 0.2:
            self.mark_base_stopped(env)
        stop = ep["latch"].get("stop")
        out.update({
            "map": mp.copy(), "target": ep["target"], "category": ep["category"], "start_distance": ep["start_distance"],
            "range": ep["range"], "pos_error_m": float(np.hypot(*(pose[:2] - mp[:2]))),
            "head_error_rad": float(abs(se2.wrap_angle(pose[2] - mp[2]))),
            "e_pos_at_stop": None if stop is None else stop["pos_error_m"],
            "e_head_at_stop": None if stop is None else stop["head_error_rad"],
        })
        return out


class _MobileSort(MobileMixin, SortTask):
    pass


def _mm_sort(name, bins, templates, counts, instructions, region=((0.03, 0.15), (-0.4, 0.4)), handover=(0.05, 0.0)):
    t = _MobileSort(name, "cobot_magic", bins, templates, counts, region, instructions, max_ticks=15 * 120, handover=handover)
    return t


def mm_storage_box() -> SortTask:
    items = [Prop("t", "box", (0.02, 0.02, 0.025), "orange", 0.05), Prop("t", "cylinder", (0.018, 0.03), "green", 0.05),
             Prop("t", "box", (0.03, 0.016, 0.02), "yellow", 0.05)]
    return _mm_sort("mm-storage-box", [Bin("storage_box", ("item",), (0.09, 0.22), (0.075, 0.07), "brown", wall_h=0.05)],
                    {"item": items}, {"item": 2}, [
                        "Go to the table and put the items in the storage box.",
                        "Drive to the table, then pack the objects into the box.",
                        "Navigate to the table and store the items in the brown box.",
                        "Approach the table and place everything into the storage box.",
                        "Go to the table and tidy the items into the box.",
                    ], region=((0.03, 0.15), (-0.3, 0.4)))


def mm_sort_cubes() -> SortTask:
    cube = {c: [Prop("t", "box", (0.02, 0.02, 0.02), c, 0.05)] for c in ("red", "green")}
    return _mm_sort("mm-sort-cubes", [Bin("red_tray", ("red",), (0.09, 0.22), (0.05, 0.05), "red"),
                                      Bin("green_tray", ("green",), (0.09, -0.22), (0.05, 0.05), "green")],
                    cube, {"red": 1, "green": 1}, [
                        "Go to the table and sort the cubes into the trays of their colour.",
                        "Drive to the table; red cube to the red tray, green cube to the green tray.",
                        "Navigate to the table and put each cube in the matching tray.",
                        "Approach the table and sort the coloured cubes.",
                        "Go to the table and place the cubes by colour.",
                    ])


def mm_clear_cups() -> SortTask:
    cups = [Prop("t", "cup", (0.028, 0.04, 0.004), c, 0.06) for c in ("white", "blue", "yellow")]
    return _mm_sort("mm-clear-cups", [Bin("tray", ("cup",), (0.09, 0.22), (0.07, 0.08), "grey", wall_h=0.015)],
                    {"cup": cups}, {"cup": 2}, [
                        "Go to the table and clear the cups onto the tray.",
                        "Drive to the table and put the cups on the tray.",
                        "Navigate to the table and collect the cups on the grey tray.",
                        "Approach the table and move both cups onto the tray.",
                        "Go to the table and clear it by placing the cups on the tray.",
                    ])


class PourTask(MobileMixin, ManipTask):
    """Pour the particles ("water") of the source cup into the target cup (left arm).

    Success: at least ``fraction`` of the particles lie inside the target cup when the source cup
    stands released."""

    name = "mm-pour"
    embodiment = "cobot_magic"
    n_particles = 16
    fraction = 0.6
    particle_r = 0.006
    particle_friction = (1.2, 0.002, 0.0001)  # sliding as the props; torsional for a 6 mm bead
    roll = 2.0  # wrist roll of the pour [rad] (the Piper's last joint turns +-2.09)
    instructions = (
        "Go to the table and pour the water into the cup.",
        "Drive to the table and pour from the pitcher cup into the blue cup.",
        "Navigate to the table, pick up the cup of water and pour it into the other cup.",
        "Approach the table and empty the water into the blue cup.",
        "Go to the table and fill the blue cup by pouring.",
    )

    def sample_layout(self, rng) -> dict:
        # 15-24 cm into the table: the Piper reaches a cup there from the side (near the edge it
        # can only come from above, and a top-down grasp cannot pour).
        src, dst = sample_positions(rng, 2, (0.15, 0.24), (0.06, 0.4), 0.12)
        return {"props": {"source": [*src, 0.0], "target": [*dst, 0.0]}, "fixtures": {}}

    def props(self, layout) -> list[Prop]:
        return [Prop("source", "cup", (0.027, 0.04, 0.004), "white", 0.08, "cup"),
                Prop("target", "cup", (0.045, 0.035, 0.004), "blue", 0.3, "cup")]

    def _add_all(self, spec, layout, T_world_work) -> None:
        super()._add_all(spec, layout, T_world_work)
        for k in range(self.n_particles):
            add_prop(spec.worldbody, Prop(f"particle_{k}", "sphere", (self.particle_r,), "clear", 0.002, "particle"))
            # The props' torsional friction (0.05 m, a 5 cm contact patch: it keeps grasped props
            # from spinning in the fingers) would lock 6 mm beads against each other and the
            # cup, so the pile jams and does not run out of a cup tilted the ~105 deg a Piper
            # wrist can roll. The beads get a patch to their size, and their own friction rules
            # their contacts (priority above the props').
            g = spec.geom(f"particle_{k}/g")
            g.friction = list(self.particle_friction)
            g.priority = 3

    def initialize(self, env, episode) -> None:
        super().initialize(env, episode)
        m, d = env.model, env.data
        src = episode["T_world_work"] @ yaw_T(*episode["layout"]["props"]["source"][:2], 0.0, 0.0)
        for k in range(self.n_particles):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"particle_{k}_free")
            adr = m.jnt_qposadr[jid]
            i, j, lvl = k % 2, (k // 2) % 2, k // 4
            off = np.array([(i - 0.5) * 0.014, (j - 0.5) * 0.014, 0.012 + lvl * 0.0125])
            d.qpos[adr:adr + 7] = np.concatenate([src[:3, 3] + off, [1, 0, 0, 0]])
        # Let the particles settle in the cup before the episode starts.
        for _ in range(120):
            mujoco.mj_step(m, d)

    def particles_in(self, env) -> int:
        T = self.prop_T(env, "target")
        prop = self.prop_spec("target")
        n = 0
        for k in range(self.n_particles):
            p = self.prop_T(env, f"particle_{k}")[:3, 3]
            n += in_box(p, T, (prop.size[0] * 0.8, prop.size[0] * 0.8), (-prop.half_height, prop.half_height + 0.01))
        return n

    def success(self, env) -> bool:
        return self.particles_in(env) >= self.fraction * self.n_particles and self.released(env, "source")

    def extra_info(self, env) -> dict:
        return {"particles_in": self.particles_in(env), "particles_total": self.n_particles}

    def plan(self, env) -> list:
        tgt = self.prop_T(env, "target")[:3, 3] + [0, 0, self.prop_spec("target").half_height]
        src = env.episode["layout"]["props"]["source"]
        rest = self.work_point(env, src[0], src[1], self.prop_spec("source").half_height + 0.002)
        return [Pour("source", 0, tgt, rest, roll=self.roll)]
