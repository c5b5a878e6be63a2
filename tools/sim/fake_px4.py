"""A SITL-free fake PX4 on MAVLink/UDP (pymavlink), for integration tests of the real daemon.

What it does, like PX4 as seen from a companion computer:

* sends HEARTBEAT (1 Hz, PX4 autopilot, quadrotor, PX4 custom mode encoding, armed flag),
  LOCAL_POSITION_NED + ATTITUDE_QUATERNION (50 Hz) and optionally ODOMETRY, EXTENDED_SYS_STATE and
  SYS_STATUS (1 Hz), AUTOPILOT_VERSION on request;
* answers COMMAND_LONG with COMMAND_ACK: ARM/DISARM, DO_SET_MODE (PX4 main/sub modes),
  REQUEST_MESSAGE, SET_MESSAGE_INTERVAL; unknown commands get UNSUPPORTED;
* enters OFFBOARD only if setpoints were streaming (received within the last
  ``offboard_signal_timeout`` s), otherwise DENIED; in OFFBOARD, losing the setpoint stream for
  ``offboard_loss_timeout`` s (PX4 COM_OF_LOSS_T) falls back to HOLD;
* integrates SET_POSITION_TARGET_LOCAL_NED velocity (MAV_FRAME_BODY_NED = heading frame, like
  PX4) + yaw-rate setpoints through a pluggable :class:`VehicleModel` while in OFFBOARD; in any
  other mode the vehicle holds (zero-velocity setpoint);
* injects faults: ``link_lost`` (nothing sent, nothing received), ``delay_s`` (outgoing messages
  delayed), ``pilot_set_mode(mode)`` (the RC switch);
* like PX4, acts only on setpoints addressed to its ``sysid`` and commands addressed to it or
  broadcast (target_system 0); others are counted in ``addressed_to_others``. A second FakePX4
  with another ``sysid`` on the same port is a stranger on the link.

Frames: MAVLink is NED/FRD; the vehicle model works in the project's W = ENU, B = FLU.

:class:`FakePX4Core` is the protocol logic on explicit time with no I/O, so the same mode rules
can back an in-process link for lockstep simulation; :class:`FakePX4` puts it on UDP in a thread.
"""
from __future__ import annotations

import math
import os
import random
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from colpred_daemon.geometry import quat_from_euler, quat_to_euler, quat_to_rot, rot_to_quat

# PX4 custom mode encoding: custom_mode = main << 16 | sub << 24.
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
            "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
# Our mode names -> (main, sub). HOLD is AUTO.LOITER in PX4.
MODES = {"MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "HOLD": (4, 3),
         "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6), "TAKEOFF": (4, 2), "OFFBOARD": (6, 0),
         "STABILIZED": (7, 0), "ACRO": (5, 0)}

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMP_REJECTED, MAV_RESULT_DENIED = 0, 1, 2
MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 3, 4
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED = 1, 8
MSG_AUTOPILOT_VERSION = 148

# ENU <-> NED and FLU <-> FRD as matrices (both self-inverse).
_T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_T_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def q_enu_flu_to_ned_frd(q: np.ndarray) -> np.ndarray:
    return rot_to_quat(_T_ENU_NED @ quat_to_rot(q) @ _T_FLU_FRD)


def mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, (m, s) in MODES.items():
        if m == main and (s == sub or (s == 0 and main != 4)):
            return name
    return f"UNKNOWN({main},{sub})"


@dataclass(frozen=True)
class Setpoint:
    """PX4 velocity-body (heading frame FRD, m/s) + yaw rate (rad/s, positive = turn right)."""

    forward: float = 0.0
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0


HOVER = Setpoint()


class VehicleModel(Protocol):
    """``step(dt, setpoint | None) -> state`` with ``state.p`` (ENU), ``state.q`` (W_q_B FLU),
    ``state.v`` (ENU). ``tools.sim.vehicle.Quadrotor`` is the dynamic one."""

    def step(self, dt: float, setpoint: Any | None = None) -> Any: ...

    def state(self) -> Any: ...


@dataclass
class KinematicState:
    t: float
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    yaw: float
    yaw_rate: float


