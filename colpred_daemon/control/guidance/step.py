"""One guided control step, shared by the daemon's control task and the simulator's brains."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..controller import ControlCommand
from .config import GuidanceConfig
from .facing import facing_turn
from .layer import Guidance, Reference


def guided_step(guidance: Guidance | None, ctrl: Any, t: float, p: np.ndarray, q: np.ndarray,
                v: np.ndarray, goal: np.ndarray, speed: float,
                facing: GuidanceConfig | None = None) -> tuple[Any, Reference | None]:
    """The reference for this tick, then the NMPC toward it, or a turn in place.

    The controller's state must already be set (``set_odometry``). A turn in place is zero
    translation plus the reference's yaw rate, as a ``ControlCommand`` in the setpoint's FRD
    convention (yaw rate about "down": the ENU rate's sign flips). Without the layer, ``facing``
    (its ``face_goal`` on) still turns in place toward a goal far off the heading at rest
    (control/guidance/facing.py)."""
    if guidance is None:
        if facing is not None and facing.face_goal:
            rate = facing_turn(facing, p, q, v, goal)
            if rate is not None:
                return ControlCommand(status="turn_to_goal", ok=True, yaw_rate=-rate), None
        return ctrl.step(), None
    ref = guidance.update(t, p, q, v, goal, speed)
    if ref.yaw_rate is not None:
        return ControlCommand(status=f"guidance_{ref.mode}", ok=True,
                              yaw_rate=-float(ref.yaw_rate)), ref
    ctrl.set_goal(ref.goal, ref.speed)
    return ctrl.step(), ref
