"""The closed-loop benchmark worlds: seeded scenes with a start pose and a goal.

This is the one home of the worlds that ``python -m tools.sim`` flies and that every published
closed-loop benchmark number was measured on (``tools.sim.scenarios`` re-exports it;
``python -m tools.worlds make NAME --seed S`` writes the same scene as a file). Changing a
generator, a parameter default or the seed handling changes the benchmark: the pinned fingerprints
in tests/test_worlds_generators.py notice it.

* ``corridor`` (paper Fig. 3): a walled corridor along +x filled with pillars, one of them on the
  straight line to the goal, which lies behind the corridor's exit.
* ``wall`` (paper Sec. V-D experiment): goal 15 m ahead, behind a wall, a few obstacles on the way.
* ``forest``: random vertical trees at a density (trees per m^2) between start and goal.
* ``clutter``: the training distribution (:func:`tools.worlds.generators.clutter_scene`'s objects at
  its density) in a longer room, start and goal at its two ends.
* detour worlds, where the straight line is blocked and a reactive controller stalls:
  ``behind_wall`` (the goal 1-3 m behind a 3-6 m wall), ``window`` (a wall across the way with one
  1.2-1.6 m opening 0.8-2.5 m off the line), ``dead_end`` (a U open toward the start on the line);
  their walls are 6 m tall (a 3.5 m wall was flown over by the NMPC, which may pitch its path).

Every world is checked to be *solvable* for the LMF at its flight altitude: a 4-connected grid path
from start to goal whose cells all have clearance > drone radius + margin. A seed whose draw is not
solvable is redrawn from the same seeded stream, so seed -> scene stays a function.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from colpred_daemon.geometry import Pose, quat_from_euler

from .clearance import clearance
from .generators import ClutterParams, as_rng, clutter_scene
from .scene import Box, Cylinder, Obstacle, Scene, Wall

# The LMF's radius (m): half its 0.43 m diameter (paper Sec. V-D). The one source of this value;
# tools.sim.outcome (collision truth) imports it from here.
LMF_RADIUS = 0.215
FLIGHT_Z = 1.5
# Free-path margin beyond the drone radius for the solvability check (m): a world is only kept if
# it can be crossed with this much room, so failures are the controller's, not the generator's.
PATH_MARGIN = 0.15
GRID_STEP = 0.1
MAX_DRAWS = 50
# Seed -> stream: a spawn key keeps it independent of other uses of the same seed (entropy
# [seed, const] gave visibly correlated first draws for even seeds).
SPAWN_KEY = (0x5C3,)


def _level(p: tuple[float, float, float], yaw: float = 0.0) -> Pose:
    return Pose(np.asarray(p, dtype=float), quat_from_euler(0.0, 0.0, yaw))


# -- generators --------------------------------------------------------------------------------
@dataclass(frozen=True)
class CorridorParams:
    length: float = 14.0  # corridor walls from x = 0 to x = length
    width: float = 4.0  # inner width (walls at y = +-width/2)
    height: float = 3.0
    n_pillars: int = 7  # plus the one on the centre line
    pillar_radius: tuple[float, float] = (0.15, 0.3)
    # Minimum free distance between pillar surfaces, and between a pillar and a wall (m): every
    # gap is either wide enough to pass with margin or absent; no slit narrower than that.
    min_gap: float = 0.9
    start_x: float = -2.0
    goal_behind: float = 3.0  # goal at x = length + goal_behind


def corridor(rng: np.random.Generator | int, prm: CorridorParams = CorridorParams()) -> Scene:
    rng = as_rng(rng)
    hw = prm.width / 2
    obs: list[Obstacle] = [
        Wall([0.0, -hw - 0.1], [prm.length, -hw - 0.1], 0.0, prm.height, 0.2),
        Wall([0.0, hw + 0.1], [prm.length, hw + 0.1], 0.0, prm.height, 0.2),
    ]
    pillars: list[tuple[float, float, float]] = []
    # One pillar on the centre line (the straight path to the goal must need avoidance), then the
    # rest uniformly in the corridor, rejecting overlaps closer than min_gap.
    r0 = float(rng.uniform(*prm.pillar_radius))
    pillars.append((float(rng.uniform(0.35, 0.75) * prm.length), float(rng.uniform(-0.15, 0.15)), r0))
    tries = 0
    while len(pillars) < prm.n_pillars + 1 and tries < 2000:
        tries += 1
        r = float(rng.uniform(*prm.pillar_radius))
        x = float(rng.uniform(1.0, prm.length - 0.5))
        y = float(rng.uniform(-hw + r + prm.min_gap, hw - r - prm.min_gap))
        if all(math.hypot(x - px, y - py) - r - pr >= prm.min_gap for px, py, pr in pillars):
            pillars.append((x, y, r))
    for x, y, r in pillars:
        obs.append(Cylinder([x, y, prm.height / 2], r, prm.height / 2, "z"))
    return Scene(tuple(obs), _level((prm.start_x, 0.0, FLIGHT_Z)),
                 np.array([prm.length + prm.goal_behind, 0.0, FLIGHT_Z]), "corridor")


@dataclass(frozen=True)
class WallParams:
    distance: float = 15.0  # goal straight ahead (paper: 15 m, 1.5 m/s)
    wall_x: float = 12.0
    wall_width: tuple[float, float] = (3.0, 5.0)
    wall_height: float = 3.5
    n_obstacles: int = 4
    clear_start: float = 2.0


def wall(rng: np.random.Generator | int, prm: WallParams = WallParams()) -> Scene:
    rng = as_rng(rng)
    w = float(rng.uniform(*prm.wall_width))
    off = float(rng.uniform(-0.8, 0.8))  # the wall is never centred exactly: no symmetric deadlock
    obs: list[Obstacle] = [Wall([prm.wall_x, off - w / 2], [prm.wall_x, off + w / 2], 0.0,
                                prm.wall_height, 0.2)]
    for i in range(prm.n_obstacles):
        x = float(rng.uniform(prm.clear_start + 1.0, prm.wall_x - 2.0))
        y = float(rng.uniform(-1.5, 1.5))
        if rng.random() < 0.5:
            obs.append(Cylinder([x, y, 2.0], float(rng.uniform(0.15, 0.35)), 2.0, "z"))
        else:
            h = rng.uniform([0.2, 0.3, 1.0], [0.5, 0.8, 1.5])
            obs.append(Box([x, y, h[2]], h, quat_from_euler(0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))))
    return Scene(tuple(obs), _level((0.0, 0.0, FLIGHT_Z)),
                 np.array([prm.distance, 0.0, FLIGHT_Z]), "wall")


@dataclass(frozen=True)
class ForestParams:
    length: float = 20.0  # goal at x = length
    half_width: float = 6.0
    density: float = 0.12  # trees per m^2 in x in [2, length - 2], |y| <= half_width
    trunk_radius: tuple[float, float] = (0.1, 0.25)
    tree_height: float = 6.0
    min_gap: float = 0.9  # free distance between trunks (m), as the corridor's


def forest(rng: np.random.Generator | int, prm: ForestParams = ForestParams()) -> Scene:
    rng = as_rng(rng)
    x0, x1 = 2.0, prm.length - 2.0
    area = (x1 - x0) * 2 * prm.half_width
    n = int(rng.poisson(prm.density * area))
    trees: list[tuple[float, float, float]] = []
    for _ in range(n * 20):
        if len(trees) >= n:
            break
        r = float(rng.uniform(*prm.trunk_radius))
        x, y = float(rng.uniform(x0, x1)), float(rng.uniform(-prm.half_width, prm.half_width))
        if all(math.hypot(x - tx, y - ty) - r - tr >= prm.min_gap for tx, ty, tr in trees):
            trees.append((x, y, r))
    obs = tuple(Cylinder([x, y, prm.tree_height / 2], r, prm.tree_height / 2, "z") for x, y, r in trees)
    return Scene(obs, _level((0.0, 0.0, FLIGHT_Z)), np.array([prm.length, 0.0, FLIGHT_Z]), "forest")


@dataclass(frozen=True)
class ClutterRoomParams:
    length: float = 14.0
    width: float = 5.0
    height: float = 3.0
    density: float = 20 / 75.0  # the training room's 20 objects per 5 x 5 x 3 m


def clutter(rng: np.random.Generator | int, prm: ClutterRoomParams = ClutterRoomParams()) -> Scene:
    rng = as_rng(rng)
    n = int(round(prm.density * prm.length * prm.width * prm.height))
    base = clutter_scene(rng, ClutterParams(room_size=(prm.length, prm.width, prm.height), n_objects=n))
    hx = prm.length / 2
    return Scene(base.obstacles, _level((-hx + 0.8, 0.0, FLIGHT_Z)),
                 np.array([hx - 0.8, 0.0, FLIGHT_Z]), "clutter")


# -- detour worlds (issue 12): the straight line to the goal is blocked ---------------------------
@dataclass(frozen=True)
class BehindWallParams:
    """The paper's experiment, varied: a free-standing wall with the goal hidden right behind it."""

    wall_x: tuple[float, float] = (5.0, 10.0)  # wall plane ahead of the start
    wall_width: tuple[float, float] = (3.0, 6.0)
    wall_offset: tuple[float, float] = (-0.8, 0.8)  # wall centre off the start-goal line (y)
    goal_behind: tuple[float, float] = (1.0, 3.0)  # goal this far behind the wall plane
    wall_height: float = 6.0  # taller than the NMPC ever climbs: the way is around, not over
    thickness: float = 0.2


