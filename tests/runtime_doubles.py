"""TEST-ONLY doubles for the daemon's injectable parts (encoder, controller).

They are deliberately trivial so runtime/failsafe tests do not depend on the trained model or the
NMPC build; integration tests with the real encoder and controller live in test_daemon_real.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from colpred_daemon.geometry import quat_to_euler


class MeanEncoder:
    """z = [mean, min] of the normalized image."""

    backend = "test-double"

    def __init__(self) -> None:
        self.calls = 0

    def encode(self, depth: np.ndarray) -> np.ndarray:
        self.calls += 1
        if depth.dtype != np.float32 or not np.isfinite(depth).all():
            raise ValueError("bad depth")
        return np.array([depth.mean(), depth.min()], np.float32)


@dataclass
class Cmd:
    status: str = "ok"
    ok: bool = True
    forward: float = 0.0
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0
    solve_time_s: float = 0.0
    scores: tuple = ()


@dataclass
class GoalSeeker:
    """Flies toward the goal: forward at `speed`, yaw rate toward the bearing, altitude hold.
    ``fail`` makes every step fail, ``nan`` returns a non-finite command, ``overspeed`` multiplies
    the command (clamp tests)."""

    fail: bool = False
    nan: bool = False
    overspeed: float = 1.0
    images: list = field(default_factory=list)
    states: int = 0
    steps: int = 0
    goal: np.ndarray | None = None
    speed: float = 1.0
    avoidance: bool = True
    x: np.ndarray | None = None

    def set_image(self, z, camera_pose) -> None:
        self.images.append((np.array(z), camera_pose))

    def set_odometry(self, p, q, v) -> None:
        self.states += 1
        self.x = np.concatenate([np.array(p, float), np.array(q, float), [float(np.linalg.norm(v))]])

    def set_goal(self, p, speed) -> None:
        self.goal, self.speed = np.array(p, float), float(speed)

    def set_avoidance(self, on) -> None:
        self.avoidance = bool(on)

    def step(self) -> Cmd:
        self.steps += 1
        if self.fail:
            return Cmd(status="solver_failed", ok=False)
        if self.nan:
            return Cmd(forward=float("nan"))
        assert self.x is not None and self.goal is not None
        d = self.goal - self.x[:3]
        _, _, yaw = quat_to_euler(self.x[3:7])
        bearing = math.atan2(d[1], d[0])
        err = math.remainder(bearing - yaw, math.tau)
        k = self.overspeed
        # FRD yaw rate: positive turns right (clockwise from above) = negative FLU error.
        return Cmd(forward=k * self.speed * max(0.0, math.cos(err)), down=-k * 0.5 * d[2],
                   yaw_rate=-k * 1.5 * err)
