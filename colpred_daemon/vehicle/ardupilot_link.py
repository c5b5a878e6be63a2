"""ArduPilot Copter link (pymavlink): GUIDED to engage, LOITER to leave, BRAKE as the failsafe stop.

Why not MAVSDK here (its source, ``offboard_impl.cpp`` / ``system_impl.cpp`` / ``flight_mode.cpp``):
``Offboard.start()`` does map to Copter GUIDED, but ``stop()`` and ``Action.hold()`` can only ask
for LOITER (BRAKE has no MAVSDK flight mode and reads as UNKNOWN), and MAVSDK re-sends the last
setpoint at 20 Hz from its own thread, so ArduPilot's ``GUID_TIMEOUT`` never fires while the
process lives, even when our control loop has stopped. This link sends exactly the setpoints the
daemon sends: if the daemon stops, the vehicle stops after ``GUID_TIMEOUT``.

* connect: open the URL (config/url.py forms), wait for a HEARTBEAT with autopilot
  ARDUPILOTMEGA (3); ask for LOCAL_POSITION_NED and ATTITUDE_QUATERNION at ``telemetry_hz``
  (SET_MESSAGE_INTERVAL); send our own HEARTBEAT (onboard controller) at 1 Hz.
* status: armed and the Copter mode from each HEARTBEAT; connected while heartbeats arrive
  (``heartbeat_timeout_s``).
* poses: ATTITUDE_QUATERNION (ATTITUDE if the autopilot sends no quaternion) paired with the
  newest LOCAL_POSITION_NED; autopilot time mapped onto the daemon clock as in MavsdkLink, so
  delayed telemetry looks old.
* setpoints: SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED (velocity relative to the heading
  in ArduPilot), type mask 1479 = velocity + yaw rate, the same numbers as PX4's velocity-body.
* modes: DO_SET_MODE with the custom mode (GUIDED 4, LOITER 5, BRAKE 17), acknowledged or
  LinkError; arming with COMPONENT_ARM_DISARM (only when the daemon asks: vehicle.allow_arm).
"""
from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import os
import time
from typing import Any

import numpy as np

from ..config.url import ConnectionUrl, parse_url
from ..geometry import PoseSample, quat_from_euler
from ..timebase import Clock
from .base import LinkError, PoseCallback, VehicleStatus, VelocitySetpoint
from .mavsdk_link import ClockOffset, ned_frd_to_enu_flu

log = logging.getLogger("colpred.vehicle")

MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_INVALID = 3, 8
MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER = 6, 18
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED = 1, 128
MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_SET_MESSAGE_INTERVAL = 176, 400, 511
MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5
MAV_FRAME_BODY_NED = 8
VELOCITY_YAW_RATE_MASK = 0b0000_0101_1100_0111  # 1479: ignore position, accel, yaw
MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED = 31, 32
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
                25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
MODE_NUMBER = {name: n for n, name in COPTER_MODES.items()}
ENGAGE_MODE, LEAVE_MODE, STOP_MODE = "GUIDED", "LOITER", "BRAKE"
_T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def pymavlink_device(url: ConnectionUrl) -> tuple[str, int]:
    """Our URL -> (pymavlink device string, baud)."""
    if url.scheme == "serial":
        return url.device, url.baud
    kind = {"udpin": "udpin", "udpout": "udpout", "tcpin": "tcpin", "tcpout": "tcp"}[url.scheme]
    return f"{kind}:{url.host}:{url.port}", 115200


def open_mavlink(url: ConnectionUrl, source_system: int = 1,
                 source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER) -> Any:
    """A pymavlink connection (MAVLink 2, common dialect) on ``url``; OSError if it cannot open."""
    os.environ.setdefault("MAVLINK20", "1")  # before pymavlink loads its dialect
    from pymavlink import mavutil

    device, baud = pymavlink_device(url)
    return mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                      source_component=source_component, dialect="common",
                                      autoreconnect=False, retries=1)


def is_autopilot_heartbeat(m: Any) -> bool:
    return (m.get_type() == "HEARTBEAT" and m.autopilot != MAV_AUTOPILOT_INVALID and
            m.type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER))


