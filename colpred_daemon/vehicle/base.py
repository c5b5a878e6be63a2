"""The vehicle seam: what the daemon needs from an autopilot link.

Setpoints are PX4 velocity-body + yaw rate: forward/right/down (m/s) in the heading frame (PX4's
MAV_FRAME_BODY_NED: body axes rotated by yaw only) and yaw rate (rad/s, FRD sense: positive turns
right). That is the NMPC's ``ControlCommand`` convention, so commands pass through unchanged;
:func:`setpoint_from_flu` converts from the project's FLU convention where needed.

Implementations: :class:`~colpred_daemon.vehicle.mavsdk_link.MavsdkLink` (production PX4, MAVSDK 4
offboard), :class:`~colpred_daemon.vehicle.ardupilot_link.ArduPilotLink` (ArduPilot Copter GUIDED,
pymavlink), picked by :func:`~colpred_daemon.vehicle.autopilot.make_link`; :class:`NullLink` (``--dry-run``: sends nothing, reports an engaged vehicle) and, for
simulation, ``tools.sim.fake_px4.CoreLink`` (in-process PX4 rules on the daemon's clock).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..geometry import PoseSample, flu_to_frd
from ..timebase import Clock


class LinkError(RuntimeError):
    """The autopilot link failed (no answer, command denied): one-line message."""


@dataclass(frozen=True)
class VelocitySetpoint:
    forward: float = 0.0
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.forward == 0.0 and self.right == 0.0 and self.down == 0.0 and \
            self.yaw_rate == 0.0

    def is_finite(self) -> bool:
        return all(math.isfinite(x) for x in (self.forward, self.right, self.down, self.yaw_rate))


ZERO = VelocitySetpoint()


def setpoint_from_flu(v_flu: np.ndarray, yaw_rate_flu: float) -> VelocitySetpoint:
    """Heading-frame FLU velocity and yaw rate about up -> PX4 FRD setpoint."""
    f, r, d = flu_to_frd(v_flu)
    return VelocitySetpoint(float(f), float(r), float(d), -float(yaw_rate_flu))


@dataclass(frozen=True)
class VehicleStatus:
    connected: bool = False
    armed: bool = False
    flight_mode: str = "UNKNOWN"  # the autopilot's mode name: OFFBOARD, HOLD, POSCTL / GUIDED, ...
    stamp: float = 0.0  # last update of any field (daemon clock)
    mode_stamp: float = 0.0  # when flight_mode was last reported
    armed_stamp: float | None = None  # when armed was last reported (None: not yet known)
    offboard_mode: str = "OFFBOARD"  # the mode in which our setpoints fly it (ArduPilot: GUIDED)

    @property
    def in_offboard(self) -> bool:
        return self.flight_mode == self.offboard_mode


PoseCallback = Callable[[PoseSample], None]


@runtime_checkable
class VehicleLink(Protocol):
    """Async autopilot link. ``run`` is a long-lived task (telemetry); the rest are requests."""

    sends_to_vehicle: bool

    async def connect(self, clock: Clock) -> None:
        """Open the link and wait for the autopilot; LinkError on timeout / bad URL."""

    async def run(self, clock: Clock, on_pose: PoseCallback | None) -> None:
        """Receive telemetry until cancelled: update :meth:`status`, call ``on_pose``."""

    def status(self) -> VehicleStatus: ...

    async def send_velocity(self, sp: VelocitySetpoint) -> None:
        """Send one setpoint now (a library may keep re-sending it until :meth:`release`)."""

    async def release(self) -> None:
        """End our setpoint stream at once, requesting no mode: after it nothing more reaches
        the autopilot until the next :meth:`send_velocity` (then the pilot, or the autopilot's
        own offboard-loss failsafe, decides what the vehicle does)."""

    async def start_offboard(self) -> None:
        """Switch to offboard (PX4 OFFBOARD: setpoints must already stream; ArduPilot GUIDED);
        LinkError if refused."""

    async def stop_offboard(self) -> None:
        """End the stream and leave offboard into position hold (PX4 Hold, ArduPilot LOITER)."""

    async def hold(self) -> None:
        """Failsafe stop: PX4 Hold, ArduPilot BRAKE (stops at once, then holds)."""

    async def arm(self) -> None: ...

    async def close(self) -> None: ...


class NullLink:
    """Dry-run link: no vehicle, nothing sent. Reports an armed vehicle in OFFBOARD so the whole
    pipeline (gates included) runs as in flight; counts what would have been sent."""

    sends_to_vehicle = False

    def __init__(self) -> None:
        self.sent = 0
        self.last: VelocitySetpoint | None = None
        self._status = VehicleStatus(True, True, "HOLD", 0.0)
        self.requests: list[str] = []

    async def connect(self, clock: Clock) -> None:
        t = clock.now()
        self._status = VehicleStatus(True, True, "HOLD", t, t, t)

    async def run(self, clock: Clock, on_pose: PoseCallback | None) -> None:
        return None

    def status(self) -> VehicleStatus:
        return self._status

    async def send_velocity(self, sp: VelocitySetpoint) -> None:
        self.sent += 1
        self.last = sp

    async def release(self) -> None:
        self.requests.append("release")

    def _mode(self, mode: str) -> None:
        s = self._status
        self._status = VehicleStatus(True, True, mode, s.stamp, s.mode_stamp, s.armed_stamp)

    async def start_offboard(self) -> None:
        self.requests.append("start_offboard")
        self._mode("OFFBOARD")

    async def stop_offboard(self) -> None:
        self.requests.append("stop_offboard")
        self._mode("HOLD")

    async def hold(self) -> None:
        self.requests.append("hold")
        self._mode("HOLD")

    async def arm(self) -> None:
        self.requests.append("arm")

    async def close(self) -> None:
        return None
