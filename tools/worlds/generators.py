"""Seeded world generators.

* ``clutter``: the paper's training distribution (Sec. III-B): 20 medium objects (boxes, spheres,
  cylinders) randomly placed and oriented in a 5 m room, 2 long pillars and 4 walls; the camera
  at a random 6-D pose in free space. Used by the dataset.
* ``corridor``, ``wall``, ``forest``: closed-loop worlds with a start pose and a goal (paper Fig. 3
  is the corridor with pillars); used by the simulator.

Every generator takes a numpy ``Generator`` (or an int seed) and nothing else random, so the same
seed gives the same scene.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from colpred_daemon.geometry import CameraMount, Pose, quat_from_euler, quat_normalize

from .clearance import clearance
from .scene import Box, Cylinder, Obstacle, Scene, Sphere, Wall

# The camera frame is the optical frame attached to a level FLU body with no offset.
_OPTICAL = CameraMount(position=(0.0, 0.0, 0.0), pitch=0.0)


def as_rng(rng: np.random.Generator | int) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(int(rng))


@dataclass(frozen=True)
class ClutterParams:
    """The clutter room (defaults: the paper's training environments, Sec. III-B).

    Orientation of the camera: yaw uniform in [-pi, pi]; roll and pitch uniform in +-max_roll /
    +-max_pitch. The paper samples a "random 6-D pose"; a multirotor flies mostly level, so moderate
    bounds (0.35 rad = 20 deg) keep the images close to what the drone sees while still covering
    attitude changes during manoeuvres.
    """

    room_size: tuple[float, float, float] = (5.0, 5.0, 3.0)  # x, y, z extent of the free interior (m)
    wall_thickness: float = 0.2
    n_objects: int = 20
    object_size: tuple[float, float] = (0.2, 1.0)  # full extent range of box sides / diameters / lengths
    object_kinds: tuple[str, ...] = ("box", "sphere", "cylinder")
    n_pillars: int = 2
    pillar_radius: tuple[float, float] = (0.1, 0.3)  # vertical pillars spanning the room height
    floor: bool = False  # the paper lists 4 walls only; floor/ceiling are optional slabs
    ceiling: bool = False
    camera_margin: float = 0.1  # camera clearance must exceed drone_radius + camera_margin
    # The camera stays this far from the room walls (horizontally), so that few images are a
    # wall filling the view from a few decimetres.
    camera_wall_margin: float = 1.0
    max_roll: float = 0.35
    max_pitch: float = 0.35
    max_camera_tries: int = 1000

    def validate(self) -> None:
        if any(v <= 0 for v in self.room_size):
            raise ValueError(f"room_size must be > 0, got {list(self.room_size)}")
        if self.n_objects < 0 or self.n_pillars < 0:
            raise ValueError("n_objects and n_pillars must be >= 0")
        for name in ("object_size", "pillar_radius"):
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi):
                raise ValueError(f"{name} must be [lo, hi] with 0 < lo <= hi, got {[lo, hi]}")
        bad = set(self.object_kinds) - {"box", "sphere", "cylinder"}
        if bad or not self.object_kinds:
            raise ValueError(f"object_kinds must be among box, sphere, cylinder, got {list(self.object_kinds)}")
        if self.wall_thickness <= 0 or self.camera_margin < 0 or self.max_camera_tries < 1:
            raise ValueError("wall_thickness > 0, camera_margin >= 0 and max_camera_tries >= 1 required")
        if not (0 <= self.camera_wall_margin < min(self.room_size[:2]) / 2):
            raise ValueError("camera_wall_margin must be in [0, half the room's smaller side)")
        if not (0 <= self.max_roll <= math.pi and 0 <= self.max_pitch <= math.pi / 2):
            raise ValueError("max_roll must be in [0, pi] and max_pitch in [0, pi/2]")


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation (normalized Gaussian 4-vector), w >= 0."""
    q = quat_normalize(rng.normal(size=4))
    return q if q[0] >= 0 else -q


def random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def room_walls(size: tuple[float, float, float], thickness: float, floor: bool, ceiling: bool) -> list[Obstacle]:
    """Four walls whose inner faces bound [-sx/2, sx/2] x [-sy/2, sy/2] x [0, sz]."""
    sx, sy, sz = size
    hx, hy, t = sx / 2, sy / 2, thickness
    ox, oy = hx + t / 2, hy + t / 2  # wall centre lines (outside the interior)
    walls: list[Obstacle] = [
        Wall([-ox - t / 2, -oy], [ox + t / 2, -oy], 0.0, sz, t),
        Wall([-ox - t / 2, oy], [ox + t / 2, oy], 0.0, sz, t),
        Wall([-ox, -oy], [-ox, oy], 0.0, sz, t),
        Wall([ox, -oy], [ox, oy], 0.0, sz, t),
    ]
    slab = np.array([hx + t, hy + t, t / 2])
    if floor:
        walls.append(Box([0.0, 0.0, -t / 2], slab))
    if ceiling:
        walls.append(Box([0.0, 0.0, sz + t / 2], slab))
    return walls


def clutter_scene(rng: np.random.Generator | int, params: ClutterParams = ClutterParams()) -> Scene:
    rng = as_rng(rng)
    sx, sy, sz = params.room_size
    lo, hi = params.object_size
    obstacles: list[Obstacle] = room_walls(params.room_size, params.wall_thickness, params.floor, params.ceiling)
    kinds = list(params.object_kinds)
    for _ in range(params.n_objects):
        center = rng.uniform([-sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, sz])
        kind = kinds[int(rng.integers(len(kinds)))]
        if kind == "box":
            obstacles.append(Box(center, rng.uniform(lo, hi, size=3) / 2, random_quat(rng)))
        elif kind == "sphere":
            obstacles.append(Sphere(center, rng.uniform(lo, hi) / 2))
        else:
            obstacles.append(Cylinder(center, rng.uniform(lo, hi) / 2, rng.uniform(lo, hi) / 2, random_unit(rng)))
    for _ in range(params.n_pillars):
        xy = rng.uniform([-sx / 2, -sy / 2], [sx / 2, sy / 2])
        obstacles.append(Cylinder([xy[0], xy[1], sz / 2], rng.uniform(*params.pillar_radius), sz / 2, "z"))
    return Scene(tuple(obstacles), name="clutter")


def sample_camera_pose(
    rng: np.random.Generator, scene: Scene, params: ClutterParams, drone_radius: float
) -> Pose | None:
    """W_T_C at a random free position (clearance > drone_radius + margin), or None if none found."""
    sx, sy, sz = params.room_size
    need = drone_radius + params.camera_margin
    prims = scene.primitives()
    side = max(need, params.camera_wall_margin)
    lo = np.array([-sx / 2 + side, -sy / 2 + side, need])
    hi = np.array([sx / 2 - side, sy / 2 - side, sz - need])
    if np.any(hi <= lo):
        return None
    # Candidates in batches (vectorized clearance); the first free one wins, so the choice is
    # a deterministic function of the rng stream.
    batch = 64
    for _ in range(0, params.max_camera_tries, batch):
        cand = rng.uniform(lo, hi, size=(batch, 3))
        free = np.nonzero(clearance(prims, cand) > need)[0]
        if free.size:
            p = cand[free[0]]
            q = quat_from_euler(
                rng.uniform(-params.max_roll, params.max_roll),
                rng.uniform(-params.max_pitch, params.max_pitch),
                rng.uniform(-math.pi, math.pi),
            )
            return _OPTICAL.camera_pose(Pose(p, q))
    return None


def clutter_sample(
    rng: np.random.Generator | int, params: ClutterParams = ClutterParams(), drone_radius: float = 0.25
) -> tuple[Scene, Pose]:
    """One training sample: a clutter scene and a free camera pose W_T_C in it."""
    rng = as_rng(rng)
    for _ in range(100):
        scene = clutter_scene(rng, params)
        pose = sample_camera_pose(rng, scene, params, drone_radius)
        if pose is not None:
            return scene, pose
    raise ValueError("clutter: no free camera pose found in 100 scenes (room too small or too full)")


# Registry of dataset generators: name -> (params dataclass, sample function).
DATASET_GENERATORS: dict[str, tuple[type, Callable[..., tuple[Scene, Pose]]]] = {
    "clutter": (ClutterParams, clutter_sample),
}


# -- closed-loop worlds (start pose W_T_B and goal) ----------------------------------------------
FLIGHT_Z = 1.5  # flight altitude of the closed-loop worlds (m)
# Start and goal must have at least this clearance (m): drone radius 0.25 + margin.
ENDPOINT_CLEARANCE = 0.6


def _level_pose(x: float, y: float, z: float, yaw: float = 0.0) -> Pose:
    return Pose(np.array([x, y, z], dtype=float), quat_from_euler(0.0, 0.0, yaw))


def _place_discs(
    rng: np.random.Generator, n: int, radius: tuple[float, float], x: tuple[float, float],
    y: tuple[float, float], min_gap: float, placed: list[tuple[float, float, float]] | None = None,
    tries_per_disc: int = 50,
) -> list[tuple[float, float, float]]:
    """Up to n discs (x, y, r) uniform in the rectangle, surfaces at least min_gap apart."""
    discs = list(placed or [])
    target = len(discs) + n
    for _ in range(n * tries_per_disc):
        if len(discs) >= target:
            break
        r = float(rng.uniform(*radius))
        cx, cy = float(rng.uniform(*x)), float(rng.uniform(*y))
        if all(math.hypot(cx - px, cy - py) - r - pr >= min_gap for px, py, pr in discs):
            discs.append((cx, cy, r))
    return discs


@dataclass(frozen=True)
class CorridorParams:
    """Paper Fig. 3: a corridor (two walls ~4 m apart) filled with pillars, the goal behind it."""

    length: float = 12.0  # walls from x = 0 to x = length
    width: float = 4.0  # free width between the walls' inner faces
    height: float = 3.0
    n_pillars: int = 6
    pillar_radius: tuple[float, float] = (0.15, 0.3)
    min_gap: float = 0.9  # free distance between pillar surfaces and to the walls (m)
    start_x: float = -2.0
    goal_behind: float = 3.0  # goal at x = length + goal_behind, y = 0


def corridor(rng: np.random.Generator | int, prm: CorridorParams = CorridorParams()) -> Scene:
    rng = as_rng(rng)
    hw = prm.width / 2
    t = 0.2
    obs: list[Obstacle] = [Wall([0.0, -hw - t / 2], [prm.length, -hw - t / 2], 0.0, prm.height, t),
                           Wall([0.0, hw + t / 2], [prm.length, hw + t / 2], 0.0, prm.height, t)]
    # One pillar near the centre line so that flying straight to the goal needs avoidance.
    r0 = float(rng.uniform(*prm.pillar_radius))
    first = [(float(rng.uniform(0.3, 0.6) * prm.length), float(rng.uniform(-0.2, 0.2)), r0)]
    rmax = prm.pillar_radius[1]
    discs = _place_discs(rng, max(prm.n_pillars - 1, 0), prm.pillar_radius, (1.0, prm.length - 1.0),
                         (-hw + rmax + prm.min_gap, hw - rmax - prm.min_gap), prm.min_gap, first)
    obs += [Cylinder([x, y, prm.height / 2], r, prm.height / 2, "z") for x, y, r in discs[: prm.n_pillars]]
    return Scene(tuple(obs), _level_pose(prm.start_x, 0.0, FLIGHT_Z),
                 np.array([prm.length + prm.goal_behind, 0.0, FLIGHT_Z]), "corridor")


@dataclass(frozen=True)
class WallParams:
    """Paper Sec. V-D: the goal 15 m straight ahead, behind a wall."""

    goal_distance: float = 15.0
    wall_x: float = 11.0
    wall_width: tuple[float, float] = (3.0, 5.0)
    wall_height: float = 3.5
    max_offset: float = 0.8  # the wall is never exactly centred, so there is no symmetric deadlock
    n_obstacles: int = 3  # extra pillars / boxes between start and wall
    clear_start: float = 2.5  # no obstacle within this distance ahead of the start


def wall(rng: np.random.Generator | int, prm: WallParams = WallParams()) -> Scene:
    rng = as_rng(rng)
    w = float(rng.uniform(*prm.wall_width))
    off = float(rng.uniform(-prm.max_offset, prm.max_offset))
    obs: list[Obstacle] = [Wall([prm.wall_x, off - w / 2], [prm.wall_x, off + w / 2], 0.0, prm.wall_height, 0.2)]
    discs = _place_discs(rng, prm.n_obstacles, (0.15, 0.35), (prm.clear_start + 0.5, prm.wall_x - 2.0),
                         (-2.0, 2.0), 1.0)
    for x, y, r in discs:
        if rng.random() < 0.5:
            obs.append(Cylinder([x, y, prm.wall_height / 2], r, prm.wall_height / 2, "z"))
        else:
            obs.append(Box([x, y, 1.0], [r, r, 1.0], quat_from_euler(0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))))
    return Scene(tuple(obs), _level_pose(0.0, 0.0, FLIGHT_Z),
                 np.array([prm.goal_distance, 0.0, FLIGHT_Z]), "wall")


