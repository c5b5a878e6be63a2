"""``vehicle.autopilot`` -> the link: px4 (MAVSDK offboard), ardupilot (Copter GUIDED), or auto.

``auto`` listens on the connection for the first autopilot HEARTBEAT and lets its ``autopilot``
field decide (3 = ArduPilot, anything else: PX4 through MAVSDK); the probe's socket is closed
before the chosen link opens the same URL. The daemon only ever sees a ``VehicleLink``.
"""
from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from ..config.url import parse_url
from ..timebase import Clock
from .ardupilot_link import MAV_AUTOPILOT_ARDUPILOTMEGA, ArduPilotLink, is_autopilot_heartbeat, \
    open_mavlink
from .base import LinkError, PoseCallback, VehicleLink, VehicleStatus, VelocitySetpoint

log = logging.getLogger("colpred.vehicle")
AUTOPILOTS = ("auto", "px4", "ardupilot")


def make_link(autopilot: str, url: str, connect_timeout_s: float = 10.0,
              telemetry_hz: float = 50.0, system_id: int = 0) -> Any:
    if autopilot not in AUTOPILOTS:
        raise LinkError(f"vehicle.autopilot must be one of {', '.join(AUTOPILOTS)}, got "
                        f"{autopilot!r}")
    if autopilot == "ardupilot":
        return ArduPilotLink(url, connect_timeout_s, telemetry_hz, system_id)
    if autopilot == "px4":
        from .mavsdk_link import MavsdkLink

        return MavsdkLink(url, connect_timeout_s, telemetry_hz, system_id)
    return AutoLink(url, connect_timeout_s, telemetry_hz, system_id)


async def detect_autopilot(url: str, timeout_s: float, system_id: int = 0) -> int:
    """HEARTBEAT.autopilot of the first autopilot heard on ``url`` (only system ``system_id`` if
    not 0); LinkError on silence."""
    try:
        parsed = parse_url(url)
    except ValueError as e:
        raise LinkError(f"connection url {e}") from None
    try:
        conn = await asyncio.get_running_loop().run_in_executor(None, open_mavlink, parsed)
    except Exception as e:
        raise LinkError(f"cannot open connection {url!r} ({e})") from None
    try:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            while (m := conn.recv_msg()) is not None:
                if is_autopilot_heartbeat(m) and system_id in (0, m.get_srcSystem()):
                    return int(m.autopilot)
            await asyncio.sleep(0.01)
    finally:
        conn.close()
    raise LinkError(f"no autopilot answered on {url} within {timeout_s:g} s")


class AutoLink:
    """Picks ArduPilotLink or MavsdkLink from the first HEARTBEAT, then delegates to it."""

    sends_to_vehicle = True

    def __init__(self, url: str, connect_timeout_s: float = 10.0, telemetry_hz: float = 50.0,
                 system_id: int = 0) -> None:
        try:
            parse_url(url)
        except ValueError as e:
            raise LinkError(f"connection url {e}") from None
        self.url, self.connect_timeout_s, self.telemetry_hz = url, connect_timeout_s, telemetry_hz
        self.system_id = system_id
        self.inner: VehicleLink | None = None

    async def connect(self, clock: Clock) -> None:
        t0 = time.monotonic()
        kind = await detect_autopilot(self.url, self.connect_timeout_s, self.system_id)
        name = "ardupilot" if kind == MAV_AUTOPILOT_ARDUPILOTMEGA else "px4"
        log.info("event=autopilot_detected detail=%r", f"HEARTBEAT.autopilot {kind} -> {name}")
        self.inner = make_link(name, self.url,
                               max(1.0, self.connect_timeout_s - (time.monotonic() - t0)),
                               self.telemetry_hz, self.system_id)
        await self.inner.connect(clock)

    def _link(self) -> VehicleLink:
        if self.inner is None:
            raise LinkError("not connected")
        return self.inner

    def status(self) -> VehicleStatus:
        return VehicleStatus() if self.inner is None else self.inner.status()

    async def run(self, clock: Clock, on_pose: PoseCallback | None) -> None:
        await self._link().run(clock, on_pose)

    async def send_velocity(self, sp: VelocitySetpoint) -> None:
        await self._link().send_velocity(sp)

    async def release(self) -> None:
        await self._link().release()

    async def start_offboard(self) -> None:
        await self._link().start_offboard()

    async def stop_offboard(self) -> None:
        await self._link().stop_offboard()

    async def hold(self) -> None:
        await self._link().hold()

    async def arm(self) -> None:
        await self._link().arm()

    async def close(self) -> None:
        if self.inner is not None:
            await self.inner.close()
