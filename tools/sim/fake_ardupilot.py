"""A SITL-free fake ArduPilot Copter on MAVLink/UDP, sharing fake_px4's transport and physics.

What differs from the PX4 fake, as ArduCopter does it (ArduPilot wiki "Copter commands in Guided
mode", ArduCopter Parameters.cpp; see also docs/architecture.md):

* HEARTBEAT with autopilot = ARDUPILOTMEGA (3) and the Copter custom mode number (GUIDED 4,
  LOITER 5, BRAKE 17, ...);
* DO_SET_MODE takes the custom mode in param2; GUIDED needs no setpoint stream before it;
* SET_POSITION_TARGET_LOCAL_NED counts only in GUIDED, and moves the vehicle only while armed;
  with no new setpoint for ``guid_timeout`` s (GUID_TIMEOUT, default 3 s) the vehicle stops and
  stays in GUIDED (no mode change, unlike PX4's COM_OF_LOSS_T);
* LOCAL_POSITION_NED and ATTITUDE_QUATERNION are sent only once asked for with
  SET_MESSAGE_INTERVAL (a companion port's stream rates are the companion's to set); ATTITUDE
  always, at the heartbeat rate.

:class:`FakeArduCopterCore` is the rules on explicit time (lockstep: ``CoreLink`` works on it
unchanged); :class:`FakeArduCopter` is it on UDP in a thread.
"""
from __future__ import annotations

from typing import Any

from colpred_daemon.geometry import quat_to_euler

from .fake_px4 import (MAV_CMD_SET_MESSAGE_INTERVAL, FakePX4, FakePX4Core, Setpoint,
                       VehicleModel, q_enu_flu_to_ned_frd)

# ArduCopter flight modes (custom_mode numbers)
COPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                "RTL": 6, "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14,
                "AUTOTUNE": 15, "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "SMART_RTL": 21}
MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED = 31, 32
GUID_TIMEOUT_DEFAULT = 3.0


class FakeArduCopterCore(FakePX4Core):
    """ArduCopter's mode, arming and GUIDED rules on explicit time (no I/O)."""

    AUTOPILOT = "ArduPilot"
    MAV_AUTOPILOT = 3
    MODES = COPTER_MODES
    OFFBOARD_MODE, HOLD_MODE, BRAKE_MODE, PILOT_MODE = "GUIDED", "LOITER", "BRAKE", "ALT_HOLD"

    def __init__(self, model: VehicleModel | None = None, armed: bool = True,
                 mode: str = "LOITER", guid_timeout: float = GUID_TIMEOUT_DEFAULT,
                 t0: float = 0.0) -> None:
        super().__init__(model, armed=armed, mode=mode, t0=t0)
        self.guid_timeout = guid_timeout
        self.guided_stops = 0  # times GUID_TIMEOUT stopped the vehicle
        self._stopped_by_timeout = False

    def _mode_of_command(self, p: tuple[float, ...]) -> str | None:
        number = int(round(p[1]))
        return next((name for name, n in COPTER_MODES.items() if n == number), None)

    def mode_command_params(self, mode: str) -> tuple[float, ...]:
        return (1.0, float(COPTER_MODES[mode]), 0.0, 0.0, 0.0, 0.0, 0.0)

    def _offboard_allowed(self, t: float) -> bool:
        return True  # GUIDED needs a position estimate (the fake always has one), no stream

    def _setpoint_in_force(self, t: float) -> Setpoint | None:
        if self.mode != "GUIDED" or not self.armed or self.last_setpoint_t is None:
            return None
        if t - self.last_setpoint_t > self.guid_timeout:
            if not self._stopped_by_timeout:
                self._stopped_by_timeout = True
                self.guided_stops += 1
                self.mode_log.append((t, self.mode, "guid_timeout_stop"))
            return None
        self._stopped_by_timeout = False
        return self.last_setpoint

    def handle_setpoint(self, t: float, sp: Setpoint) -> None:
        with self.lock:
            if self.mode != "GUIDED":  # received (and logged), but ArduPilot ignores it
                self.setpoints_received += 1
                self.setpoint_log.append((t, sp))
                return
        super().handle_setpoint(t, sp)

    @property
    def custom_mode(self) -> int:
        return COPTER_MODES[self.mode]


class FakeArduCopter(FakePX4):
    """:class:`FakeArduCopterCore` on UDP (same transport, faults and inspection as FakePX4)."""

    def __init__(self, port: int, host: str = "127.0.0.1", model: VehicleModel | None = None,
                 armed: bool = True, mode: str = "LOITER", telemetry_hz: float = 50.0,
                 heartbeat_hz: float = 1.0, guid_timeout: float = GUID_TIMEOUT_DEFAULT,
                 sysid: int = 1, odometry: Any = None) -> None:
        self._guid_timeout = guid_timeout
        super().__init__(port, host, model, armed, mode, telemetry_hz, heartbeat_hz, 0.0,
                         sysid=sysid, odometry=odometry)
        self.streams: set[int] = set()  # message ids asked for with SET_MESSAGE_INTERVAL

    def _make_core(self, model: VehicleModel | None, armed: bool, mode: str,
                   loss_timeout: float) -> FakePX4Core:
        return FakeArduCopterCore(model, armed=armed, mode=mode, guid_timeout=self._guid_timeout)

    def _command(self, t: float, m: Any) -> None:
        if m.command == MAV_CMD_SET_MESSAGE_INTERVAL and m.param2 != 0:
            (self.streams.discard if m.param2 < 0 else self.streams.add)(int(m.param1))
        super()._command(t, m)

    def _heartbeat(self, t: float) -> None:
        super()._heartbeat(t)
        st = self.core.state
        roll, pitch, yaw = quat_to_euler(q_enu_flu_to_ned_frd(st.q))
        self._send(self._mav.attitude_encode(int(t * 1000), roll, pitch, yaw, 0.0, 0.0,
                                             -float(getattr(st, "yaw_rate", 0.0))))

    def _telemetry(self, t: float, st: Any) -> None:
        if {MSG_LOCAL_POSITION_NED, MSG_ATTITUDE_QUATERNION} <= self.streams:
            super()._telemetry(t, st)


__all__ = ["COPTER_MODES", "FakeArduCopter", "FakeArduCopterCore", "GUID_TIMEOUT_DEFAULT"]