def behind_wall(rng: np.random.Generator | int, prm: BehindWallParams = BehindWallParams()) -> Scene:
    rng = as_rng(rng)
    x = float(rng.uniform(*prm.wall_x))
    w = float(rng.uniform(*prm.wall_width))
    off = float(rng.uniform(*prm.wall_offset))
    gx = x + float(rng.uniform(*prm.goal_behind))
    obs: tuple[Obstacle, ...] = (Wall([x, off - w / 2], [x, off + w / 2], 0.0, prm.wall_height,
                                      prm.thickness),)
    return Scene(obs, _level((0.0, 0.0, FLIGHT_Z)), np.array([gx, 0.0, FLIGHT_Z]), "behind_wall")


@dataclass(frozen=True)
class WindowParams:
    """A wall across the way, longer than the search grid, with one opening off the line."""

    wall_x: tuple[float, float] = (5.0, 9.0)
    opening_width: tuple[float, float] = (1.2, 1.6)
    # distance of the opening's near edge from the start-goal line (either side)
    near_edge: tuple[float, float] = (0.8, 2.5)
    half_length: float = 14.0  # each wall piece reaches this far from the line: no way around
    goal_behind: tuple[float, float] = (2.0, 5.0)
    wall_height: float = 6.0  # taller than the NMPC ever climbs: the way is around, not over
    thickness: float = 0.2


