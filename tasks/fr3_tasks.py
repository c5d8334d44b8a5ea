"""Dual-FR3 manipulation tasks: cup pyramid, tube insertion (metal / plastic rack), coffee.

Simplified stand-ins for the report's real-robot tasks, with real contact physics:

- ``fr3-cup-pyramid``: six inverted cups (solid cylinders) stacked 3-2-1 in the middle of the
  table; each arm picks the cups on its side. Success: every pyramid slot holds a cup (within
  2 cm, upright), all released and at rest.
- ``fr3-tubes-metal-rack`` / ``fr3-tubes-plastic-rack``: three upright tubes go into a rack's
  holes. The metal rack has square holes with 3.5 mm clearance in a thin plate; the plastic rack
  has wider holes (7 mm clearance) in a thick plate set lower. Success: every tube's axis within
  its hole, its bottom below the plate, upright within 20 deg, released.
- ``fr3-coffee`` (long horizon, left arm): put the cup on the drip tray, insert the capsule into
  the machine's slot, press the button (brews only if cup and capsule are in place), deliver the
  cup to the coaster. Success: brewed and the cup on the coaster, released.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from uniwam_tasks.experts.manip import PickPlace, Press
from uniwam_tasks.manip_common import (
    COLORS,
    ManipTask,
    Prop,
    _geom,
    add_tray,
    in_box,
    sample_positions,
    yaw_T,
)

__all__ = ["CoffeeTask", "CupPyramidTask", "TubeRackTask"]

G = mujoco.mjtGeom


def _upright(T, max_tilt_rad: float) -> bool:
    return float(T[2, 2]) >= math.cos(max_tilt_rad)


class CupPyramidTask(ManipTask):
    name = "fr3-cup-pyramid"
    embodiment = "dual_fr3"
    max_ticks = 15 * 220
    instructions = (
        "Stack the six cups into a pyramid.",
        "Build a three-two-one pyramid out of the cups.",
        "Make a cup pyramid in the middle of the table.",
        "Stack the cups: three on the bottom, two in the middle, one on top.",
        "Use both arms to build a pyramid of six cups.",
    )
    r, hh = 0.028, 0.035

    def slots(self, layout) -> list[tuple[float, float, float]]:
        """Work-frame centres of the six pyramid slots, bottom row first."""
        cx, cy = layout["fixtures"]["pyramid"][:2]
        s = 2 * self.r + 0.004
        z0 = self.hh
        return ([(cx, cy + k * s, z0) for k in (-1, 0, 1)] + [(cx, cy + k * s / 2, z0 + 2 * self.hh) for k in (-1, 1)]
                + [(cx, cy, z0 + 4 * self.hh)])

    def sample_layout(self, rng) -> dict:
        pyr = [float(rng.uniform(-0.04, 0.04)), float(rng.uniform(-0.02, 0.02)), 0.0]
        # x > -0.08: reachable from above (closer to an arm's base the FR3 folds into its joint
        # limits, as in the tube task).
        left = sample_positions(rng, 3, (-0.08, 0.18), (0.2, 0.5), 0.09)
        right = sample_positions(rng, 3, (-0.08, 0.18), (-0.5, -0.2), 0.09)
        props = {f"cup_{i}": [x, y, 0.0] for i, (x, y) in enumerate(left + right)}
        return {"props": props, "fixtures": {"pyramid": pyr}}

    def props(self, layout) -> list[Prop]:
        colors = ("red", "blue", "green", "yellow", "orange", "purple")
        return [Prop(f"cup_{i}", "cylinder", (self.r, self.hh), colors[i], 0.05, "cup") for i in range(6)]

    def build_fixtures(self, spec, layout, T_world_work) -> None:
        x, y = layout["fixtures"]["pyramid"][:2]
        b = spec.worldbody.add_body(name="pyramid_mark", pos=list((T_world_work @ [x, y, 0.0005, 1])[:3]))
        g = _geom(b, "pyramid_mark/g", G.mjGEOM_BOX, (0.04, 0.11, 0.0005), rgba=(0.9, 0.9, 0.9, 1))
        g.contype = g.conaffinity = 0

    def _slot_filled(self, env) -> list[bool]:
        T_ww = self.work_T(env)
        cups = [self.prop_T(env, n) for n in self._props]
        out = []
        for s in self.slots(env.episode["layout"]):
            p = (T_ww @ [*s, 1])[:3]
            out.append(any(np.linalg.norm(T[:3, 3] - p) < 0.02 and _upright(T, 0.3) for T in cups))
        return out

    def success(self, env) -> bool:
        return all(self._slot_filled(env)) and all(self.released(env, n) and self.prop_at_rest(env, n) for n in self._props)

    def extra_info(self, env) -> dict:
        return {"slots_filled": int(sum(self._slot_filled(env)))}

    def plan(self, env) -> list:
        layout = env.episode["layout"]
        left = sorted([n for n in self._props if layout["props"][n][1] > 0], key=lambda n: layout["props"][n][1])
        right = sorted([n for n in self._props if layout["props"][n][1] <= 0], key=lambda n: -layout["props"][n][1])
        slots = self.slots(layout)
        # Bottom row: right, centre (right arm), left (left arm); middle: right, left; top: left.
        assign = [(right[0], 1, 0), (right[1], 1, 1), (left[0], 0, 2), (right[2], 1, 3), (left[1], 0, 4), (left[2], 0, 5)]
        steps = []
        for name, arm, k in assign:
            place = self.work_point(env, *slots[k])
            # Fingers open across the row (grasp yaw 90 deg), so they never touch the neighbours.
            # Travel with the carried cup's bottom 3 cm above the cups already standing in the
            # target row (grasped at mid-height: clearance = cup height + margin).
            steps.append(PickPlace(name, arm, place, place_yaw=0.0, clearance=2 * self.hh + 0.03, release_dz=0.003, descend_speed=0.08,
                                   grasp_yaw=math.pi / 2))
        return steps


class TubeRackTask(ManipTask):
    embodiment = "dual_fr3"
    max_ticks = 15 * 150
    tube_r, tube_hh = 0.011, 0.06

    def __init__(self, rack: str):
        if rack not in ("metal", "plastic"):
            raise ValueError(f"rack must be 'metal' or 'plastic', got {rack!r}")
        self.rack = rack
        self.name = f"fr3-tubes-{rack}-rack"
        # hole half width, plate thickness, plate bottom height, colour
        self.hole, self.plate_t, self.plate_z, self.color = (
            (self.tube_r + 0.0035, 0.006, 0.07, "silver") if rack == "metal" else (self.tube_r + 0.007, 0.02, 0.045, "blue"))
        noun = f"{rack} rack"
        self.instructions = (
            f"Insert the tubes into the {noun}.",
            f"Put each test tube into a hole of the {noun}.",
            f"Place the three tubes upright in the {noun}.",
            f"Load the {noun} with the tubes on the table.",
            f"Pick up the tubes and slot them into the {noun}.",
        )

    def holes(self, layout) -> list[tuple[float, float]]:
        x, y = layout["fixtures"]["rack"][:2]
        return [(x, y + k * 0.055) for k in (-1, 0, 1)]

    def sample_layout(self, rng) -> dict:
        rack = [float(rng.uniform(0.0, 0.08)), float(rng.uniform(0.0, 0.05)), 0.0]
        xy = sample_positions(rng, 3, (-0.08, 0.15), (0.22, 0.5), 0.07)  # x > -0.08: reachable from above
        return {"props": {f"tube_{i}": [x, y, 0.0] for i, (x, y) in enumerate(xy)}, "fixtures": {"rack": rack}}

    def props(self, layout) -> list[Prop]:
        return [Prop(f"tube_{i}", "cylinder", (self.tube_r, self.tube_hh), c, 0.03, "tube")
                for i, c in enumerate(("clear", "yellow", "green"))]

    def build_fixtures(self, spec, layout, T_world_work) -> None:
        x, y = layout["fixtures"]["rack"][:2]
        body = spec.worldbody.add_body(name="rack", pos=list((T_world_work @ [x, y, 0, 1])[:3]))
        rgba = COLORS[self.color]
        h, t, z = self.hole, self.plate_t, self.plate_z
        hx, hy = 0.04, 0.11
        _geom(body, "rack/floor", G.mjGEOM_BOX, (hx, hy, 0.004), pos=(0, 0, 0.004), rgba=rgba)
        for k, sy in enumerate((-1, 1)):  # end supports
            _geom(body, f"rack/side{k}", G.mjGEOM_BOX, (hx, 0.006, z / 2), pos=(0, sy * (hy - 0.006), z / 2), rgba=rgba)
        zc = z + t / 2
        for k, sx in enumerate((-1, 1)):  # long bars in front of / behind the holes
            w = (hx - h) / 2
            _geom(body, f"rack/bar{k}", G.mjGEOM_BOX, (w, hy, t / 2), pos=(sx * (h + w), 0, zc), rgba=rgba)
        ys = [-0.055, 0.0, 0.055]
        edges = [-hy] + [v for yc in ys for v in (yc - h, yc + h)] + [hy]
        for k in range(0, len(edges), 2):  # cross pieces between the holes
            a, b = edges[k], edges[k + 1]
            _geom(body, f"rack/cross{k}", G.mjGEOM_BOX, (h, (b - a) / 2, t / 2), pos=(0, (a + b) / 2, zc), rgba=rgba)

    def _inserted(self, env) -> list[bool]:
        T_ww = self.work_T(env)
        tubes = [self.prop_T(env, n) for n in self._props]
        out = []
        for hx, hy in self.holes(env.episode["layout"]):
            ok = False
            for T in tubes:
                p = geo_inv(T_ww, T[:3, 3])
                bottom = p[2] - self.tube_hh * T[2, 2]
                if abs(p[0] - hx) < self.hole and abs(p[1] - hy) < self.hole and bottom < self.plate_z - 0.01 and _upright(T, 0.35):
                    ok = True
            out.append(ok)
        return out

    def success(self, env) -> bool:
        return all(self._inserted(env)) and all(self.released(env, n) for n in self._props)

    def extra_info(self, env) -> dict:
        return {"tubes_inserted": int(sum(self._inserted(env)))}

    def plan(self, env) -> list:
        layout = env.episode["layout"]
        order = sorted(self._props, key=lambda n: layout["props"][n][1])
        steps = []
        for name, (hx, hy) in zip(order, self.holes(layout), strict=True):
            place = self.work_point(env, hx, hy, 0.008 + self.tube_hh + 0.002)
            # Travel high enough that the tube bottom clears the rack plate.
            steps.append(PickPlace(name, 0, place, place_yaw=0.0, clearance=self.plate_z + self.plate_t - 0.008 + 0.03,
                                   grasp_depth=0.02,
                                   release_dz=0.0, descend_speed=0.05))
        return steps


def geo_inv(T_world_work, p_world) -> np.ndarray:
    R, t = T_world_work[:3, :3], T_world_work[:3, 3]
    return R.T @ (np.asarray(p_world) - t)


class CoffeeTask(ManipTask):
    name = "fr3-coffee"
    embodiment = "dual_fr3"
    max_ticks = 15 * 150
    instructions = (
        "Make a cup of coffee and bring it to the coaster.",
        "Prepare coffee: cup on the drip tray, capsule in, press the button, then deliver the cup.",
        "Brew a coffee with the capsule and serve it on the coaster.",
        "Put the cup under the machine, load the capsule, start it and deliver the coffee.",
        "Use the coffee machine to prepare a drink and place the cup on the coaster.",
    )
    machine = (0.25, 0.33)  # work-frame centre of the machine body
    machine_h = 0.09
    button_travel = 0.015

    def sample_layout(self, rng) -> dict:
        m = [self.machine[0] + float(rng.uniform(-0.02, 0.02)), self.machine[1] + float(rng.uniform(-0.02, 0.02)), 0.0]
        coaster = [float(rng.uniform(-0.1, -0.02)), float(rng.uniform(0.08, 0.16)), 0.0]
        xy = sample_positions(rng, 2, (-0.08, 0.06), (0.3, 0.55), 0.09, avoid=[(*coaster[:2], 0.08)])
        return {"props": {"cup": [*xy[0], 0.0], "capsule": [*xy[1], float(rng.uniform(-0.5, 0.5))]},
                "fixtures": {"machine": m, "coaster": coaster}}

    def props(self, layout) -> list[Prop]:
        return [Prop("cup", "cylinder", (0.028, 0.035), "white", 0.06, "cup"),
                Prop("capsule", "cylinder", (0.016, 0.02), "brown", 0.02, "capsule")]

    def parts(self, layout) -> dict:
        """Work-frame centres: drip tray, capsule slot (bottom), button (top), coaster."""
        mx, my = layout["fixtures"]["machine"][:2]
        return {"drip": (mx - 0.12, my), "slot": (mx, my - 0.06, self.machine_h), "button": (mx, my + 0.06, self.machine_h + 0.02),
                "coaster": tuple(layout["fixtures"]["coaster"][:2])}

    def build_fixtures(self, spec, layout, T_world_work) -> None:
        mx, my = layout["fixtures"]["machine"][:2]
        P = self.parts(layout)
        body = spec.worldbody.add_body(name="machine", pos=list((T_world_work @ [mx, my, 0, 1])[:3]))
        _geom(body, "machine/body", G.mjGEOM_BOX, (0.05, 0.11, self.machine_h / 2), pos=(0, 0, self.machine_h / 2), rgba=COLORS["black"])
        _geom(body, "machine/back", G.mjGEOM_BOX, (0.02, 0.11, 0.09), pos=(0.05, 0, 0.09), rgba=COLORS["black"])
        add_tray(spec.worldbody, "capsule_slot", T_world_work @ yaw_T(P["slot"][0], P["slot"][1], self.machine_h, 0.0),
                 (0.022, 0.022), 0.025, "silver", 0.006)
        add_tray(spec.worldbody, "drip_tray", T_world_work @ yaw_T(*P["drip"], 0.0, 0.0), (0.045, 0.045), 0.006, "grey")
        add_tray(spec.worldbody, "coaster", T_world_work @ yaw_T(*P["coaster"], 0.0, 0.0), (0.045, 0.045), 0.004, "brown")
        bx, by, bz = P["button"]
        btn = spec.worldbody.add_body(name="button", pos=list((T_world_work @ [bx, by, bz, 1])[:3]))
        j = btn.add_joint(name="button_press", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], range=[-self.button_travel, 0],
                          stiffness=150.0, damping=3.0)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        _geom(btn, "button/g", G.mjGEOM_BOX, (0.018, 0.018, 0.02), rgba=COLORS["red"], mass=0.02)

    def _in(self, env, prop: str, part: str, half=0.045, z=(-0.01, 0.03)) -> bool:
        P = self.parts(env.episode["layout"])[part]
        T_ww = self.work_T(env)
        base = P[2] if len(P) > 2 and part == "slot" else 0.0
        T = self.prop_T(env, prop)
        bottom = T[:3, 3] - [0, 0, self.prop_spec(prop).half_height]
        return in_box(bottom, T_ww @ yaw_T(P[0], P[1], base, 0.0), (half, half), z)

    def _button_pressed(self, env) -> bool:
        jid = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, "button_press")
        return float(env.data.qpos[env.model.jnt_qposadr[jid]]) < -0.6 * self.button_travel

    def on_tick(self, env) -> None:
        """Brewing happens the moment the button goes down with cup and capsule in place."""
        if env.episode.get("latch") is not None and self._button_pressed(env) and not env.episode["latch"].get("brewed"):
            if self._in(env, "cup", "drip") and self._in(env, "capsule", "slot", 0.022):
                env.episode["latch"]["brewed"] = True

    def _stages(self, env) -> dict:
        latch = env.episode.setdefault("latch", {})
        cup_on_drip = self._in(env, "cup", "drip")
        capsule_in = self._in(env, "capsule", "slot", 0.022)
        delivered = self._in(env, "cup", "coaster") and self.released(env, "cup")
        return {"cup_on_drip_tray": cup_on_drip, "capsule_inserted": capsule_in,
                "brewed": bool(latch.get("brewed", False)), "delivered": delivered}

    def success(self, env) -> bool:
        s = self._stages(env)
        return s["brewed"] and s["delivered"]

    def extra_info(self, env) -> dict:
        return {"stages": self._stages(env)}

    def plan(self, env) -> list:
        P = self.parts(env.episode["layout"])
        cup_h = self.prop_spec("cup").half_height
        cap_h = self.prop_spec("capsule").half_height
        return [
            PickPlace("cup", 0, self.work_point(env, *P["drip"], 0.008 + cup_h), place_yaw=0.0, clearance=0.06),
            PickPlace("capsule", 0, self.work_point(env, P["slot"][0], P["slot"][1], self.machine_h + 0.008 + cap_h),
                      place_yaw=0.0, clearance=0.05, release_dz=0.003),
            Press(0, self.work_point(env, P["button"][0], P["button"][1], P["button"][2] + 0.02), depth=0.025),
            PickPlace("cup", 0, self.work_point(env, *P["coaster"], 0.006 + cup_h), place_yaw=0.0, clearance=0.06),
        ]