@dataclass(frozen=True)
class ForestParams:
    """Random vertical trees (cylinders) at a density between start and goal."""

    length: float = 20.0  # goal at x = length
    half_width: float = 6.0
    density: float = 0.12  # trees per m^2 over x in [2, length - 2], |y| <= half_width
    trunk_radius: tuple[float, float] = (0.1, 0.25)
    tree_height: float = 6.0
    min_gap: float = 0.8  # free distance between trunks (m)


def forest(rng: np.random.Generator | int, prm: ForestParams = ForestParams()) -> Scene:
    rng = as_rng(rng)
    if prm.density < 0:
        raise ValueError(f"forest density must be >= 0, got {prm.density}")
    x0, x1 = 2.0, prm.length - 2.0
    n = int(rng.poisson(prm.density * max(x1 - x0, 0.0) * 2 * prm.half_width))
    discs = _place_discs(rng, n, prm.trunk_radius, (x0, x1), (-prm.half_width, prm.half_width), prm.min_gap)
    obs = tuple(Cylinder([x, y, prm.tree_height / 2], r, prm.tree_height / 2, "z") for x, y, r in discs)
    return Scene(obs, _level_pose(0.0, 0.0, FLIGHT_Z), np.array([prm.length, 0.0, FLIGHT_Z]), "forest")


