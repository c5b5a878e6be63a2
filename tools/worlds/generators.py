"""Seeded dataset generators.

* ``clutter``: the paper's training distribution (Sec. III-B): 20 medium objects (boxes, spheres,
  cylinders) randomly placed and oriented in a 5 m room, 2 long pillars and 4 walls; the camera
  at a random 6-D pose in free space. Used by the dataset (``DATASET_GENERATORS``).

The closed-loop benchmark worlds (corridor, wall, forest, and a longer clutter room, each with a
start and a goal) live in :mod:`tools.worlds.scenarios`.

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

