"""Setpoint safety: freshness gate, solver-failure handling and clamps (pure logic, unit-tested).

Reaction times (control loop period T = 10 ms at 100 Hz; documented in docs/architecture.md):

* no pose / depth / latent yet, or one older than its ``*_max_age_s`` -> zero velocity on the
  first tick after the age is exceeded (<= max_age + T), motion again on the first tick where all
  are fresh;
* solver failure or a non-finite command -> zero velocity on the same tick (<= T);
  ``solver_failures_to_hold`` (K) consecutive failures -> Hold requested and offboard left
  (<= K T + the autopilot's ack);
* every motion setpoint is clamped to the configured limits (same tick).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..config.mission import FailsafeConfig, LimitsConfig
from ..vehicle.base import ZERO, VelocitySetpoint


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def clamp(sp: VelocitySetpoint, lim: LimitsConfig) -> VelocitySetpoint:
    return VelocitySetpoint(
        _clip(sp.forward, -lim.backward_max, lim.forward_max),
        _clip(sp.right, -lim.lateral_max, lim.lateral_max),
        _clip(sp.down, -lim.vertical_max, lim.vertical_max),
        _clip(sp.yaw_rate, -lim.yaw_rate_max, lim.yaw_rate_max),
    )


def stale_reason(now: float, pose_stamp: float | None, depth_stamp: float | None,
                 latent_stamp: float | None, cfg: FailsafeConfig) -> str | None:
    """First input that is missing or too old, or None if all are fresh."""
    for name, stamp, max_age in (("pose", pose_stamp, cfg.pose_max_age_s),
                                 ("depth", depth_stamp, cfg.depth_max_age_s),
                                 ("latent", latent_stamp, cfg.latent_max_age_s)):
        if stamp is None:
            return f"no_{name}"
        if now - stamp > max_age:
            return f"stale_{name}"
    return None


@dataclass
class Verdict:
    setpoint: VelocitySetpoint
    motion: bool
    reason: str  # "ok" or why the setpoint is zero
    hold: bool = False  # K consecutive failures reached: request Hold


class SolverGate:
    """Turns a controller command into a safe setpoint and counts consecutive failures."""

    def __init__(self, failsafe: FailsafeConfig, limits: LimitsConfig) -> None:
        self.cfg = failsafe
        self.limits = limits
        self.consecutive_failures = 0
        self.total_failures = 0

    def reset(self) -> None:
        self.consecutive_failures = 0

    def check(self, cmd: Any) -> Verdict:
        vals = tuple(getattr(cmd, k, float("nan")) for k in ("forward", "right", "down",
                                                               "yaw_rate"))
        ok = bool(getattr(cmd, "ok", False))
        finite = all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)
        if ok and finite:
            self.consecutive_failures = 0
            sp = clamp(VelocitySetpoint(*map(float, vals)), self.limits)
            return Verdict(sp, not sp.is_zero, "ok")
        self.consecutive_failures += 1
        self.total_failures += 1
        reason = str(getattr(cmd, "status", "solver_failed")) if finite else "non_finite_command"
        if reason == "ok":
            reason = "non_finite_command"
        hold = self.consecutive_failures >= self.cfg.solver_failures_to_hold
        return Verdict(ZERO, False, reason, hold)