class KinematicVehicle:
    """Velocity setpoints applied instantly (optionally through a first-order lag ``tau``),
    level attitude. Enough to check that the daemon moves the vehicle the right way."""

    def __init__(self, position: Any = (0.0, 0.0, 1.5), yaw: float = 0.0, tau: float = 0.0,
                 max_speed: float = 12.0) -> None:
        self.t = 0.0
        self.p = np.array(position, float)
        self.v = np.zeros(3)
        self.yaw = float(yaw)
        self.r = 0.0
        self.tau = tau
        self.max_speed = max_speed

    def step(self, dt: float, setpoint: Any | None = None) -> KinematicState:
        sp = setpoint if setpoint is not None else HOVER
        f, r, d, yr = (float(sp.forward), float(sp.right), float(sp.down), float(sp.yaw_rate))
        if not all(math.isfinite(x) for x in (f, r, d, yr)):
            f = r = d = yr = 0.0
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        fl, ll, ul = f, -r, -d  # heading frame FRD -> FLU
        v_sp = np.array([cy * fl - sy * ll, sy * fl + cy * ll, ul])
        n = float(np.linalg.norm(v_sp))
        if n > self.max_speed:
            v_sp *= self.max_speed / n
        k = 1.0 if self.tau <= 0 else 1.0 - math.exp(-dt / self.tau)
        v_new = self.v + k * (v_sp - self.v)
        # instant response: the new velocity holds over dt; lagged: trapezoid
        self.p = self.p + (v_new if self.tau <= 0 else 0.5 * (self.v + v_new)) * dt
        self.v = v_new
        self.r = -yr  # FRD yaw rate (about down) -> FLU (about up)
        self.yaw = math.remainder(self.yaw + self.r * dt, math.tau)
        self.t += dt
        return self.state()

    def state(self) -> KinematicState:
        return KinematicState(self.t, self.p.copy(), quat_from_euler(0.0, 0.0, self.yaw),
                              self.v.copy(), self.yaw, self.r)


@dataclass
class CommandRecord:
    t: float
    command: int
    params: tuple[float, ...]
    result: int


