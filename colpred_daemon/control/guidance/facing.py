"""Turn in place toward a goal far off the heading: the one rule of the guidance layer that also
runs with the layer off.

At rest with the goal more than about pi/2 off the heading, the NMPC's optimum is the zero
command: its velocity residual does not depend on the yaw at zero forward speed, and any forward
speed only raises the cost (docs/benchmarks.md, "the KKT point at rest"). A goal set behind a
vehicle at rest (``ctl goto``, a route's next leg after a 90-degree corner reached slightly
yawed) was then hovered at until the leg's time ran out.
"""
from __future__ import annotations

import math

import numpy as np

from ...geometry.frames import quat_to_euler
from .config import GuidanceConfig
from .planner import REACHED_M
from .selector import wrap


def turn_rate(cfg: GuidanceConfig, bearing: float) -> float:
    """The ENU yaw rate of a turn in place toward ``bearing`` (rad off the heading): the layer's
    turn rate, slowed near the end so that it does not overshoot."""
    return math.copysign(min(cfg.scan_yaw_rate, 2.0 * abs(bearing)), bearing)


def facing_turn(cfg: GuidanceConfig, p: np.ndarray, q: np.ndarray, v: np.ndarray,
                goal: np.ndarray) -> float | None:
    """The ENU yaw rate of a turn in place toward ``goal``, or None to let the NMPC fly: the goal
    is more than ``align_angle`` off the heading, the vehicle slower than ``align_speed``
    horizontally, and the goal farther than the layer's reach (whose bearing is noise)."""
    rel = np.asarray(goal, float)[:2] - np.asarray(p, float)[:2]
    if float(np.hypot(*rel)) <= REACHED_M or float(np.hypot(*np.asarray(v)[:2])) >= cfg.align_speed:
        return None
    _, _, yaw = quat_to_euler(q)
    bearing = wrap(math.atan2(rel[1], rel[0]) - yaw)
    if abs(bearing) <= cfg.align_angle:
        return None
    return turn_rate(cfg, bearing)