def window(rng: np.random.Generator | int, prm: WindowParams = WindowParams()) -> Scene:
    rng = as_rng(rng)
    x = float(rng.uniform(*prm.wall_x))
    width = float(rng.uniform(*prm.opening_width))
    near = float(rng.uniform(*prm.near_edge))
    side = 1.0 if rng.random() < 0.5 else -1.0
    lo, hi = sorted((side * near, side * (near + width)))  # the opening spans y in [lo, hi]
    gx = x + float(rng.uniform(*prm.goal_behind))
    obs: tuple[Obstacle, ...] = (
        Wall([x, -prm.half_length], [x, lo], 0.0, prm.wall_height, prm.thickness),
        Wall([x, hi], [x, prm.half_length], 0.0, prm.wall_height, prm.thickness),
    )
    return Scene(obs, _level((0.0, 0.0, FLIGHT_Z)), np.array([gx, 0.0, FLIGHT_Z]), "window")


@dataclass(frozen=True)
class DeadEndParams:
    """A U of three walls open toward the start (a concave trap on the line), goal behind it."""

    back_x: tuple[float, float] = (6.0, 10.0)  # the U's closed end
    depth: tuple[float, float] = (2.0, 4.0)  # arm length toward the start
    width: tuple[float, float] = (2.0, 4.0)  # inner width between the arms
    offset: tuple[float, float] = (-0.5, 0.5)  # U centre off the line (y)
    goal_behind: tuple[float, float] = (1.5, 4.0)
    wall_height: float = 6.0  # taller than the NMPC ever climbs: the way is around, not over
    thickness: float = 0.2


def dead_end(rng: np.random.Generator | int, prm: DeadEndParams = DeadEndParams()) -> Scene:
    rng = as_rng(rng)
    xb = float(rng.uniform(*prm.back_x))
    depth = float(rng.uniform(*prm.depth))
    hw = float(rng.uniform(*prm.width)) / 2 + prm.thickness / 2
    yc = float(rng.uniform(*prm.offset))
    gx = xb + float(rng.uniform(*prm.goal_behind))
    t, h = prm.thickness, prm.wall_height
    obs: tuple[Obstacle, ...] = (
        Wall([xb, yc - hw - t / 2], [xb, yc + hw + t / 2], 0.0, h, t),  # closed end
        Wall([xb - depth, yc - hw], [xb, yc - hw], 0.0, h, t),
        Wall([xb - depth, yc + hw], [xb, yc + hw], 0.0, h, t),
    )
    return Scene(obs, _level((0.0, 0.0, FLIGHT_Z)), np.array([gx, 0.0, FLIGHT_Z]), "dead_end")


