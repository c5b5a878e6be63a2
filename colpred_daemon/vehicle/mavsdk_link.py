"""Production autopilot link: MAVSDK 4 (native binding, ``mavsdk.asyncio``) offboard control.

* connect: ``Mavsdk(Configuration(COMPANION_COMPUTER))``, ``add_any_connection(url)``, then the
  autopilot with ``system_id`` (0: ``first_autopilot``); nothing is sent before the daemon's
  startup checks passed. Telemetry, setpoints and commands all go through that one system's
  plugins, so every message we address carries its id; other systems are logged and ignored.
  (Over UDP, MAVSDK writes each datagram to every peer that has sent to the port:
  cpp/src/mavsdk/core/udp_connection.cpp, send_raw_bytes. A stranger on the port thus sees our
  traffic, addressed to our autopilot, which PX4 honours; keep strangers off the link with a
  router.)
* telemetry: flight mode, armed, connection state, ``position_velocity_ned`` (LOCAL_POSITION_NED)
  and ``attitude_quaternion`` (ATTITUDE_QUATERNION); NED/FRD -> ENU/FLU happens here.
  Pose stamps: the autopilot's ``timestamp_us`` mapped onto the daemon clock with the smallest
  observed (arrival - vehicle time) offset, so a delayed link shows up as old poses (and trips the
  stale-pose failsafe) instead of looking fresh.
* setpoints: ``Offboard.set_velocity_body`` (forward/right/down m/s, yaw speed in deg/s).
  MAVSDK's offboard plugin re-sends the last setpoint every 50 ms and only stops on
  ``Offboard.stop()`` (which also requests Hold), when the plugin is destroyed, or on a
  heartbeat showing another mode more than 3 s after the stream (re)started
  (cpp/src/mavsdk/plugins/offboard/offboard_impl.cpp: process_heartbeat). :meth:`release`
  therefore destroys the plugin (its deinit removes the re-send) and makes a fresh one: the
  stream ends at once without any mode request. Every offboard-plugin call runs in order, one at
  a time, to completion (a cancelled caller does not cut it short), so a destroy never races a
  call in flight.
"""
from __future__ import annotations

import asyncio
import logging
import math
from typing import Any, Awaitable, Callable

import numpy as np

from ..geometry import PoseSample, quat_to_rot, rot_to_quat
from ..timebase import Clock
from .base import LinkError, PoseCallback, VehicleStatus, VelocitySetpoint

log = logging.getLogger("colpred.vehicle")

_T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_T_FLU_FRD = np.diag([1.0, -1.0, -1.0])
URL_SCHEMES = ("udp://", "udpin://", "udpout://", "tcp://", "tcpin://", "tcpout://", "serial://")


def ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    return rot_to_quat(_T_ENU_NED @ quat_to_rot(q_ned_frd) @ _T_FLU_FRD)


class ClockOffset:
    """Vehicle time -> daemon time: min over samples of (arrival - vehicle), relaxed slowly so
    clock drift (and an initial burst of delayed packets) cannot pin it forever."""

    def __init__(self, relax_per_s: float = 1e-3) -> None:
        self.offset: float | None = None
        self._last_arrival = 0.0
        self.relax = relax_per_s

    def map(self, vehicle_t: float, arrival: float) -> float:
        o = arrival - vehicle_t
        if self.offset is None or o < self.offset:
            self.offset = o
        else:
            self.offset += self.relax * max(0.0, arrival - self._last_arrival)
            self.offset = min(self.offset, o)
        self._last_arrival = arrival
        return vehicle_t + self.offset


def _mode_name(mode: Any) -> str:
    name = getattr(mode, "name", str(mode))
    return "POSCTL" if name == "POSCTL" else name


