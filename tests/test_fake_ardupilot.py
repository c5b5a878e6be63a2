"""The fake ArduPilot Copter: GUIDED rules on the core (no I/O) and its HEARTBEAT / streams on UDP,
read back through the daemon's ArduPilot link."""
from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from colpred_daemon.runtime.clock import WallClock
from colpred_daemon.vehicle.ardupilot_link import (COPTER_MODES, MAV_FRAME_BODY_NED,
                                                   VELOCITY_YAW_RATE_MASK, ArduPilotLink)
from colpred_daemon.vehicle.base import VelocitySetpoint
from tools.sim.fake_ardupilot import COPTER_MODES as FAKE_MODES
from tools.sim.fake_ardupilot import FakeArduCopter, FakeArduCopterCore
from tools.sim.fake_px4 import (MAV_CMD_DO_SET_MODE, MAV_RESULT_ACCEPTED, MAV_RESULT_UNSUPPORTED,
                                KinematicVehicle, Setpoint, free_udp_port)

GUIDED = (1.0, 4.0, 0, 0, 0, 0, 0)


def test_guided_needs_no_stream_moves_only_armed_and_stops_after_guid_timeout():
    core = FakeArduCopterCore(KinematicVehicle(position=(0, 0, 1)), armed=False, guid_timeout=1.0)
    assert core.mode == "LOITER"
    core.handle_setpoint(0.0, Setpoint(2.0))  # outside GUIDED: ignored
    assert core.last_setpoint is None
    assert core.handle_command(0.1, MAV_CMD_DO_SET_MODE, GUIDED) == MAV_RESULT_ACCEPTED
    assert core.mode == "GUIDED"  # no setpoint stream needed (PX4 would refuse OFFBOARD)
    core.handle_setpoint(0.1, Setpoint(2.0))
    core.step(0.6)
    assert core.state.p[0] == 0.0  # disarmed: GUIDED does not move it
    core.armed = True
    core.handle_setpoint(0.6, Setpoint(2.0))
    core.step(1.1)
    assert core.state.p[0] == pytest.approx(1.0)
    core.step(1.7)  # 1.1 s without a setpoint > GUID_TIMEOUT: stop, stay in GUIDED
    x = core.state.p[0]
    core.step(2.5)
    assert core.state.p[0] == x and core.mode == "GUIDED" and core.guided_stops == 1
    assert core.mode_log[-1][2] == "guid_timeout_stop"
    core.handle_setpoint(2.5, Setpoint(1.0))  # a new setpoint moves it again
    core.step(3.0)
    assert core.state.p[0] == pytest.approx(x + 0.5)


def test_copter_mode_numbers_and_unknown_mode():
    core = FakeArduCopterCore()
    assert core.handle_command(0, MAV_CMD_DO_SET_MODE, (1.0, 17.0, 0, 0, 0, 0, 0)) == 0
    assert core.mode == "BRAKE" and core.custom_mode == 17
    assert core.handle_command(0, MAV_CMD_DO_SET_MODE, (1.0, 99.0, 0, 0, 0, 0, 0)) == \
        MAV_RESULT_UNSUPPORTED
    assert {k: FAKE_MODES[k] for k in ("GUIDED", "LOITER", "BRAKE", "POSHOLD")} == \
        {"GUIDED": 4, "LOITER": 5, "BRAKE": 17, "POSHOLD": 16}
    assert all(COPTER_MODES[n] == name for name, n in FAKE_MODES.items())  # link and fake agree
    with pytest.raises(ValueError, match="unknown ArduPilot mode"):
        core.pilot_set_mode("OFFBOARD")


@pytest.mark.slow
def test_udp_heartbeat_streams_and_setpoint_frame_through_the_link():
    port = free_udp_port()
    with FakeArduCopter(port, guid_timeout=0.5) as fake:
        link = ArduPilotLink(f"udpin://127.0.0.1:{port}", connect_timeout_s=5.0)
        poses = []

        async def main():
            clock = WallClock()
            await link.connect(clock)
            task = asyncio.create_task(link.run(clock, poses.append))
            try:
                await asyncio.sleep(0.5)
                s = link.status()
                assert s.connected and s.armed and s.flight_mode == "LOITER" and not s.in_offboard
                await link.start_offboard()
                assert link.status().in_offboard and fake.mode == "GUIDED"
                t_end = time.monotonic() + 1.0
                while time.monotonic() < t_end:
                    await link.send_velocity(VelocitySetpoint(1.0, 0.0, 0.0, 0.0))
                    await asyncio.sleep(0.02)
                await link.hold()
                assert fake.mode == "BRAKE"
                await link.stop_offboard()
                assert fake.mode == "LOITER"
            finally:
                task.cancel()
                await link.close()

        asyncio.run(main())
        assert fake.error is None
        # the link asked for the streams ArduPilot does not send unasked
        assert {31, 32} <= fake.streams and len(poses) > 20
        assert fake.state.p[0] > 0.5  # flew forward in GUIDED
        assert fake.messages_in.get("SET_POSITION_TARGET_LOCAL_NED", 0) >= 15  # ~50 unloaded
        assert poses[-1].p[0] == pytest.approx(fake.state.p[0], abs=0.1)
        assert np.allclose(poses[-1].q, fake.state.q, atol=1e-3) or \
            np.allclose(poses[-1].q, -fake.state.q, atol=1e-3)
    assert MAV_FRAME_BODY_NED == 8 and VELOCITY_YAW_RATE_MASK == 1479
