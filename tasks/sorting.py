"""Sort-into-bins tasks: props of several kinds go into the tray of their kind.

One class, three tasks of the report's manipulation suite:

- ``single-sort-medicine`` (single arm): medicine boxes into one tray, machine parts into another;
- ``single-tray`` (single arm): every object into one tray;
- ``cobot-classify-blocks`` (Cobot Magic at a table, manipulation stream only): red blocks into the
  red tray, blue blocks into the blue tray.

Success: every prop lies inside the inner footprint of its tray (centre within the walls,
bottom within 3 cm of the tray floor), at rest, and no finger touches it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from uniwam_tasks.experts.manip import PickPlace
from uniwam_tasks.manip_common import ManipTask, Prop, add_tray, in_box, sample_positions, yaw_T

__all__ = ["Bin", "SortTask", "classify_blocks", "single_sort_medicine", "single_tray"]


@dataclass(frozen=True)
class Bin:
    name: str
    kinds: tuple[str, ...]  # prop kinds that belong here
    pose: tuple[float, float]  # nominal work-frame centre; jittered per episode
    half: tuple[float, float] = (0.07, 0.07)
    color: str = "grey"
    wall_h: float = 0.03


class SortTask(ManipTask):
    """``kinds``: prop templates (kind -> list of Prop templates, drawn per episode);
    ``counts``: how many props of each kind; ``prop_region``: work-frame x/y ranges; ``arms``:
    for two-arm robots, ``"by_side"`` picks the arm on the prop's side (y > 0: arm 0)."""

    def __init__(self, name, embodiment, bins, templates, counts, prop_region, instructions,
                 jitter=0.02, max_ticks=15 * 150, table_gap=None, handover=None):
        self.name, self.embodiment, self.bins = name, embodiment, tuple(bins)
        self.templates, self.counts = templates, counts
        self.prop_region = prop_region
        self.instructions = tuple(instructions)
        if len(self.instructions) != 5:
            raise ValueError(f"task {name!r} needs five instructions, got {len(self.instructions)}")
        self.jitter = jitter
        self.max_ticks = max_ticks
        if table_gap is not None:
            self.cobot_table_gap = table_gap
        self.handover = handover

    def sample_layout(self, rng) -> dict:
        fixtures = {}
        for b in self.bins:
            j = rng.uniform(-self.jitter, self.jitter, 2)
            fixtures[b.name] = [b.pose[0] + float(j[0]), b.pose[1] + float(j[1]), 0.0]
        avoid = [(x, y, max(b.half) * 1.45 + 0.03) for b, (x, y, _) in zip(self.bins, fixtures.values(), strict=True)]
        if self.handover is not None:
            avoid.append((*self.handover, 0.07))
        names, kinds, choice = [], [], []
        for kind, n in self.counts.items():
            for i in range(n):
                t = int(rng.integers(len(self.templates[kind])))
                names.append(f"{kind}_{i}")
                kinds.append(kind)
                choice.append(t)
        xy = sample_positions(rng, len(names), *self.prop_region, min_dist=0.085, avoid=avoid)
        props = {n: [x, y, float(rng.uniform(-0.6, 0.6))] for n, (x, y) in zip(names, xy, strict=True)}
        return {"props": props, "fixtures": fixtures, "templates": dict(zip(names, choice, strict=True)),
                "kinds": dict(zip(names, kinds, strict=True))}

    def props(self, layout) -> list[Prop]:
        out = []
        for n, kind in layout["kinds"].items():
            t = self.templates[kind][layout["templates"][n]]
            out.append(Prop(n, t.shape, t.size, t.color, t.mass, kind))
        return out

    def build_fixtures(self, spec, layout, T_world_work) -> None:
        for b in self.bins:
            x, y, yaw = layout["fixtures"][b.name]
            add_tray(spec.worldbody, b.name, T_world_work @ yaw_T(x, y, 0.0, yaw), b.half, b.wall_h, b.color)

    def bin_of(self, kind: str) -> Bin:
        for b in self.bins:
            if kind in b.kinds:
                return b
        raise KeyError(f"no bin takes kind {kind!r}; bins: {[(b.name, b.kinds) for b in self.bins]}")

    def _bin_T(self, env, b: Bin) -> np.ndarray:
        x, y, yaw = env.episode["layout"]["fixtures"][b.name]
        return self.work_T(env) @ yaw_T(x, y, 0.0, yaw)

    def prop_in_bin(self, env, name: str) -> bool:
        prop = self.prop_spec(name)
        b = self.bin_of(prop.kind)
        T = self.prop_T(env, name)
        bottom = T[:3, 3] - np.array([0, 0, prop.half_height])
        inner = (b.half[0] - 0.006, b.half[1] - 0.006)
        return in_box(T[:3, 3], self._bin_T(env, b), inner, (0.0, b.wall_h + 0.1)) and in_box(
            bottom, self._bin_T(env, b), (b.half[0] + 0.02, b.half[1] + 0.02), (-0.01, 0.03))

    def success(self, env) -> bool:
        return all(self.prop_in_bin(env, n) and self.prop_at_rest(env, n) and self.released(env, n)
                   for n in self._props)

    def extra_info(self, env) -> dict:
        return {"props_placed": int(sum(self.prop_in_bin(env, n) for n in self._props)), "props_total": len(self._props)}

    # ------------------------------------------------------------------ expert
    def _arm_for(self, env, y_work: float) -> int:
        return 0 if len(env.embodiment.arms) == 1 or y_work >= 0 else 1

    handover: tuple[float, float] | None = None  # two-arm robots: cross-side props go via this spot

    def plan(self, env) -> list:
        steps = []
        slots: dict[str, int] = {}
        layout = env.episode["layout"]
        # Nearest props to the robot first keeps the arm clear of what it has not picked yet.
        order = sorted(self._props, key=lambda n: (abs(layout["props"][n][1]), layout["props"][n][0]))
        for n in order:
            prop = self.prop_spec(n)
            b = self.bin_of(prop.kind)
            k = slots.get(b.name, 0)
            slots[b.name] = k + 1
            if env.embodiment.is_mobile:
                # Cobot Magic (70 mm stroke, small trays): two slots along the tray's x axis,
                # centred in y, so the open fingers (along y) clear the walls. Spaced so that the
                # gaps prop-wall, prop-prop and prop-wall are equal (for two props of this size):
                # 4 mm for 4 cm cubes in a 10 cm tray (at +-half/2 the far cube had 1 mm to the
                # wall and landed on it).
                inner = b.half[0] - 0.004  # to the wall's inner face
                sx = (k % 2 - 0.5) * 2 * (inner + prop.size[0]) / 3  # size[0]: half x extent / radius
                sy = 0.0 if k < 2 else ((k // 2) % 2 - 0.5) * 0.9 * b.half[1]
            else:  # slots on a 2 x 2 grid
                sx = (k % 2 - 0.5) * b.half[0]
                sy = ((k // 2) % 2 - 0.5) * b.half[1]
            bx, by, byaw = layout["fixtures"][b.name]
            c, s = math.cos(byaw), math.sin(byaw)
            px, py = bx + c * sx - s * sy, by + s * sx + c * sy
            place = self.work_point(env, px, py, 0.008 + prop.half_height)
            arm = self._arm_for(env, layout["props"][n][1])
            dest = self._arm_for(env, py)
            if dest != arm and self.handover is not None:
                # Hand over through the spot in the middle: the giving arm sets the prop down
                # there, the other arm picks it up. Straight above the spot is out of a Piper's
                # reach at travel height, so each arm comes down to it at 45 deg from its own
                # side, fingers opening along x (across the approach): wrist yaw -90 deg on the
                # left arm, +90 deg on the right (the other way round is past the last joint's
                # range). The prop is set down turned the same way, so a rectangular box is then
                # picked across its narrow side.
                mid = self.work_point(env, *self.handover, prop.half_height)
                side = lambda a: (0.0, 1.0 if a == 0 else -1.0)  # noqa: E731
                wrist = lambda a: -math.pi / 2 if a == 0 else math.pi / 2  # noqa: E731
                steps.append(PickPlace(n, arm, mid, drop_yaw=wrist(arm), clearance=0.06, place_from=side(arm)))
                steps.append(PickPlace(n, dest, place, drop_yaw=0.0, clearance=0.08, grasp_yaw=wrist(dest),
                                       pick_from=side(dest)))
                continue
            steps.append(PickPlace(n, arm, place, place_yaw=0.0, clearance=0.08))
        return steps


_MEDICINE = [Prop("t", "box", (0.028, 0.016, 0.018), c, 0.05) for c in ("white", "yellow", "green")]
_PARTS = [Prop("t", "cylinder", (0.016, 0.02), "silver", 0.08), Prop("t", "box", (0.015, 0.015, 0.02), "grey", 0.08),
          Prop("t", "cylinder", (0.014, 0.025), "black", 0.08)]
_OBJECTS = [Prop("t", "box", (0.02, 0.02, 0.02), "red", 0.06), Prop("t", "cylinder", (0.018, 0.025), "blue", 0.06),
            Prop("t", "box", (0.03, 0.015, 0.02), "orange", 0.06), Prop("t", "cylinder", (0.015, 0.03), "purple", 0.06)]


def single_sort_medicine() -> SortTask:
    return SortTask(
        "single-sort-medicine", "agilex_single_arm",
        bins=[Bin("medicine_tray", ("medicine",), (0.0, 0.2), (0.07, 0.07), "blue"),
              Bin("parts_tray", ("part",), (0.0, -0.2), (0.07, 0.07), "orange")],
        templates={"medicine": _MEDICINE, "part": _PARTS}, counts={"medicine": 2, "part": 2},
        prop_region=((-0.17, 0.06), (-0.3, 0.3)),
        instructions=[
            "Sort the medicine boxes into the blue tray and the parts into the orange tray.",
            "Put each medicine box in the blue tray and each metal part in the orange tray.",
            "Separate the medicine from the parts: boxes to blue, parts to orange.",
            "Place the medicine boxes in the left tray and the parts in the right tray.",
            "Tidy the table by sorting medicine boxes and parts into their trays.",
        ])


def single_tray() -> SortTask:
    return SortTask(
        "single-tray", "agilex_single_arm",
        bins=[Bin("tray", ("object",), (0.0, 0.0), (0.08, 0.08), "grey")],
        templates={"object": _OBJECTS}, counts={"object": 3},
        prop_region=((-0.18, 0.06), (-0.3, 0.3)),
        instructions=[
            "Place all the objects into the tray.",
            "Put every item on the table in the grey tray.",
            "Pick up the objects one by one and drop them in the tray.",
            "Move the objects into the tray in the middle.",
            "Clear the table by putting the objects in the tray.",
        ])


def classify_blocks() -> SortTask:
    cube = {c: [Prop("t", "box", (0.02, 0.02, 0.02), c, 0.05)] for c in ("red", "blue")}
    return SortTask(
        "cobot-classify-blocks", "cobot_magic",
        bins=[Bin("red_tray", ("red",), (0.09, 0.22), (0.05, 0.05), "red"),
              Bin("blue_tray", ("blue",), (0.09, -0.22), (0.05, 0.05), "blue")],
        templates=cube, counts={"red": 2, "blue": 2},
        prop_region=((0.02, 0.16), (-0.4, 0.4)), handover=(0.08, 0.0),
        instructions=[
            "Put the red blocks in the red tray and the blue blocks in the blue tray.",
            "Classify the blocks by colour into the matching trays.",
            "Sort the coloured blocks: red ones to the red tray, blue ones to the blue tray.",
            "Place each block into the tray of the same colour.",
            "Group the blocks by colour using the two trays.",
        ], table_gap=0.42)