class ArduPilotLink:
    sends_to_vehicle = True

    def __init__(self, url: str, connect_timeout_s: float = 10.0, telemetry_hz: float = 50.0,
                 system_id: int = 0, heartbeat_timeout_s: float = 3.0,
                 command_timeout_s: float = 1.5) -> None:
        try:
            self.url = parse_url(url)
        except ValueError as e:
            raise LinkError(f"connection url {e}") from None
        self.url_text = url
        self.system_id = system_id  # 0: the first autopilot heard; else only this system
        self._others: set[int] = set()
        self.connect_timeout_s = connect_timeout_s
        self.telemetry_hz = telemetry_hz
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.command_timeout_s = command_timeout_s
        self._conn: Any = None
        self._clock: Clock | None = None
        self._on_pose: PoseCallback | None = None
        self._target = (1, 1)
        self._t0 = time.monotonic()
        self._status = VehicleStatus(offboard_mode=ENGAGE_MODE)
        self._last_heartbeat = -math.inf
        self._position: Any = None
        self._quaternion_seen = False
        self._offset = ClockOffset()
        self._acks: dict[int, int] = {}
        self._next_own_heartbeat = 0.0

    # -- connection -----------------------------------------------------------------------------
    async def connect(self, clock: Clock) -> None:
        self._clock = clock
        loop = asyncio.get_running_loop()
        try:  # a TCP connect or a serial open may block: off the loop
            self._conn = await loop.run_in_executor(None, open_mavlink, self.url)
        except Exception as e:  # OSError, serial.SerialException, socket errors
            raise LinkError(f"cannot open connection {self.url_text!r} ({e})") from None
        t_end = time.monotonic() + self.connect_timeout_s
        while self._last_heartbeat == -math.inf:
            if time.monotonic() > t_end:
                others = (f" (other autopilots seen: {sorted(self._others)})"
                          if self._others else "")
                who = f"system id {self.system_id} " if self.system_id else ""
                raise LinkError(f"no autopilot {who}answered on {self.url_text} within "
                                f"{self.connect_timeout_s:g} s{others}")
            self._pump()
            await asyncio.sleep(0.01)
        for msg_id in (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE_QUATERNION):
            try:
                await self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / self.telemetry_hz)
            except LinkError as e:  # the autopilot's default rates may still do
                log.info("telemetry rate request refused: %s", e)

    def status(self) -> VehicleStatus:
        s = self._status
        connected = time.monotonic() - self._last_heartbeat <= self.heartbeat_timeout_s
        if connected != s.connected:
            self._status = s = dataclasses.replace(s, connected=connected)
        return s

    async def run(self, clock: Clock, on_pose: PoseCallback | None) -> None:
        self._clock, self._on_pose = clock, on_pose
        while True:
            self._pump()
            await asyncio.sleep(0.002)

    async def close(self) -> None:
        if self._conn is not None:
            conn, self._conn = self._conn, None
            try:
                conn.close()
            except OSError:
                pass

    # -- receiving ------------------------------------------------------------------------------
    def _now(self) -> float:
        return self._clock.now() if self._clock is not None else time.monotonic()

    def _pump(self) -> None:
        """Handle everything received so far; send our heartbeat when due (never blocks)."""
        conn = self._conn
        if conn is None:
            return
        if time.monotonic() >= self._next_own_heartbeat:
            self._next_own_heartbeat = time.monotonic() + 1.0
            try:
                conn.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 4)
            except OSError:
                pass  # udpin before the autopilot's first packet: nobody to send to yet
        for _ in range(1000):  # bounded: the loop must get control back
            try:
                m = conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if m is None:
                return
            self._handle(m)

    def _handle(self, m: Any) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            if is_autopilot_heartbeat(m):
                self._heartbeat(m)
        elif kind == "COMMAND_ACK":
            if m.result != MAV_RESULT_IN_PROGRESS:
                self._acks[int(m.command)] = int(m.result)
        elif kind == "LOCAL_POSITION_NED":
            self._position = m
        elif kind == "ATTITUDE_QUATERNION":
            self._quaternion_seen = True
            self._pose(m.time_boot_ms, np.array([m.q1, m.q2, m.q3, m.q4], float))
        elif kind == "ATTITUDE" and not self._quaternion_seen:
            self._pose(m.time_boot_ms, quat_from_euler(m.roll, m.pitch, m.yaw))  # NED/FRD ZYX

    def _heartbeat(self, m: Any) -> None:
        if self.system_id and m.get_srcSystem() != self.system_id:
            self._others.add(m.get_srcSystem())  # a stranger: never followed nor addressed
            return
        if self._last_heartbeat == -math.inf:
            if m.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
                raise LinkError(f"the autopilot on {self.url_text} is not ArduPilot "
                                f"(HEARTBEAT.autopilot {m.autopilot}); set vehicle.autopilot: "
                                "px4 or auto")
            self._target = (m.get_srcSystem(), m.get_srcComponent())
            self._conn.mav.srcSystem = m.get_srcSystem()  # a companion shares the vehicle's id
        elif (m.get_srcSystem(), m.get_srcComponent()) != self._target:
            return
        self._last_heartbeat = time.monotonic()
        now = self._now()
        custom = bool(m.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        mode = COPTER_MODES.get(int(m.custom_mode), f"MODE_{m.custom_mode}") if custom else "UNKNOWN"
        self._status = VehicleStatus(True, bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), mode,
                                     now, now, armed_stamp=now, offboard_mode=ENGAGE_MODE)

    def _pose(self, time_boot_ms: int, q_ned_frd: np.ndarray) -> None:
        pv = self._position
        if pv is None or self._on_pose is None:
            return
        arrival = self._now()
        stamp = self._offset.map(time_boot_ms * 1e-3, arrival) if time_boot_ms else arrival
        p = _T_ENU_NED @ np.array([pv.x, pv.y, pv.z], float)
        v = _T_ENU_NED @ np.array([pv.vx, pv.vy, pv.vz], float)
        n = float(np.linalg.norm(q_ned_frd))
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(n) and
                abs(n - 1.0) < 1e-2):
            return  # rejected telemetry never becomes a pose
        self._on_pose(PoseSample(stamp, p, ned_frd_to_enu_flu(q_ned_frd / n), v))

    # -- sending --------------------------------------------------------------------------------
    def _ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    async def send_velocity(self, sp: VelocitySetpoint) -> None:
        if self._conn is None:
            raise LinkError("link closed")
        self._conn.mav.set_position_target_local_ned_send(
            self._ms(), *self._target, MAV_FRAME_BODY_NED, VELOCITY_YAW_RATE_MASK, 0.0, 0.0, 0.0,
            float(sp.forward), float(sp.right), float(sp.down), 0.0, 0.0, 0.0, 0.0,
            float(sp.yaw_rate))

    async def _command(self, command: int, *params: float) -> None:
        """COMMAND_LONG, re-sent every 0.5 s until acknowledged; LinkError if refused / silent."""
        if self._conn is None:
            raise LinkError("link closed")
        p = (list(params) + [0.0] * 7)[:7]
        self._acks.pop(command, None)
        t_end = time.monotonic() + self.command_timeout_s
        attempt = 0
        while time.monotonic() < t_end:
            self._conn.mav.command_long_send(*self._target, command, attempt, *p)
            attempt += 1
            t_retry = time.monotonic() + 0.5
            while time.monotonic() < min(t_retry, t_end):
                self._pump()
                if command in self._acks:
                    result = self._acks.pop(command)
                    if result != MAV_RESULT_ACCEPTED:
                        raise LinkError(f"command {command} refused (MAV_RESULT {result})")
                    return
                await asyncio.sleep(0.005)
        raise LinkError(f"command {command} not acknowledged within {self.command_timeout_s:g} s")

    async def _set_mode(self, mode: str) -> None:
        try:
            await self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                MODE_NUMBER[mode])
        except LinkError as e:
            raise LinkError(f"{mode} refused ({e})") from None
        now = self._now()
        # acknowledged: the mode is in force now (heartbeats sent before it arrived earlier)
        self._status = dataclasses.replace(self._status, flight_mode=mode, stamp=now,
                                           mode_stamp=now)

    async def release(self) -> None:
        """Nothing to end: this link re-sends nothing, the stream stops with the daemon's last
        send (GUID_TIMEOUT then stops the vehicle if it is still in GUIDED)."""

    async def start_offboard(self) -> None:
        await self._set_mode(ENGAGE_MODE)

    async def stop_offboard(self) -> None:
        await self._set_mode(LEAVE_MODE)

    async def hold(self) -> None:
        await self._set_mode(STOP_MODE)

    async def arm(self) -> None:
        try:
            await self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        except LinkError as e:
            raise LinkError(f"arming refused ({e})") from None

