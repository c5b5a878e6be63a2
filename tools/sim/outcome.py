"""Episode truth from exact scene geometry: collision, goal reached, and the per-episode metrics.

A collision is the drone's sphere (radius ``drone_radius``, LMF: 0.43 m diameter -> 0.215 m)
touching an obstacle: ``tools.worlds.clearance(scene, p) < drone_radius`` at the body centre,
or the sphere touching the ground plane z = 0. Positions are checked in batches (the episode
keeps running until the batch is checked, then is cut at the first colliding sample), which
keeps the clearance query vectorized.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tools.worlds.clearance import clearance
from tools.worlds.scenarios import LMF_RADIUS  # m, half the LMF's 0.43 m diameter (one source)

SUCCESS = "success"
COLLISION = "collision"
TIMEOUT = "timeout"
SOLVER_FAILURE = "solver_failure"
FAILSAFE_STOP = "failsafe_stop"
OUTCOMES = (SUCCESS, COLLISION, TIMEOUT, SOLVER_FAILURE, FAILSAFE_STOP)

GROUND_Z = 0.0


@dataclass(frozen=True)
class Verdict:
    outcome: str
    t: float
    index: int  # first sample index at which it was decided
    detail: str = ""


@dataclass
class OutcomeMonitor:
    """Judges a stream of true body positions against the scene and the goal."""

    scene: object
    goal: np.ndarray
    drone_radius: float = LMF_RADIUS
    goal_radius: float = 0.5
    batch: int = 10
    ground: bool = True
    _prims: object = field(init=False, repr=False)
    _pending_t: list[float] = field(init=False, default_factory=list, repr=False)
    _pending_p: list[np.ndarray] = field(init=False, default_factory=list, repr=False)
    _count: int = field(init=False, default=0, repr=False)
    min_clearance: float = field(init=False, default=math.inf)  # gap drone surface <-> obstacle

    def __post_init__(self) -> None:
        self._prims = self.scene.primitives() if hasattr(self.scene, "primitives") else self.scene
        self.goal = np.asarray(self.goal, dtype=float)

    def gap(self, pts: np.ndarray) -> np.ndarray:
        """Distance (N,) from the drone's surface to the nearest obstacle or the ground."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        d = clearance(self._prims, pts) if len(self._prims) else np.full(len(pts), np.inf)
        if self.ground:
            d = np.minimum(d, pts[:, 2] - GROUND_Z)
        return d - self.drone_radius

    def add(self, t: float, p: np.ndarray, force: bool = False) -> Verdict | None:
        """Add one sample; returns a verdict (collision or success) once one is decided."""
        self._pending_t.append(float(t))
        self._pending_p.append(np.asarray(p, dtype=float).copy())
        if len(self._pending_t) >= self.batch or force:
            return self.flush()
        return None

    def flush(self) -> Verdict | None:
        if not self._pending_t:
            return None
        ts, ps = self._pending_t, np.array(self._pending_p)
        self._pending_t, self._pending_p = [], []
        gaps = self.gap(ps)
        at_goal = np.linalg.norm(ps - self.goal, axis=1) <= self.goal_radius
        base = self._count
        self._count += len(ts)
        for i in range(len(ts)):
            self.min_clearance = min(self.min_clearance, float(gaps[i]))
            if gaps[i] < 0.0:
                return Verdict(COLLISION, ts[i], base + i, f"gap {gaps[i]:.3f} m at {ps[i].round(2).tolist()}")
            if at_goal[i]:
                return Verdict(SUCCESS, ts[i], base + i)
        return None


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion k/n (0..1)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))