def endpoints_clear(scene: Scene, need: float = ENDPOINT_CLEARANCE) -> bool:
    """True if the start position and the goal have clearance > need."""
    pts = [p for p in ((scene.start.p if scene.start is not None else None), scene.goal) if p is not None]
    return bool(np.all(clearance(scene, np.array(pts)) > need)) if pts else True


# Registry of closed-loop worlds: name -> (params dataclass, generator(rng, params) -> Scene).
WORLD_GENERATORS: dict[str, tuple[type, Callable[..., Scene]]] = {
    "corridor": (CorridorParams, corridor),
    "wall": (WallParams, wall),
    "forest": (ForestParams, forest),
}


def make_world(name: str, seed: int, params: object | None = None) -> Scene:
    """The closed-loop world ``name`` for ``seed``; redraws (same stream) until start/goal are free."""
    if name not in WORLD_GENERATORS:
        raise ValueError(f"unknown world {name!r} (known: {', '.join(WORLD_GENERATORS)})")
    cls, fn = WORLD_GENERATORS[name]
    prm = params if params is not None else cls()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0E0]))
    for _ in range(50):
        scene = fn(rng, prm)
        if endpoints_clear(scene):
            return scene
    raise ValueError(f"world {name!r}: start or goal blocked in 50 draws for seed {seed}")