GENERATORS: dict[str, Callable[..., Scene]] = {
    "corridor": corridor,
    "wall": wall,
    "forest": forest,
    "clutter": clutter,
    "behind_wall": behind_wall,
    "window": window,
    "dead_end": dead_end,
}
SCENARIOS = tuple(GENERATORS)
PARAMS: dict[str, type] = {
    "corridor": CorridorParams,
    "wall": WallParams,
    "forest": ForestParams,
    "clutter": ClutterRoomParams,
    "behind_wall": BehindWallParams,
    "window": WindowParams,
    "dead_end": DeadEndParams,
}
# The worlds whose straight line to the goal is blocked (they need the guidance layer).
DETOUR_SCENARIOS = ("behind_wall", "window", "dead_end")


# -- checks ------------------------------------------------------------------------------------
def check_scene_task(scene: Scene, drone_radius: float = LMF_RADIUS, goal_radius: float = 0.5) -> None:
    """ValueError (one line) unless the scene has a start and a goal that are both free."""
    if scene.start is None or scene.goal is None:
        raise ValueError(f"scene {scene.name or ''!r} needs a start pose and a goal for a closed-loop episode")
    for what, p in (("start", scene.start.p), ("goal", np.asarray(scene.goal, dtype=float))):
        gap = float(clearance(scene, p[None])[0]) if scene.obstacles else math.inf
        if p[2] - drone_radius < 0.0:
            raise ValueError(f"{what} {np.round(p, 3).tolist()} is below the ground for a drone of radius {drone_radius} m")
        if gap < drone_radius:
            where = "inside an obstacle" if gap < 0 else f"{gap:.2f} m from an obstacle (drone radius {drone_radius} m)"
            raise ValueError(f"{what} {np.round(p, 3).tolist()} is in collision: {where}")
    if np.linalg.norm(np.asarray(scene.goal) - scene.start.p) <= goal_radius:
        raise ValueError("goal is already within the goal radius of the start")


def solvable(scene: Scene, radius: float = LMF_RADIUS + PATH_MARGIN, z: float | None = None) -> bool:
    """A 4-connected grid path (step GRID_STEP) at the start's altitude with clearance > radius."""
    start, goal = scene.start.p, np.asarray(scene.goal, dtype=float)
    z = start[2] if z is None else z
    lo = np.minimum(start[:2], goal[:2]) - 8.0
    hi = np.maximum(start[:2], goal[:2]) + 8.0
    xs = np.arange(lo[0], hi[0] + GRID_STEP, GRID_STEP)
    ys = np.arange(lo[1], hi[1] + GRID_STEP, GRID_STEP)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    free = (clearance(scene, pts) > radius).reshape(gx.shape) if scene.obstacles else np.ones(gx.shape, bool)
    si = (int(round((start[0] - lo[0]) / GRID_STEP)), int(round((start[1] - lo[1]) / GRID_STEP)))
    gi = (int(round((goal[0] - lo[0]) / GRID_STEP)), int(round((goal[1] - lo[1]) / GRID_STEP)))
    if not (free[si] and free[gi]):
        return False
    seen = np.zeros_like(free)
    seen[si] = True
    todo = deque([si])
    while todo:
        i, j = todo.popleft()
        if (i, j) == gi:
            return True
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                todo.append((a, b))
    return False


# -- seed -> world -----------------------------------------------------------------------------
def make_world(name: str, seed: int, params: object | None = None) -> Scene:
    """The benchmark world ``name`` for ``seed`` (``params``: its generator's, default the benchmark's).

    Draws from ``SeedSequence(seed, spawn_key=SPAWN_KEY)`` until a draw has a free start and goal
    and is :func:`solvable`; with ``params=None`` this is exactly the world ``tools.sim`` flies.
    """
    if name not in GENERATORS:
        raise ValueError(f"unknown world {name!r} (choose {', '.join(SCENARIOS)})")
    fn = GENERATORS[name]
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=SPAWN_KEY))
    for _ in range(MAX_DRAWS):
        scene = fn(rng) if params is None else fn(rng, params)
        try:
            check_scene_task(scene)
        except ValueError:
            continue
        if solvable(scene):
            return scene
    raise ValueError(f"scenario {name!r}: no solvable world in {MAX_DRAWS} draws for seed {seed}")


def build_scene(name: str, seed: int, scene_file: str | Path | None = None) -> Scene:
    """The scene of a scenario name and seed (:func:`make_world`), or the scene file when given."""
    if scene_file is not None:
        return Scene.load(scene_file)  # ValueError "FILE: problem" on a bad file
    if name not in GENERATORS:
        raise ValueError(f"unknown scenario {name!r} (choose {', '.join(SCENARIOS)}, or --scene FILE)")
    return make_world(name, seed)
