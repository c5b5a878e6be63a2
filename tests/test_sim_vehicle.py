"""The simulated quadrotor: velocity / yaw-rate step responses, tilt with acceleration, odometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from colpred_daemon.geometry import quat_to_rot
from tools.sim.sensing import OdometryNoise
from tools.sim.vehicle import (GRAVITY, Odometry, OdometryParams, Quadrotor, QuadrotorParams,
                               VelocitySetpoint)


def run(q: Quadrotor, sp: VelocitySetpoint, seconds: float, dt: float = 0.01):
    states = []
    for _ in range(int(round(seconds / dt))):
        states.append(q.step(dt, sp))
    return states


def test_hover_stays_put():
    q = Quadrotor(position=(1.0, 2.0, 1.5), yaw=0.3)
    s = run(q, VelocitySetpoint(), 2.0)[-1]
    np.testing.assert_allclose(s.p, [1.0, 2.0, 1.5], atol=1e-9)
    assert s.tilt < 1e-9


def test_forward_velocity_step_first_order_like():
    prm = QuadrotorParams()
    q = Quadrotor(prm)
    states = run(q, VelocitySetpoint(forward=1.5), 4.0)
    v = np.array([s.v[0] for s in states])
    t = np.array([s.t for s in states])
    # converges to the setpoint without overshoot (overdamped velocity + attitude loops)
    assert abs(v[-1] - 1.5) < 1e-3
    assert v.max() <= 1.5 + 1e-6
    # rise: ~63 % within a couple of tau_v (attitude lag + acceleration limit included)
    t63 = t[np.argmax(v >= 0.63 * 1.5)]
    assert prm.tau_v_xy < t63 < prm.tau_v_xy + 0.4
    # no lateral or vertical motion for a pure forward step
    assert max(abs(s.v[1]) for s in states) < 1e-9
    assert max(abs(s.p[2] - 1.0) for s in states) < 1e-3


def test_acceleration_limited():
    prm = QuadrotorParams(acc_max_xy=2.0)
    q = Quadrotor(prm)
    states = run(q, VelocitySetpoint(forward=5.0), 1.0, dt=0.004)
    assert max(np.hypot(s.a[0], s.a[1]) for s in states) <= 2.0 + 1e-6


def test_tilt_follows_acceleration():
    q = Quadrotor()
    states = run(q, VelocitySetpoint(forward=2.0), 0.5)
    s = states[20]  # 0.2 s in: accelerating forward
    assert s.a[0] > 1.0
    assert s.pitch > 0.0  # FLU: positive pitch = nose down = thrust tilted forward
    # thrust direction (body z) explains the horizontal acceleration: tan(tilt) ~ a / g
    bz = quat_to_rot(s.q)[:, 2]
    assert math.degrees(math.atan2(bz[0], bz[2])) == pytest.approx(
        math.degrees(math.atan2(s.a[0], GRAVITY + s.a[2])), abs=0.5)
    # decelerating tilts the other way
    states = run(q, VelocitySetpoint(forward=0.0), 0.3)
    assert states[-1].pitch < 0.0


def test_lateral_step_rolls_and_heading_frame():
    q = Quadrotor(yaw=math.pi / 2)  # facing +y (north in ENU)
    states = run(q, VelocitySetpoint(right=1.0), 3.0)
    s = states[-1]
    # "right" of a vehicle facing +y is +x
    np.testing.assert_allclose(s.v, [1.0, 0.0, 0.0], atol=1e-2)
    assert states[15].roll > 0.0  # FLU: positive roll tilts thrust toward -y_B = right


def test_yaw_rate_step_frd_sense_and_limit():
    prm = QuadrotorParams()
    q = Quadrotor(prm)
    states = run(q, VelocitySetpoint(yaw_rate=0.5), 2.0)  # FRD: positive = turn right (clockwise)
    assert states[-1].yaw_rate == pytest.approx(-0.5, abs=1e-3)
    assert states[-1].yaw < -0.7
    t = np.array([s.t for s in states])
    r = np.array([-s.yaw_rate for s in states])
    t63 = t[np.argmax(r >= 0.63 * 0.5)]
    assert t63 == pytest.approx(prm.tau_yaw, abs=0.03)
    q2 = Quadrotor(prm)
    s = run(q2, VelocitySetpoint(yaw_rate=10.0), 2.0)[-1]
    assert abs(s.yaw_rate) == pytest.approx(prm.yaw_rate_max, rel=1e-4)
    assert abs(s.yaw_rate) <= prm.yaw_rate_max


def test_vertical_and_setpoint_clamps():
    prm = QuadrotorParams(vel_max_xy=2.0, vel_max_up=1.0)
    q = Quadrotor(prm)
    s = run(q, VelocitySetpoint(forward=10.0, down=-10.0), 5.0)[-1]
    assert s.v[0] == pytest.approx(2.0, abs=1e-3)
    assert s.v[2] == pytest.approx(1.0, abs=1e-3)


def test_non_finite_setpoint_is_hover_and_bad_params_rejected():
    q = Quadrotor()
    s = run(q, VelocitySetpoint(forward=float("nan")), 1.0)[-1]
    assert np.all(np.isfinite(s.p)) and np.allclose(s.v, 0.0)
    with pytest.raises(ValueError, match="tau_att"):
        Quadrotor(QuadrotorParams(tau_att=0.0))
    with pytest.raises(ValueError, match="dt"):
        q.step(-1.0)


def test_step_is_independent_of_call_granularity():
    a, b = Quadrotor(), Quadrotor()
    sp = VelocitySetpoint(forward=1.0, right=0.3, yaw_rate=0.2)
    for _ in range(100):
        a.step(0.008, sp)
    for _ in range(200):
        b.step(0.004, sp)
    np.testing.assert_allclose(a.state().p, b.state().p, atol=1e-12)


def test_odometry_rate_noise_and_seed():
    q = Quadrotor()
    odo = Odometry(OdometryParams(rate_hz=50.0))
    n = 0
    for _ in range(100):  # 1 s at 100 Hz
        s = q.step(0.01, VelocitySetpoint(forward=1.0))
        if odo.due(s.t):
            smp = odo.sample(s)
            n += 1
            np.testing.assert_array_equal(smp.p, s.p)  # noise-free by default
    assert n == 50

    def noisy(seed: int) -> np.ndarray:
        q = Quadrotor()
        odo = Odometry(OdometryParams(effects=(OdometryNoise(pos_std=0.01, vel_std=0.02, att_std=0.01),),
                                      seed=seed))
        return np.array([odo.sample(q.step(0.02, VelocitySetpoint(1.0))).p for _ in range(50)])

    a, b, c = noisy(1), noisy(1), noisy(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    true = np.array([Quadrotor().step(0.02 * (k + 1), VelocitySetpoint(1.0)).p for k in range(1)])
    assert np.std(a[:, 1]) == pytest.approx(0.01, rel=0.5)
    assert true.shape == (1, 3)
