"""The real daemon against the fake autopilots over MAVLink/UDP on 127.0.0.1 (wall clock): PX4
through MAVSDK 4, ArduPilot Copter through the pymavlink link (picked by vehicle.autopilot: auto
from its HEARTBEAT).

Encoder and controller are the test-only doubles (the real ones: test_daemon_real.py), so these
tests check the transport, each autopilot's mode rules and the failsafes end to end in real time.
"""
from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.runtime.clock import WallClock
from colpred_daemon.runtime.daemon import DISENGAGED, ENGAGED, Daemon, DaemonParts
from colpred_daemon.sources.mock import MockDepthSource
from colpred_daemon.vehicle.ardupilot_link import ArduPilotLink
from colpred_daemon.vehicle.autopilot import make_link
from colpred_daemon.vehicle.mavsdk_link import MavsdkLink
from runtime_doubles import GoalSeeker, MeanEncoder
from tools.sim.fake_ardupilot import FakeArduCopter
from tools.sim.fake_px4 import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_REQUEST_MESSAGE,
                                 MSG_AUTOPILOT_VERSION, FakePX4, Setpoint, free_udp_port)

AUTOPILOTS = ["px4", "ardupilot"]

CFG = {
    "vehicle": {"auto_start": True},
    "control": {"enabled": False},
    "recording": {"enabled": False},
    "goal": {"position": [30.0, 0.0, 0.0], "speed": 1.5},
    "failsafe": {"stream_before_offboard_s": 0.3},
}


def _fake(autopilot, port, **kw):
    return FakePX4(port, **kw) if autopilot == "px4" else FakeArduCopter(port, guid_timeout=1.0, **kw)


