"""One guided control step, shared by the daemon's control task and the simulator's brains."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..controller import ControlCommand
from .layer import Guidance, Reference


def guided_step(guidance: Guidance | None, ctrl: Any, t: float, p: np.ndarray, q: np.ndarray,
                v: np.ndarray, goal: np.ndarray, speed: float) -> tuple[Any, Reference | None]:
    """The reference for this tick, then the NMPC toward it, or a turn in place.

    The controller's state must already be set (``set_odometry``). A turn in place is zero
    translation plus the reference's yaw rate, as a ``ControlCommand`` in the setpoint's FRD
    convention (yaw rate about "down": the ENU rate's sign flips)."""
    if guidance is None:
        return ctrl.step(), None
    ref = guidance.update(t, p, q, v, goal, speed)
    if ref.yaw_rate is not None:
        return ControlCommand(status=f"guidance_{ref.mode}", ok=True,
                              yaw_rate=-float(ref.yaw_rate)), ref
    ctrl.set_goal(ref.goal, ref.speed)
    return ctrl.step(), ref