class MavsdkLink:
    sends_to_vehicle = True

    def __init__(self, url: str, connect_timeout_s: float = 10.0, telemetry_hz: float = 50.0,
                 system_id: int = 0) -> None:
        if not url.startswith(URL_SCHEMES):
            raise LinkError(f"connection url {url!r} must start with one of {', '.join(URL_SCHEMES)}")
        self.url = url
        self.system_id = system_id  # 0: the first autopilot seen; set once connected
        self.connect_timeout_s = connect_timeout_s
        self.telemetry_hz = telemetry_hz
        self._status = VehicleStatus()
        self._mavsdk: Any = None
        self._pv: Any = None
        self._offset = ClockOffset()
        self._off_lock = asyncio.Lock()  # serializes offboard-plugin calls (see module doc)

    async def connect(self, clock: Clock) -> None:
        import mavsdk
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        def _log(level: Any, msg: str, file: Any, line: int) -> bool:
            lvl = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING}.get(int(level),
                                                                              logging.ERROR)
            log.log(lvl, "mavsdk: %s", msg)
            return True  # suppress MAVSDK's own stdout printing

        mavsdk.log_subscribe(_log)
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except Exception as e:
            raise LinkError(f"cannot open connection {self.url!r} ({e})") from None
        system = await self._find_autopilot()
        self._system = system
        self.system_id = await system.get_system_id()
        log.info("event=following_autopilot system_id=%d url=%s", self.system_id, self.url)
        self._tel = TelemetryAsync(system)
        self._off = OffboardAsync(system)
        self._action = ActionAsync(system)
        self._status = VehicleStatus(True, False, "UNKNOWN", clock.now())
        for setter in (self._tel.set_rate_position_velocity_ned, self._tel.set_rate_attitude_quaternion):
            try:
                await asyncio.wait_for(setter(self.telemetry_hz), 2.0)
            except Exception as e:  # PX4 may refuse; its default rates still work
                log.info("telemetry rate request refused: %s", e)

    async def _find_autopilot(self) -> Any:
        if self.system_id == 0:
            system = await self._mavsdk.first_autopilot(timeout_s=self.connect_timeout_s)
            if system is None:
                raise LinkError(f"no autopilot answered on {self.url} within "
                                f"{self.connect_timeout_s:g} s")
            return system
        t_end = asyncio.get_running_loop().time() + self.connect_timeout_s
        seen: set[int] = set()
        while True:
            for s in await self._mavsdk.get_systems():
                sid = await s.get_system_id()
                if await s.has_autopilot():
                    if sid == self.system_id:
                        return s
                    seen.add(sid)
            if asyncio.get_running_loop().time() >= t_end:
                others = f" (other autopilots seen: {sorted(seen)})" if seen else ""
                raise LinkError(f"no autopilot with system id {self.system_id} answered on "
                                f"{self.url} within {self.connect_timeout_s:g} s{others}")
            await asyncio.sleep(0.1)

    async def _watch_strangers(self) -> None:
        """Log each other system that shows up; it is never followed nor addressed."""
        known: set[int] = {self.system_id}

        async def scan() -> None:
            for s in await self._mavsdk.get_systems():
                sid = await s.get_system_id()
                if sid not in known:
                    known.add(sid)
                    log.warning("event=stranger_system system_id=%d detail=ignored (following "
                                "%d)", sid, self.system_id)

        try:
            await scan()
            async for _ in self._mavsdk.on_new_system():
                await scan()
        except Exception as e:  # a logging aid only: never ends the link
            log.info("event=stranger_watch_ended detail=%r", e)

    def status(self) -> VehicleStatus:
        return self._status

    def _update(self, clock: Clock, **kw: Any) -> None:
        s, now = self._status, clock.now()
        self._status = VehicleStatus(kw.get("connected", s.connected), kw.get("armed", s.armed),
                                     kw.get("flight_mode", s.flight_mode), now,
                                     now if "flight_mode" in kw else s.mode_stamp,
                                     now if "armed" in kw else s.armed_stamp)

    def _offboard_call(self, make: Callable[[], Awaitable[Any]]) -> Awaitable[Any]:
        """Run ``make()`` (an offboard-plugin call) after the ones queued before it; it runs to
        completion even if the caller is cancelled (shielded), keeping the order."""
        async def run() -> Any:
            async with self._off_lock:
                return await make()

        task = asyncio.ensure_future(run())
        task.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieved, no warning
        return asyncio.shield(task)

    async def run(self, clock: Clock, on_pose: PoseCallback | None) -> None:
        async def modes() -> None:
            async for m in self._tel.subscribe_flight_mode():
                self._update(clock, flight_mode=_mode_name(m))

        async def armed() -> None:
            async for a in self._tel.subscribe_armed():
                self._update(clock, armed=bool(a))

        async def connected() -> None:
            async for c in self._system.is_connected_state():
                self._update(clock, connected=bool(c))

        async def position() -> None:
            async for pv in self._tel.subscribe_position_velocity_ned():
                self._pv = pv

        async def attitude() -> None:
            async for q in self._tel.subscribe_attitude_quaternion():
                pv = self._pv
                if pv is None or on_pose is None:
                    continue
                arrival = clock.now()
                stamp = (self._offset.map(q.timestamp_us * 1e-6, arrival)
                         if q.timestamp_us else arrival)
                p = _T_ENU_NED @ np.array([pv.position.north_m, pv.position.east_m,
                                           pv.position.down_m])
                v = _T_ENU_NED @ np.array([pv.velocity.north_m_s, pv.velocity.east_m_s,
                                           pv.velocity.down_m_s])
                qn = np.array([q.w, q.x, q.y, q.z], float)
                if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and
                        np.all(np.isfinite(qn)) and abs(np.linalg.norm(qn) - 1) < 1e-2):
                    continue  # rejected telemetry never becomes a pose
                on_pose(PoseSample(stamp, p, ned_frd_to_enu_flu(qn / np.linalg.norm(qn)), v))

        async with asyncio.TaskGroup() as tg:
            for f in (modes, armed, connected, position, attitude, self._watch_strangers):
                tg.create_task(f())

    async def send_velocity(self, sp: VelocitySetpoint) -> None:
        from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed

        v = VelocityBodyYawspeed(float(sp.forward), float(sp.right), float(sp.down),
                                 math.degrees(sp.yaw_rate))
        await self._offboard_call(lambda: self._off.set_velocity_body(v))

    async def release(self) -> None:
        from mavsdk.asyncio.plugins.offboard import OffboardAsync

        async def renew() -> None:
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, self._off.destroy)  # deinit: re-send removed
            self._off = await loop.run_in_executor(None, OffboardAsync, self._system)

        await self._offboard_call(renew)

    async def start_offboard(self) -> None:
        try:
            await self._offboard_call(lambda: self._off.start())
        except Exception as e:
            raise LinkError(f"offboard start refused ({e})") from None

    async def stop_offboard(self) -> None:
        try:  # Offboard.stop: the re-send ends first, then Hold is requested
            await self._offboard_call(lambda: self._off.stop())
        except Exception as e:
            raise LinkError(f"offboard stop failed ({e})") from None

    async def hold(self) -> None:
        try:
            await self._action.hold()
        except Exception as e:
            raise LinkError(f"hold request failed ({e})") from None

    async def arm(self) -> None:
        try:
            await self._action.arm()
        except Exception as e:
            raise LinkError(f"arming refused ({e})") from None

    async def close(self) -> None:
        if self._mavsdk is not None:
            m, self._mavsdk = self._mavsdk, None
            # Not under an offboard call still running (destroy would free its plugin); if one
            # hangs, the shutdown budget ends this wait and process exit cleans up.
            async with self._off_lock:
                # destroy() joins MAVSDK's threads: off the loop, so a shutdown budget can cut it
                await asyncio.get_running_loop().run_in_executor(None, m.destroy)