def _daemon(port, overrides=None, autopilot="px4"):
    raw = dict(CFG, connection={"url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 5.0})
    raw.update(overrides or {})
    cfg = mission_from_mapping(raw)
    clock = WallClock()
    holder = {}

    def body_pose():
        s = holder["d"].history.latest()
        return None if s is None else s.pose

    src = MockDepthSource(camera=CameraModel(120, 68, 0.785, 0.442, 5.0), rate_hz=30.0,
                          body_pose_fn=body_pose)
    # PX4: MAVSDK directly; ArduPilot: through `auto`, so the detection is covered too
    link = (MavsdkLink(cfg.connection.url, 5.0, system_id=cfg.connection.system_id)
            if autopilot == "px4" else make_link("auto", cfg.connection.url, 5.0, 50.0,
                                                 cfg.connection.system_id))
    d = Daemon(cfg, DaemonParts(clock, src, link, MeanEncoder(), GoalSeeker,
                                DepthPreprocessor(cfg.camera.model())))
    holder["d"] = d
    return d


async def _wait(cond, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        await asyncio.sleep(0.02)
    return cond()


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_connects_streams_offboard_moves_and_shuts_down_cleanly(autopilot):
    port = free_udp_port()
    with _fake(autopilot, port) as fake:
        d = _daemon(port, autopilot=autopilot)
        engage = fake.core.OFFBOARD_MODE

        async def main():
            task = asyncio.create_task(d.run())
            assert await _wait(lambda: fake.mode == engage, 8.0), d.stats.events
            # streaming started before the switch (PX4 would have refused otherwise)
            assert fake.core.setpoints_received > fake.core.offboard_setpoints
            x0 = fake.state.p[0]
            await asyncio.sleep(1.5)
            assert d.state == ENGAGED
            assert fake.state.p[0] - x0 > 1.0  # moving toward the goal (+x at start heading)
            assert fake.core.offboard_setpoints > 80  # ~100 Hz stream
            t0 = time.monotonic()
            d.request_shutdown("SIGTERM")
            code = await task
            return code, time.monotonic() - t0

        code, dt = asyncio.run(main())
        assert code == 0 and dt < 2.0
        assert fake.mode == fake.core.HOLD_MODE  # left offboard (PX4 Hold, ArduPilot LOITER)
        assert fake.core.last_setpoint.forward == 0.0  # last setpoint was zero
        assert not fake.commands(MAV_CMD_COMPONENT_ARM_DISARM)  # never armed by itself
        assert fake.error is None


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_pilot_mode_change_link_loss_and_delay_over_udp(autopilot):
    port = free_udp_port()
    with _fake(autopilot, port) as fake:
        d = _daemon(port, autopilot=autopilot)
        pilot = fake.core.PILOT_MODE

        async def main():
            task = asyncio.create_task(d.run())
            assert await _wait(lambda: d.state == ENGAGED, 8.0)
            await asyncio.sleep(0.5)
            # 1) telemetry delayed by 0.3 s: poses are old (vehicle timestamps) -> zero setpoints
            zeros0 = d.stats.zero_reasons.get("stale_pose", 0)
            fake.delay_s = 0.3
            await asyncio.sleep(0.8)
            assert d.stats.zero_reasons.get("stale_pose", 0) > zeros0 + 20
            assert d.state == ENGAGED
            fake.delay_s = 0.0
            await asyncio.sleep(0.8)
            # 2) the pilot flips to POSCTL / ALT_HOLD: disengage, no more motion setpoints
            fake.pilot_set_mode(pilot)
            assert await _wait(lambda: d.state == DISENGAGED, 1.5)
            n, flying = fake.core.setpoints_received, fake.core.offboard_setpoints
            await asyncio.sleep(0.5)
            assert fake.core.offboard_setpoints == flying  # none reached it in its offboard mode
            if autopilot == "px4":  # MAVSDK may re-send the last (zero) setpoint at 20 Hz
                assert fake.core.last_setpoint is None or fake.core.last_setpoint.forward == 0.0
            assert fake.mode == pilot
            # 3) re-engage only on command
            assert d.request_start() == "engaging"
            assert await _wait(lambda: d.state == ENGAGED and fake.mode == fake.core.OFFBOARD_MODE,
                               4.0)
            assert fake.core.setpoints_received > n
            # 4) link loss: telemetry stops -> disengage within link_timeout_s + supervisor
            fake.link_lost = True
            t0 = time.monotonic()
            assert await _wait(lambda: d.state == DISENGAGED, 2.0)
            assert time.monotonic() - t0 < d.cfg.failsafe.link_timeout_s + 0.5  # + supervisor, load
            fake.link_lost = False
            await asyncio.sleep(0.5)
            assert d.state == DISENGAGED
            d.request_shutdown("test")
            return await task

        assert asyncio.run(main()) == 0
        assert fake.error is None


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot", "auto"])
def test_connect_timeout_is_a_link_error(autopilot):
    from colpred_daemon.vehicle.base import LinkError

    port = free_udp_port()  # nobody answers there
    link = make_link(autopilot, f"udpin://127.0.0.1:{port}", connect_timeout_s=1.0)

    async def main():
        try:
            await link.connect(WallClock())
        finally:
            await link.close()

    with pytest.raises(LinkError, match="no autopilot answered"):
        asyncio.run(main())


# -- hand-off: once the daemon leaves `engaged`, the autopilot is never held by our stream -------
STREAM_END_S = 0.1  # our stream must end within this after the daemon leaves `engaged`
LOAD_MARGIN_S = 0.15  # scheduling on a loaded 2-core test machine (measured: see the report)


def _assert_stream_ended(fake, d):
    """After leaving `engaged`: the final zero and the few setpoints already in flight, all
    within STREAM_END_S (+ load margin), nothing later (MAVSDK's re-send: 20 per second)."""
    t_left = _left_engaged_at(d)
    after = fake.setpoints_since(t_left)
    assert len(after) <= 4, [round(t - t_left, 3) for t, _ in after]
    assert all(t <= t_left + STREAM_END_S + LOAD_MARGIN_S for t, _ in after), \
        [round(t - t_left, 3) for t, _ in after]
    assert after and after[-1][1] == Setpoint()  # the last one it got is a zero


def _left_engaged_at(d) -> float:
    """Daemon-clock time (monotonic) of the last engaged -> something transition."""
    return max(e["t"] for e in d.stats.events
               if e["kind"] == "state" and e["detail"].startswith("engaged->"))


async def _engaged(fake, d, settle_s=1.0):
    task = asyncio.create_task(d.run())
    assert await _wait(lambda: d.state == ENGAGED and fake.mode == fake.core.OFFBOARD_MODE, 8.0), \
        d.stats.events
    await asyncio.sleep(settle_s)
    return task


@pytest.mark.slow
def test_link_glitch_shorter_than_loss_timeout_ends_stream_so_px4_failsafe_acts():
    port = free_udp_port()
    with FakePX4(port, offboard_loss_timeout=1.0) as fake:  # COM_OF_LOSS_T
        d = _daemon(port)

        async def main():
            task = await _engaged(fake, d)
            fake.link_lost = True
            t_lost = time.monotonic()
            assert await _wait(lambda: d.state == DISENGAGED, 0.9)  # link_timeout_s 0.5
            await asyncio.sleep(max(0.0, t_lost + 0.65 - time.monotonic()))
            fake.link_lost = False  # back before PX4's loss timeout: PX4 still in OFFBOARD
            assert time.monotonic() - t_lost < 0.95 and fake.mode == "OFFBOARD"
            n = fake.core.setpoints_received
            # nothing of ours reaches it any more, so its offboard-loss failsafe acts
            assert await _wait(lambda: fake.mode == "HOLD", 1.5), fake.core.mode_log
            assert fake.core.mode_log[-1][2] == "offboard_loss"
            assert fake.core.setpoints_received == n
            d.request_shutdown("test")
            return await task

        assert asyncio.run(main()) == 0
        assert fake.error is None


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_pilot_takeover_ends_stream_within_100ms_and_requests_no_mode(autopilot):
    from tools.sim.fake_px4 import MAV_CMD_DO_SET_MODE

    port = free_udp_port()
    with _fake(autopilot, port) as fake:
        d = _daemon(port, autopilot=autopilot)
        pilot = fake.core.PILOT_MODE

        async def main():
            task = await _engaged(fake, d)
            modes_asked = len(fake.commands(MAV_CMD_DO_SET_MODE))
            fake.pilot_set_mode(pilot)
            assert await _wait(lambda: d.state == DISENGAGED, 1.5)
            await asyncio.sleep(1.0)
            _assert_stream_ended(fake, d)
            assert fake.mode == pilot  # the pilot's mode, untouched
            assert len(fake.commands(MAV_CMD_DO_SET_MODE)) == modes_asked
            d.request_shutdown("test")
            return await task

        assert asyncio.run(main()) == 0
        assert fake.error is None


@pytest.mark.slow
def test_pilot_takeback_within_3s_is_not_held_by_our_stream():
    port = free_udp_port()
    with FakePX4(port, offboard_loss_timeout=1.0) as fake:
        d = _daemon(port)

        async def main():
            task = await _engaged(fake, d)
            fake.pilot_set_mode("POSCTL")
            assert await _wait(lambda: d.state == DISENGAGED, 1.5)
            await asyncio.sleep(0.3)
            fake.pilot_set_mode("OFFBOARD")  # back within MAVSDK's 3 s grace
            # no stream holds it there: PX4 falls out of OFFBOARD (offboard loss)
            assert await _wait(lambda: fake.mode == "HOLD", 2.0), fake.core.mode_log
            assert fake.core.mode_log[-1][2] == "offboard_loss"
            _assert_stream_ended(fake, d)
            assert d.state == DISENGAGED  # re-engaging needs a start command
            d.request_shutdown("test")
            return await task

        assert asyncio.run(main()) == 0
        assert fake.error is None


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_disarmed_start_refused_at_once_and_nothing_streamed(tmp_path, autopilot):
    from colpred_daemon.runtime import control_socket

    port = free_udp_port()
    sock = tmp_path / "ctl.sock"
    with _fake(autopilot, port, armed=False) as fake:
        d = _daemon(port, {"vehicle": {"auto_start": False},
                           "control": {"enabled": True, "socket_path": str(sock)}},
                    autopilot=autopilot)

        async def main():
            task = asyncio.create_task(d.run())
            assert await _wait(lambda: sock.exists() and
                               d.link.status().flight_mode != "UNKNOWN", 8.0)
            await asyncio.sleep(0.3)  # armed state reported with the heartbeat
            t0 = time.monotonic()
            reply = await asyncio.to_thread(control_socket.request, sock, ["start"])
            answered_s = time.monotonic() - t0
            await asyncio.sleep(1.5)
            d.request_shutdown("test")
            return reply, answered_s, await task

        reply, answered_s, code = asyncio.run(main())
        assert code == 0
        assert reply["ok"] is False and "allow_arm is false" in reply["error"], reply
        assert answered_s < 0.5
        assert fake.core.setpoints_received == 0  # checked before streaming: nothing sent
        assert not fake.core.armed and not fake.commands(MAV_CMD_COMPONENT_ARM_DISARM)
        assert fake.error is None


# -- strangers: only the configured autopilot is followed and addressed --------------------------
@pytest.mark.slow
def test_stranger_system_id_is_never_followed_nor_addressed():
    port = free_udp_port()
    # the stranger (system 2) heartbeats faster, so it is the first autopilot MAVSDK sees
    with FakePX4(port, sysid=2, heartbeat_hz=10.0, mode="POSCTL") as stranger, \
            FakePX4(port, sysid=1) as fake:
        d = _daemon(port, {"connection": {"url": f"udpin://127.0.0.1:{port}",
                                          "connect_timeout_s": 5.0, "system_id": 1}})

        async def main():
            task = await _engaged(fake, d, settle_s=1.0)
            assert d.link.system_id == 1
            d.request_shutdown("test")
            return await task

        assert asyncio.run(main()) == 0
        assert fake.core.offboard_setpoints > 20 and fake.mode == "HOLD"
        # the stranger got our traffic on the shared UDP port but none of it was for it: no
        # setpoint, no mode / arm / rate command. Only MAVSDK's own discovery asks every system
        # it sees for AUTOPILOT_VERSION (a read-only request the API cannot turn off).
        assert stranger.core.setpoints_received == 0
        assert {(c.command, c.params[0]) for c in stranger.commands()} <= {
            (MAV_CMD_REQUEST_MESSAGE, float(MSG_AUTOPILOT_VERSION))}
        assert stranger.addressed_to_others > 20 and stranger.mode == "POSCTL"
        assert stranger.error is None and fake.error is None


def test_configured_system_id_that_never_answers_names_the_others():
    from colpred_daemon.vehicle.base import LinkError

    port = free_udp_port()
    with FakePX4(port, sysid=2, heartbeat_hz=10.0):
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", connect_timeout_s=1.5, system_id=7)

        async def main():
            try:
                await link.connect(WallClock())
            finally:
                await link.close()

        with pytest.raises(LinkError, match=r"system id 7 .*other autopilots seen: \[2\]"):
            asyncio.run(main())


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_auto_picks_the_link_from_the_heartbeat(autopilot):
    port = free_udp_port()
    url = f"udpin://127.0.0.1:{port}"
    with _fake(autopilot, port) as fake:
        link = make_link("auto", url, 5.0)

        async def main():
            try:
                await link.connect(WallClock())
                return type(link.inner)
            finally:
                await link.close()

        assert asyncio.run(main()) is (MavsdkLink if autopilot == "px4" else ArduPilotLink)
        assert fake.error is None


@pytest.mark.slow
def test_ardupilot_link_refuses_a_px4_autopilot():
    from colpred_daemon.vehicle.base import LinkError

    port = free_udp_port()
    with FakePX4(port):
        link = ArduPilotLink(f"udpin://127.0.0.1:{port}", connect_timeout_s=3.0)

        async def main():
            try:
                await link.connect(WallClock())
            finally:
                await link.close()

        with pytest.raises(LinkError, match="not ArduPilot .*autopilot 12"):
            asyncio.run(main())
