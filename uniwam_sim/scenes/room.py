"""Seeded procedural room: walls, textures, lights, furniture with front edges, navigable mask.

``generate_room(seed)`` draws a layout (pure data, cheap); ``build_spec(layout, ...)`` turns it
into an ``mujoco.MjSpec`` that the env attaches a robot to. The layout carries everything the MAP
pipeline needs: the occupancy grid, the clearance-aware navigable mask, and each piece's
front-edge midpoint and normal.

World frame: the room spans [0, size_x] x [0, size_y] on the floor (z = 0), z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from ..errors import check_name
from ..occupancy import Grid, navigable, rasterize
from .furniture import CATEGORIES, FurnitureSpec, add_furniture, sample_size

__all__ = ["Piece", "RoomLayout", "build_spec", "generate_room"]

GRID_RESOLUTION_M = 0.05
WALL_THICKNESS_M = 0.1
WALL_HEIGHT_M = 2.6
# Every room gets these categories, so each has >= 5 report target categories.
REQUIRED = ("sink", "countertop", "tv_cabinet", "water_dispenser", "table")
OPTIONAL = ("wall_side_cabinet", "round_side_table", "potted_plant")


@dataclass(frozen=True)
class Piece:
    """One furniture instance. ``pose`` is (x, y, yaw) of its footprint centre; yaw points the
    local +x axis along the front-edge normal (into the room)."""

    name: str
    category: str
    spec: FurnitureSpec
    pose: tuple[float, float, float]
    color_name: str

    @property
    def front_normal(self) -> np.ndarray:
        return np.array([math.cos(self.pose[2]), math.sin(self.pose[2])])

    @property
    def front_midpoint(self) -> np.ndarray:
        return np.array(self.pose[:2]) + self.front_normal * self.spec.depth / 2

    def footprint(self):
        """('box', (cx, cy, yaw, hx, hy)) or ('circle', (cx, cy, r))."""
        x, y, yaw = self.pose
        if self.spec.round:
            return "circle", (x, y, self.spec.width / 2)
        return "box", (x, y, yaw, self.spec.depth / 2, self.spec.width / 2)


@dataclass
class RoomLayout:
    seed: int
    size: tuple[float, float]
    pieces: list[Piece]
    walls: list[tuple[float, float, float, float, float]]  # oriented boxes (cx, cy, yaw, hx, hy)
    grid: Grid  # occupancy
    robot_radius: float
    nav_mask: np.ndarray = field(repr=False)  # bool [row=y, col=x], largest free component
    floor_rgb: tuple[float, float, float] = (0.6, 0.55, 0.5)
    wall_rgb: tuple[float, float, float] = (0.85, 0.85, 0.8)
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    @property
    def origin(self) -> tuple[float, float]:
        return self.grid.origin

    def piece(self, name: str) -> Piece:
        """The piece called ``name``; an unknown name raises UnknownNameError (a KeyError) listing the valid ones."""
        for p in self.pieces:
            if p.name == name:
                return p
        check_name(f"piece of room layout seed {self.seed}", name, [p.name for p in self.pieces])


_COLORS = {
    "white": (0.9, 0.9, 0.88), "black": (0.12, 0.12, 0.13), "grey": (0.5, 0.5, 0.52),
    "brown": (0.45, 0.3, 0.18), "beige": (0.82, 0.74, 0.6), "blue": (0.2, 0.35, 0.7),
    "green": (0.25, 0.55, 0.3), "red": (0.7, 0.2, 0.18),
}


def _boxes_overlap(a, b, margin: float) -> bool:
    """Separating-axis test for two oriented boxes (cx, cy, yaw, hx, hy) grown by margin."""
    def axes(bx):
        c, s = math.cos(bx[2]), math.sin(bx[2])
        return [np.array([c, s]), np.array([-s, c])]
    def corners(bx):
        u, v = axes(bx)
        ctr = np.array(bx[:2])
        return [ctr + sx * (bx[3] + margin / 2) * u + sy * (bx[4] + margin / 2) * v for sx in (-1, 1) for sy in (-1, 1)]
    ca, cb = corners(a), corners(b)
    for ax in axes(a) + axes(b):
        pa, pb = [c @ ax for c in ca], [c @ ax for c in cb]
        if max(pa) < min(pb) or max(pb) < min(pa):
            return False
    return True


def _as_box(fp):
    kind, p = fp
    return p if kind == "box" else (p[0], p[1], 0.0, p[2], p[2])


def generate_room(seed: int, robot_radius: float = 0.45, *, furnished: bool = True) -> RoomLayout:
    """Draw a room layout from ``seed`` (deterministic). ``furnished=False``: walls only."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x500D]))
    sx, sy = float(rng.uniform(6.5, 9.0)), float(rng.uniform(5.5, 7.5))
    t = WALL_THICKNESS_M
    walls = [
        (sx / 2, -t / 2, 0.0, sx / 2 + t, t / 2), (sx / 2, sy + t / 2, 0.0, sx / 2 + t, t / 2),
        (-t / 2, sy / 2, 0.0, t / 2, sy / 2 + t), (sx + t / 2, sy / 2, 0.0, t / 2, sy / 2 + t),
    ]
    # A partial partition wall in some rooms, so some approaches need the A* corridor.
    if furnished and rng.random() < 0.4:
        length = float(rng.uniform(1.2, 2.2))
        if rng.random() < 0.5:
            x = float(rng.uniform(0.35, 0.65) * sx)
            from_bottom = rng.random() < 0.5
            cy = length / 2 if from_bottom else sy - length / 2
            walls.append((x, cy, 0.0, t / 2, length / 2))
        else:
            y = float(rng.uniform(0.35, 0.65) * sy)
            from_left = rng.random() < 0.5
            cx = length / 2 if from_left else sx - length / 2
            walls.append((cx, y, 0.0, length / 2, t / 2))

    categories = list(REQUIRED) + [c for c in OPTIONAL if rng.random() < 0.7] if furnished else []
    pieces: list[Piece] = []
    placed: list[tuple] = [("box", w) for w in walls[4:]]
    counts: dict[str, int] = {}
    for cat in categories:
        spec = sample_size(cat, rng)
        for _ in range(60):
            if spec.wall:
                side = int(rng.integers(4))
                # side 0: wall y=0 (normal +y), 1: y=sy (-y), 2: x=0 (+x), 3: x=sx (-x)
                along = sx if side < 2 else sy
                u = float(rng.uniform(spec.width / 2 + 0.3, along - spec.width / 2 - 0.3))
                off = spec.depth / 2 + 0.01
                x, y, yaw = {
                    0: (u, off, math.pi / 2), 1: (u, sy - off, -math.pi / 2),
                    2: (off, u, 0.0), 3: (sx - off, u, math.pi),
                }[side]
            else:
                x = float(rng.uniform(1.4, sx - 1.4))
                y = float(rng.uniform(1.4, sy - 1.4))
                # The front faces the open middle of the room (the side towards the centre).
                to_centre = math.atan2(sy / 2 - y, sx / 2 - x)
                yaw = round(to_centre / (math.pi / 2)) * math.pi / 2 + float(rng.normal(0, 0.05))
            color = str(rng.choice(list(_COLORS)))
            cand = Piece(f"{cat}_{counts.get(cat, 0)}", cat, spec, (x, y, yaw), color)
            fp = cand.footprint()
            # Keep pieces apart so that each front side has room for the robot.
            clear = 2 * robot_radius + 0.15
            if any(_boxes_overlap(_as_box(fp), _as_box(o), clear) for o in placed):
                continue
            pieces.append(cand)
            placed.append(fp)
            counts[cat] = counts.get(cat, 0) + 1
            break

    margin = 0.3
    origin = (-margin, -margin)
    boxes = list(walls) + [p.footprint()[1] for p in pieces if p.footprint()[0] == "box"]
    circles = [p.footprint()[1] for p in pieces if p.footprint()[0] == "circle"]
    grid = rasterize((sx + 2 * margin, sy + 2 * margin), origin, GRID_RESOLUTION_M, boxes=boxes, circles=circles)
    nav = navigable(grid, robot_radius)
    # Keep the largest connected free region: the robot can reach every cell of it.
    n, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=4)  # as the planner
    if n > 1:
        sizes = np.bincount(labels.ravel())[1:]
        nav = labels == (1 + int(np.argmax(sizes)))
    floor = tuple(float(v) for v in rng.uniform([0.35, 0.3, 0.25], [0.8, 0.75, 0.7]))
    wall = tuple(float(v) for v in rng.uniform([0.7, 0.7, 0.65], [0.95, 0.95, 0.92]))
    light = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)), -1.0)
    return RoomLayout(int(seed), (sx, sy), pieces, walls, grid, robot_radius, nav, floor, wall, light)


