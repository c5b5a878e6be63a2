"""Closed-loop scenarios: the benchmark worlds of :mod:`tools.worlds.scenarios`, re-exported.

The worlds (corridor, wall, forest, clutter; the detour worlds behind_wall, window, dead_end), their seed handling and the task / solvability
checks live in ``tools.worlds.scenarios``; this module only keeps the simulator's import path.
A scene file (``--scene FILE``, :class:`tools.worlds.scene.Scene` YAML with start and goal) is
loaded by :func:`build_scene`.
"""
from __future__ import annotations

from tools.worlds.scenarios import (  # noqa: F401  (re-exports)
    DETOUR_SCENARIOS, FLIGHT_Z, GENERATORS, GRID_STEP, LMF_RADIUS, MAX_DRAWS, PATH_MARGIN, SCENARIOS,
    BehindWallParams, ClutterRoomParams, CorridorParams, DeadEndParams, ForestParams, WallParams,
    WindowParams, behind_wall, build_scene, check_scene_task, clutter, corridor, dead_end, forest,
    make_world, solvable, wall, window,
)

__all__ = [
    "DETOUR_SCENARIOS", "BehindWallParams", "DeadEndParams", "WindowParams", "behind_wall", "dead_end",
    "window", "FLIGHT_Z", "GENERATORS", "GRID_STEP", "LMF_RADIUS", "MAX_DRAWS", "PATH_MARGIN", "SCENARIOS",
    "ClutterRoomParams", "CorridorParams", "ForestParams", "WallParams", "build_scene",
    "check_scene_task", "clutter", "corridor", "forest", "make_world", "solvable", "wall",
]