class FakePX4Core:
    """PX4 mode/arming/offboard rules and setpoint integration on explicit time (no I/O).

    The autopilot-specific rules are the class attributes and the ``_``-hooks below, so another
    autopilot's fake (``tools.sim.fake_ardupilot``) shares the rest and the transport."""

    AUTOPILOT = "PX4"
    MAV_AUTOPILOT = 12  # HEARTBEAT.autopilot
    MODES: dict[str, Any] = MODES
    OFFBOARD_MODE, HOLD_MODE, BRAKE_MODE, PILOT_MODE = "OFFBOARD", "HOLD", "HOLD", "POSCTL"

    def __init__(self, model: VehicleModel | None = None, armed: bool = True, mode: str = "POSCTL",
                 offboard_signal_timeout: float = 0.5, offboard_loss_timeout: float = 1.0,
                 t0: float = 0.0) -> None:
        if mode not in self.MODES:
            raise ValueError(f"unknown {self.AUTOPILOT} mode {mode!r}")
        self.model = model if model is not None else KinematicVehicle()
        self.armed = armed
        self.mode = mode
        self.offboard_signal_timeout = offboard_signal_timeout
        self.offboard_loss_timeout = offboard_loss_timeout
        self.t = t0
        self.t0 = t0
        self.last_setpoint: Setpoint | None = None
        self.last_setpoint_t: float | None = None
        self.setpoints_received = 0
        self.offboard_setpoints = 0  # received while in OFFBOARD (the ones that move it)
        self.setpoint_log: deque[tuple[float, Setpoint]] = deque(maxlen=20_000)  # (t, sp)
        self.commands: list[CommandRecord] = []
        self.mode_log: list[tuple[float, str, str]] = [(t0, mode, "initial")]
        self._state = self.model.state()
        self.lock = threading.RLock()

    # -- inputs -------------------------------------------------------------------------------
    def handle_setpoint(self, t: float, sp: Setpoint) -> None:
        with self.lock:
            self.last_setpoint, self.last_setpoint_t = sp, t
            self.setpoints_received += 1
            self.setpoint_log.append((t, sp))
            if self.mode == self.OFFBOARD_MODE:
                self.offboard_setpoints += 1

    def _set_mode(self, t: float, mode: str, why: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_log.append((t, mode, why))

    def pilot_set_mode(self, mode: str) -> None:
        """The pilot flips the mode switch (fault injection: leaving offboard)."""
        if mode not in self.MODES:
            raise ValueError(f"unknown {self.AUTOPILOT} mode {mode!r}")
        with self.lock:
            self._set_mode(self.t, mode, "pilot")

    def handle_command(self, t: float, command: int, params: tuple[float, ...]) -> int:
        with self.lock:
            result = self._command(t, command, params)
            self.commands.append(CommandRecord(t, command, tuple(params), result))
            return result

    def _command(self, t: float, command: int, p: tuple[float, ...]) -> int:
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = p[0] > 0.5
            return MAV_RESULT_ACCEPTED
        if command == MAV_CMD_DO_SET_MODE:
            name = self._mode_of_command(p)
            if name is None:
                return MAV_RESULT_UNSUPPORTED
            if name == self.OFFBOARD_MODE and not self._offboard_allowed(t):
                return MAV_RESULT_DENIED  # PX4: no offboard signal -> mode switch rejected
            self._set_mode(t, name, "command")
            return MAV_RESULT_ACCEPTED
        if command in (MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE,
                       MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    # -- autopilot rules (PX4 here) ---------------------------------------------------------------
    def _mode_of_command(self, p: tuple[float, ...]) -> str | None:
        """DO_SET_MODE params -> mode name (None: unknown)."""
        name = mode_name((int(round(p[1])) << 16) | (int(round(p[2])) << 24))
        return None if name.startswith("UNKNOWN") else name

    def mode_command_params(self, mode: str) -> tuple[float, ...]:
        """DO_SET_MODE params that request ``mode`` (what a ground station would send)."""
        main, sub = self.MODES[mode]
        return (1.0, float(main), float(sub), 0.0, 0.0, 0.0, 0.0)

    def _offboard_allowed(self, t: float) -> bool:
        return self.offboard_signal_ok(t)

    def _setpoint_in_force(self, t: float) -> Setpoint | None:
        """PX4: OFFBOARD flies the last setpoint; losing the stream for COM_OF_LOSS_T -> HOLD."""
        if self.mode == "OFFBOARD" and (self.last_setpoint_t is None or
                                        t - self.last_setpoint_t > self.offboard_loss_timeout):
            self._set_mode(t, "HOLD", "offboard_loss")
        return self.last_setpoint if self.mode == "OFFBOARD" else None

    def offboard_signal_ok(self, t: float) -> bool:
        return self.last_setpoint_t is not None and t - self.last_setpoint_t <= \
            self.offboard_signal_timeout

    # -- time -----------------------------------------------------------------------------------
    def step(self, t: float) -> Any:
        """Advance the vehicle to time ``t`` and apply PX4's offboard-loss failsafe."""
        with self.lock:
            dt = t - self.t
            if dt <= 0:
                return self._state
            self._state = self.model.step(dt, self._setpoint_in_force(t))
            self.t = t
            return self._state

    @property
    def state(self) -> Any:
        return self._state

    @property
    def custom_mode(self) -> int:
        main, sub = self.MODES[self.mode]
        return (main << 16) | (sub << 24)


class FakePX4:
    """:class:`FakePX4Core` on UDP, run in a background thread (real time).

    It talks to ``udpin://HOST:PORT`` on the daemon side: it sends from its own socket to
    ``(host, port)`` like PX4 SITL does to 14540, and answers on the same socket.
    """

    def __init__(self, port: int, host: str = "127.0.0.1", model: VehicleModel | None = None,
                 armed: bool = True, mode: str = "POSCTL", telemetry_hz: float = 50.0,
                 heartbeat_hz: float = 1.0, odometry_hz: float = 0.0,
                 offboard_loss_timeout: float = 1.0, sysid: int = 1, odometry: Any = None) -> None:
        self.host, self.port = host, port
        # tools.sim.vehicle.Odometry: the estimate the telemetry reports (its noise and drift
        # parts); None = the true state
        self.odometry = odometry
        self._estimate: Any = None
        self.core = self._make_core(model, armed, mode, offboard_loss_timeout)
        self.telemetry_hz, self.heartbeat_hz, self.odometry_hz = telemetry_hz, heartbeat_hz, \
            odometry_hz
        self.sysid = sysid
        self.link_lost = False
        self.delay_s = 0.0
        self.messages_in: dict[str, int] = {}
        self.addressed_to_others = 0
        self._out: deque[tuple[float, bytes]] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t_start = 0.0
        self.error: BaseException | None = None

    def _make_core(self, model: VehicleModel | None, armed: bool, mode: str,
                   loss_timeout: float) -> FakePX4Core:
        return FakePX4Core(model, armed=armed, mode=mode, offboard_loss_timeout=loss_timeout,
                           t0=0.0)

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "FakePX4":
        os.environ["MAVLINK20"] = "1"  # before pymavlink picks its dialect: MAVSDK speaks v2
        from pymavlink import mavutil

        self._conn = mavutil.mavlink_connection(
            f"udpout:{self.host}:{self.port}", source_system=self.sysid, source_component=1,
            dialect="common")
        self._mav = self._conn.mav
        self._t_start = time.monotonic()
        self._thread = threading.Thread(target=self._run_guarded, name=f"fake-{self.core.AUTOPILOT}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        try:
            self._conn.close()
        except Exception:
            pass

    def __enter__(self) -> "FakePX4":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # -- fault injection / inspection -----------------------------------------------------------
    def pilot_set_mode(self, mode: str) -> None:
        self.core.pilot_set_mode(mode)
        self._heartbeat(self._now())  # PX4 announces a mode change at once

    @property
    def mode(self) -> str:
        return self.core.mode

    @property
    def state(self) -> Any:
        return self.core.state

    def setpoints_since(self, t_monotonic: float) -> list[tuple[float, Setpoint]]:
        """Setpoints that arrived after ``t_monotonic``, as (monotonic time, setpoint)."""
        with self.core.lock:
            log = list(self.core.setpoint_log)
        return [(t + self._t_start, sp) for t, sp in log if t + self._t_start > t_monotonic]

    def commands(self, command: int | None = None) -> list[CommandRecord]:
        with self.core.lock:
            return [c for c in self.core.commands if command is None or c.command == command]

    # -- thread ---------------------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic() - self._t_start

    def _send(self, msg: Any) -> None:
        if self.link_lost:
            return
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._out.append((time.monotonic() + self.delay_s, buf))

    def _flush(self) -> None:
        now = time.monotonic()
        while self._out and self._out[0][0] <= now:
            _, buf = self._out.popleft()
            try:
                self._conn.write(buf)
            except OSError:
                pass  # nobody listening yet

    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as e:  # surfaced to tests through .error
            self.error = e

    def _run(self) -> None:
        next_tel = next_hb = next_odo = 0.0
        while not self._stop.is_set():
            t = self._now()
            self._receive(t)
            st = self.core.step(t)
            if t >= next_hb:
                next_hb = t + 1.0 / self.heartbeat_hz
                self._heartbeat(t)
                self._send(self._mav.extended_sys_state_encode(0, 2 if self.core.armed else 1))
                self._send(self._mav.sys_status_encode(0, 0, 0, 100, 16000, 500, 90, 0, 0, 0, 0,
                                                       0, 0))
            if t >= next_tel:
                next_tel = t + 1.0 / self.telemetry_hz
                self._estimate = st if self.odometry is None else self.odometry.sample(st)
                self._telemetry(t, self._estimate)
            if self.odometry_hz > 0 and t >= next_odo:
                next_odo = t + 1.0 / self.odometry_hz
                self._odometry(t, st if self._estimate is None else self._estimate)
            self._flush()
            time.sleep(0.001)

    def _receive(self, t: float) -> None:
        while True:
            try:
                m = self._conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if m is None:
                return
            if self.link_lost:
                continue
            name = m.get_type()
            self.messages_in[name] = self.messages_in.get(name, 0) + 1
            if name not in ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"):
                continue
            target = int(getattr(m, "target_system", 0))
            if target != self.sysid and not (target == 0 and name == "COMMAND_LONG"):
                self.addressed_to_others += 1  # PX4 ignores what is not addressed to it
            elif name == "SET_POSITION_TARGET_LOCAL_NED":
                self._setpoint(t, m)
            else:
                self._command(t, m)

    def _setpoint(self, t: float, m: Any) -> None:
        vel = (m.vx, m.vy, m.vz)
        if m.coordinate_frame == MAV_FRAME_BODY_NED:
            sp = Setpoint(m.vx, m.vy, m.vz, m.yaw_rate)
        elif m.coordinate_frame == MAV_FRAME_LOCAL_NED:
            # World NED velocity -> heading frame (PX4 accepts both).
            yaw_ned = -self.core.state.yaw + math.pi / 2 if hasattr(self.core.state, "yaw") else 0
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            sp = Setpoint(c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], vel[2], m.yaw_rate)
        else:
            return
        self.core.handle_setpoint(t, sp)

    def _command(self, t: float, m: Any) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        result = self.core.handle_command(t, m.command, params)
        self._send(self._mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(),
                                                m.get_srcComponent()))
        if result == MAV_RESULT_ACCEPTED:
            if m.command in (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,) or (
                    m.command == MAV_CMD_REQUEST_MESSAGE and int(m.param1) == MSG_AUTOPILOT_VERSION):
                self._autopilot_version()
            if m.command in (MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM):
                self._heartbeat(t)

    def _heartbeat(self, t: float) -> None:
        base = 1 | 4 | 8 | 16 | (128 if self.core.armed else 0)  # custom, guided, stab, manual
        self._send(self._mav.heartbeat_encode(2, self.core.MAV_AUTOPILOT, base,
                                              self.core.custom_mode,
                                              4 if self.core.armed else 3, 3))

    def _autopilot_version(self) -> None:
        caps = 0xFFFF  # incl. MAVLINK2, SET_POSITION_TARGET_LOCAL_NED, COMMAND_INT, MISSION_INT
        self._send(self._mav.autopilot_version_encode(
            caps, (1 << 24) | (15 << 16), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1))

    def _telemetry(self, t: float, st: Any) -> None:
        ms = int(t * 1000)
        p, v = _T_ENU_NED @ st.p, _T_ENU_NED @ st.v
        self._send(self._mav.local_position_ned_encode(ms, *map(float, p), *map(float, v)))
        q = q_enu_flu_to_ned_frd(st.q)
        yr = -float(getattr(st, "yaw_rate", 0.0))
        self._send(self._mav.attitude_quaternion_encode(ms, *map(float, q), 0.0, 0.0, yr))

    def _odometry(self, t: float, st: Any) -> None:
        q = q_enu_flu_to_ned_frd(st.q)
        p = _T_ENU_NED @ st.p
        v_body = _T_FLU_FRD @ (quat_to_rot(st.q).T @ st.v)
        nan_cov = [float("nan")] + [0.0] * 20
        self._send(self._mav.odometry_encode(
            int(t * 1e6), MAV_FRAME_LOCAL_NED, 12, *map(float, p), list(map(float, q)),
            *map(float, v_body), 0.0, 0.0, -float(getattr(st, "yaw_rate", 0.0)), nan_cov,
            nan_cov, 0, 0, 100))


_EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
# Below 10000 live the well-known services a developer machine may run (databases, X, mDNS).
_LOWEST_CHOSEN_PORT = 10000


def _ephemeral_ports() -> tuple[int, int]:
    try:
        low, high = (int(v) for v in _EPHEMERAL_RANGE_FILE.read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def free_udp_port(rng: random.Random | None = None) -> int:
    """A UDP port free now, chosen below the kernel's ephemeral range when there is room.

    Between this call and the daemon's bind (seconds: it imports torch first) any socket that
    sends before binding, the fake autopilot's own included, takes a port from the ephemeral
    range; a port outside it cannot be taken that way (a CI run lost one test to exactly that,
    "Address already in use"). Which free port is chosen changes no result."""
    import socket

    rng = rng or random.Random()
    low, _ = _ephemeral_ports()
    candidates = range(_LOWEST_CHOSEN_PORT, low)
    for _ in range(64 if len(candidates) else 0):
        port = rng.choice(candidates)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


__all__ = ["FakePX4", "FakePX4Core", "HOVER", "KinematicState", "KinematicVehicle", "MODES",
           "Setpoint", "VehicleModel", "free_udp_port", "mode_name", "q_enu_flu_to_ned_frd",
           "quat_to_euler"]


class CoreLink:
    """In-process :class:`~colpred_daemon.vehicle.base.VehicleLink` over :class:`FakePX4Core`,
    on the daemon's clock: same PX4 rules as the UDP stub without the transport (lockstep
    simulation, fast daemon tests). The vehicle is stepped at ``telemetry_hz``; the flight mode
    is reported at ``heartbeat_hz`` like PX4's HEARTBEAT; ``link_lost`` drops both directions."""

    sends_to_vehicle = True

    def __init__(self, core: FakePX4Core | None = None, telemetry_hz: float = 50.0,
                 heartbeat_hz: float = 1.0) -> None:
        self.core = core or FakePX4Core()
        self.telemetry_hz, self.heartbeat_hz = telemetry_hz, heartbeat_hz
        self.link_lost = False
        self.telemetry_paused = False  # poses stop, link stays up (stale-pose fault)
        self.releases = 0
        self._connected = False
        self._reported_mode = self.core.mode
        self._mode_stamp = 0.0
        self._clock: Any = None

    async def connect(self, clock: Any) -> None:
        self._clock = clock
        self.core.t = clock.now()
        self._connected = True

    def status(self) -> Any:
        from colpred_daemon.vehicle.base import VehicleStatus

        return VehicleStatus(self._connected and not self.link_lost, self.core.armed,
                             self._reported_mode, self._mode_stamp, self._mode_stamp,
                             self._mode_stamp,  # armed travels in the same heartbeat
                             offboard_mode=self.core.OFFBOARD_MODE)

    def _report_mode(self) -> None:
        self._reported_mode = self.core.mode
        self._mode_stamp = self._clock.now()

    async def run(self, clock: Any, on_pose: Any) -> None:
        from colpred_daemon.geometry import PoseSample

        t = clock.now()
        next_hb = t
        while True:
            t += 1.0 / self.telemetry_hz
            await clock.sleep_until(t)
            now = clock.now()
            st = self.core.step(now)
            if self.link_lost:
                continue
            if now >= next_hb:
                next_hb = now + 1.0 / self.heartbeat_hz
                self._report_mode()
            if on_pose is not None and not self.telemetry_paused:
                on_pose(PoseSample(now, np.array(st.p, float), np.array(st.q, float),
                                   np.array(st.v, float)))

    def pilot_set_mode(self, mode: str) -> None:
        self.core.pilot_set_mode(mode)

    async def send_velocity(self, sp: Any) -> None:
        if not self.link_lost:
            self.core.handle_setpoint(self._clock.now(), Setpoint(
                float(sp.forward), float(sp.right), float(sp.down), float(sp.yaw_rate)))

    async def release(self) -> None:
        self.releases += 1  # nothing re-sends here: the stream ends with the last send

    async def _mode(self, mode: str) -> None:
        from colpred_daemon.vehicle.base import LinkError

        if self.link_lost:
            raise LinkError("link lost")
        r = self.core.handle_command(self._clock.now(), MAV_CMD_DO_SET_MODE,
                                     self.core.mode_command_params(mode))
        if r != MAV_RESULT_ACCEPTED:
            raise LinkError(f"mode change refused (MAV_RESULT {r})")
        self._report_mode()  # the autopilot sends a heartbeat on mode change

    async def start_offboard(self) -> None:
        await self._mode(self.core.OFFBOARD_MODE)

    async def stop_offboard(self) -> None:
        await self._mode(self.core.HOLD_MODE)

    async def hold(self) -> None:
        await self._mode(self.core.BRAKE_MODE)

    async def arm(self) -> None:
        self.core.handle_command(self._clock.now(), MAV_CMD_COMPONENT_ARM_DISARM,
                                 (1.0, 0, 0, 0, 0, 0, 0))

    async def close(self) -> None:
        self._connected = False