def build_spec(layout: RoomLayout, *, shadows: bool = False, timestep: float = 1.0 / 240.0) -> mujoco.MjSpec:
    """The room as an ``MjSpec`` (no robot). Furniture bodies are named after their pieces."""
    spec = mujoco.MjSpec()
    spec.modelname = f"room_{layout.seed}"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.quality.shadowsize = 4096 if shadows else 0
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    sx, sy = layout.size
    t_wall = WALL_THICKNESS_M
    tex = spec.add_texture(name="floor_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                           width=256, height=256, rgb1=layout.floor_rgb, rgb2=[c * 0.85 for c in layout.floor_rgb])
    mat = spec.add_material(name="floor_mat", texrepeat=[sx / 0.6, sy / 0.6], texuniform=False)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    wb = spec.worldbody
    floor = wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[sx / 2, sy / 2, 0], size=[sx / 2 + 0.5, sy / 2 + 0.5, 0.05],
                        material="floor_mat")
    floor.contype = floor.conaffinity = 0  # the base slides on its planar joints; nothing rests on the floor
    wall_rgba = list(layout.wall_rgb) + [1.0]
    for i, (cx, cy, yaw, hx, hy) in enumerate(layout.walls):
        wb.add_geom(name=f"wall_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[cx, cy, WALL_HEIGHT_M / 2],
                    quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], size=[hx, hy, WALL_HEIGHT_M / 2], rgba=wall_rgba)
    ceiling = wb.add_geom(name="ceiling", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[sx / 2, sy / 2, WALL_HEIGHT_M + 0.02],
                          size=[sx / 2 + t_wall, sy / 2 + t_wall, 0.02], rgba=[0.92, 0.92, 0.9, 1.0])
    ceiling.contype = ceiling.conaffinity = 0
    wb.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=list(layout.light_dir), pos=[sx / 2, sy / 2, 3.0],
                 diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1], castshadow=shadows)
    wb.add_light(name="fill", pos=[sx / 2, sy / 2, 2.4], diffuse=[0.25, 0.25, 0.25], specular=[0, 0, 0], castshadow=False,
                 attenuation=[1, 0, 0])
    rng = np.random.default_rng(np.random.SeedSequence([layout.seed, 0xC010]))
    for piece in layout.pieces:
        add_furniture(wb, piece.name, piece.spec, piece.pose, _COLORS[piece.color_name], rng)
    return spec


def categories() -> tuple[str, ...]:
    return CATEGORIES
