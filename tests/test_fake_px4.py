"""The SITL-free fake PX4: mode rules (core, no I/O) and the MAVLink/UDP side with MAVSDK."""
from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from colpred_daemon.geometry import quat_from_euler, quat_to_euler
from colpred_daemon.vehicle.mavsdk_link import ned_frd_to_enu_flu
from tools.sim.fake_px4 import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE,
                                MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED,
                                FakePX4, FakePX4Core, KinematicVehicle, Setpoint, free_udp_port,
                                mode_name, q_enu_flu_to_ned_frd)

OFFBOARD = (1.0, 6.0, 0.0, 0, 0, 0, 0)


def test_offboard_requires_streaming_setpoints():
    core = FakePX4Core(KinematicVehicle(), mode="POSCTL")
    assert core.handle_command(1.0, MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_DENIED
    assert core.mode == "POSCTL"
    core.handle_setpoint(1.0, Setpoint(1.0))
    assert core.handle_command(1.8, MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_DENIED  # stale
    core.handle_setpoint(1.9, Setpoint(1.0))
    assert core.handle_command(2.0, MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_ACCEPTED
    assert core.mode == "OFFBOARD"


def test_offboard_loss_falls_back_to_hold_and_only_offboard_moves():
    core = FakePX4Core(KinematicVehicle(position=(0, 0, 1)), mode="POSCTL",
                       offboard_loss_timeout=1.0)
    core.handle_setpoint(0.0, Setpoint(2.0))
    core.step(0.5)
    assert core.state.p[0] == 0.0  # POSCTL: setpoints ignored
    core.handle_setpoint(0.5, Setpoint(2.0))
    core.handle_command(0.5, MAV_CMD_DO_SET_MODE, OFFBOARD)
    core.step(1.0)
    assert core.state.p[0] == pytest.approx(1.0)
    core.step(1.6)  # > 1 s without setpoints
    assert core.mode == "HOLD" and core.mode_log[-1][2] == "offboard_loss"
    x = core.state.p[0]
    core.step(2.0)
    assert core.state.p[0] == x


def test_commands_arm_unknown_and_mode_names():
    core = FakePX4Core(armed=False)
    assert core.handle_command(0, MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)) == 0
    assert core.armed
    assert core.handle_command(0, 12345, (0,) * 7) == MAV_RESULT_UNSUPPORTED
    assert mode_name((4 << 16) | (3 << 24)) == "HOLD" and mode_name(6 << 16) == "OFFBOARD"


def test_kinematic_vehicle_body_velocity_and_yaw_rate_frames():
    v = KinematicVehicle(position=(0, 0, 0), yaw=math.pi / 2)  # facing +y (north in ENU)
    for _ in range(100):
        v.step(0.01, Setpoint(forward=1.0, right=0.0, down=-0.5, yaw_rate=0.0))
    assert v.p == pytest.approx([0.0, 1.0, 0.5], abs=1e-9)  # down=-0.5 -> climbs
    v.step(1.0, Setpoint(yaw_rate=0.3))  # FRD positive = turn right = yaw decreases in FLU
    assert v.yaw == pytest.approx(math.pi / 2 - 0.3)


def test_quaternion_conversion_roundtrip():
    q = quat_from_euler(0.1, -0.2, 0.7)
    q_ned = q_enu_flu_to_ned_frd(q)
    back = ned_frd_to_enu_flu(q_ned)
    assert np.allclose(back, q) or np.allclose(back, -q)
    # yaw 0 in ENU (facing east) is yaw +90 deg in NED
    from colpred_daemon.geometry import quat_to_rot
    r = quat_to_rot(q_enu_flu_to_ned_frd(quat_from_euler(0, 0, 0)))
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-9)


@pytest.mark.slow
def test_udp_stub_with_mavsdk_telemetry_offboard_and_faults():
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_port()
    with FakePX4(port, model=KinematicVehicle(position=(1.0, 2.0, 3.0), yaw=0.0)) as fake:
        async def main():
            cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
            async with Mavsdk(cfg) as m:
                await m.add_any_connection(f"udpin://127.0.0.1:{port}")
                system = await m.first_autopilot(timeout_s=5)
                assert system is not None
                tel, off = TelemetryAsync(system), OffboardAsync(system)
                pv = await asyncio.wait_for(anext(tel.subscribe_position_velocity_ned()), 3)
                # ENU (1, 2, 3) -> NED (2, 1, -3)
                assert (pv.position.north_m, pv.position.east_m, pv.position.down_m) == \
                    pytest.approx((2.0, 1.0, -3.0), abs=1e-3)
                t0 = time.monotonic()
                n = 0
                async for _ in tel.subscribe_attitude_quaternion():
                    n += 1
                    if n == 25:
                        break
                rate = 25 / (time.monotonic() - t0)
                assert 30 < rate < 80  # ~50 Hz like PX4 on an onboard link
                await off.set_velocity_body(VelocityBodyYawspeed(1.0, 0, 0, 0))
                await asyncio.sleep(0.2)
                await off.start()
                assert fake.mode == "OFFBOARD"
                for _ in range(50):
                    await off.set_velocity_body(VelocityBodyYawspeed(1.0, 0, 0, 0))
                    await asyncio.sleep(0.01)
                assert fake.state.p[0] > 1.4
                # link loss: MAVSDK stops getting telemetry
                fake.link_lost = True
                await asyncio.sleep(0.3)
                got = []

                async def grab():
                    async for p in tel.subscribe_position_velocity_ned():
                        got.append(p)

                g = asyncio.create_task(grab())
                await asyncio.sleep(0.5)
                assert not got
                fake.link_lost = False
                await asyncio.sleep(0.5)
                assert got
                g.cancel()
                await off.stop()
                assert fake.mode == "HOLD"

        asyncio.run(main())
        assert fake.error is None
        assert fake.messages_in.get("SET_POSITION_TARGET_LOCAL_NED", 0) > 40


def test_udp_stub_raw_messages_rates_and_odometry():
    """A plain pymavlink listener sees PX4-like traffic: heartbeat (PX4, quadrotor, custom mode),
    LOCAL_POSITION_NED / ATTITUDE_QUATERNION at ~50 Hz and ODOMETRY when enabled."""
    import os

    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    port = free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    with FakePX4(port, odometry_hz=30.0) as fake:
        counts: dict[str, int] = {}
        hb = None
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            m = rx.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
            if m.get_type() == "HEARTBEAT":
                hb = m
        assert fake.error is None
    rx.close()
    assert hb is not None and hb.autopilot == 12 and hb.type == 2
    assert mode_name(hb.custom_mode) == "POSCTL" and hb.base_mode & 128  # armed
    assert 55 <= counts["LOCAL_POSITION_NED"] <= 85  # 1.5 s at 50 Hz
    assert counts["ATTITUDE_QUATERNION"] == pytest.approx(counts["LOCAL_POSITION_NED"], abs=3)
    assert 30 <= counts["ODOMETRY"] <= 50


def test_free_udp_port_lies_below_the_ephemeral_range_and_skips_a_taken_port():
    """An ephemeral port can be taken by any socket's first send between the choice and the
    daemon's bind; a port below that range cannot. A port in use is never handed out."""
    import random
    import socket

    from tools.sim.fake_px4 import _ephemeral_ports

    low, _ = _ephemeral_ports()
    ports = [free_udp_port(random.Random(s)) for s in range(20)]
    assert all(10000 <= p < low for p in ports)
    first = free_udp_port(random.Random(7))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", first))
        again = free_udp_port(random.Random(7))
    assert again != first and 10000 <= again < low
