"""Where to go when the straight line is blocked: the best open heading inside the view."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import GuidanceConfig
from .field import CollisionField, camera_yaw, ray_free_depths
from .memory import Memory


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Choice:
    yaw: float  # world heading of the chosen ray (rad, ENU)
    free_m: float  # its free depth (= look_ahead_m: chosen rays are open all along)
    cost: float  # heuristic path length via its end point (m, plus memory penalties)


@dataclass(frozen=True)
class Survey:
    """What one image says: the straight line's state and the open headings."""

    goal_in_view: bool
    goal_line_free: bool
    yaws: np.ndarray
    free_m: np.ndarray
    best: Choice | None  # cheapest ray open up to look_ahead_m, or None


@dataclass(frozen=True)
class SurveyRays:
    """The field's answer along the survey's rays from ``origin``: what :func:`score` needs."""

    origin: np.ndarray  # camera position (W) the rays start at
    cam_yaw: float  # the image's optical axis (rad, ENU)
    yaws: np.ndarray  # (H,) candidate headings, world
    free_m: np.ndarray  # (H,) their free depths
    goal_yaw: float
    goal_free_m: float  # free depth along the goal's own bearing


def survey_rays(field: CollisionField, cfg: GuidanceConfig, origin: np.ndarray,
                goal: np.ndarray) -> SurveyRays | None:
    """Query the field over candidate headings (and the goal's own bearing) from ``origin`` (the
    camera position, W); None without an image. One field query (the costly part of a survey:
    it may run off the control tick on a frozen field)."""
    view = field.view()
    if view is None:
        return None
    half = cfg.fov_fraction * field.half_fov
    cam_yaw = camera_yaw(view)
    yaws = cam_yaw + np.linspace(-half, half, cfg.headings)
    to_goal = goal[:2] - origin[:2]
    goal_yaw = math.atan2(to_goal[1], to_goal[0])
    free, _ = ray_free_depths(field, origin, np.append(yaws, goal_yaw), cfg.ray_start_m,
                              cfg.ray_step_m, cfg.look_ahead_m)
    return SurveyRays(np.asarray(origin, float).copy(), cam_yaw, yaws, free[:-1], goal_yaw,
                      float(free[-1]))


def survey(field: CollisionField, cfg: GuidanceConfig, origin: np.ndarray, goal: np.ndarray,
           memory: Memory, t: float, goal_weight: float = 1.0,
           previous_yaw: float | None = None) -> Survey | None:
    """:func:`survey_rays` then :func:`score`; None without an image."""
    rays = survey_rays(field, cfg, origin, goal)
    if rays is None:
        return None
    return score(rays, cfg, goal, memory, t, field.half_fov, goal_weight, previous_yaw)


def score(rays: SurveyRays, cfg: GuidanceConfig, goal: np.ndarray, memory: Memory, t: float,
          half_fov: float, goal_weight: float = 1.0, previous_yaw: float | None = None) -> Survey:
    """What the survey's rays say (cheap: no field query; the memory is read and marked).

    Only rays free up to the sensing range are candidates: a shorter one may be a pocket that
    shows its end only once the vehicle is in it. Their cost is the tangent-bug heuristic
    ``|x - O| + goal_weight |O - goal|`` of their end point O (a detour around a wall costs its
    length, so the vehicle heads for the wall's near end, not for the point closest to the goal
    in front of it), plus the memory's penalties: seconds spent in O's cell, the heading found
    blocked from here, and the turn away from the previous choice (hysteresis)."""
    origin, yaws, goal_yaw = rays.origin, rays.yaws, rays.goal_yaw
    half = cfg.fov_fraction * half_fov
    dist = float(np.hypot(*(goal[:2] - origin[:2])))
    goal_in_view = abs(wrap(goal_yaw - rays.cam_yaw)) <= half
    free = np.append(rays.free_m, rays.goal_free_m)
    goal_line_free = bool(goal_in_view and free[-1] >= min(dist, cfg.look_ahead_m) - 1e-9)
    if goal_in_view and not goal_line_free:
        memory.mark_blocked(origin, goal_yaw, t, 1.0)
    best: Choice | None = None
    open_ = free[:-1] >= cfg.look_ahead_m - 1e-9
    # a ray whose neighbour is not open grazes a corner, which leaves the vehicle beside it with
    # no ray free: it costs graze_m more (the view's edge rays keep their one seen neighbour)
    grazing = ~(np.r_[True, open_[:-1]] & np.r_[open_[1:], True])
    for yaw, f, ok, graze in zip(yaws, free[:-1], open_, grazing):
        if f < cfg.min_free_m:
            memory.mark_blocked(origin, float(yaw), t, 0.5)
        if not ok:
            continue
        end = origin + np.array([math.cos(yaw), math.sin(yaw), 0.0]) * f
        cost = (f + goal_weight * float(np.hypot(*(goal[:2] - end[:2]))) + cfg.graze_m * graze
                + cfg.visit_weight * memory.visits(end, t)
                + cfg.blocked_weight * memory.blocked(origin, float(yaw), t))
        if previous_yaw is not None:
            cost += cfg.turn_weight * abs(wrap(float(yaw) - previous_yaw))
        if best is None or cost < best.cost:
            best = Choice(float(yaw), float(f), cost)
    return Survey(goal_in_view, goal_line_free, yaws, free[:-1], best)
