"""The paper's non-holonomic model, eqs. (1)-(3), in CasADi (for the OCP) and numpy (for tests/sim).

State x = [p (3), q (4), v_x] in R^8 with p = W_p_B (ENU, z up), q = W_q_B (Hamilton, [w,x,y,z]),
v_x the forward speed along the body x axis (FLU: x is forward; the paper's "[0 0 v_x]" names the
same forward axis in its own body convention). Input u = [a_x, omega_y, omega_z] (body rates).

    p_dot   = R(q) [v_x, 0, 0]^T
    q_dot   = 1/2 q (x) [0, 0, omega_y, omega_z]
    v_x_dot = a_x

Discretisation: classic RK4 with ``steps`` sub-steps per shooting interval (acados ERK with 4
stages is the same scheme, so both backends integrate identically).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..geometry import quat_from_axis_angle, quat_mul, quat_to_euler, quat_to_rot

NX = 8
NU = 3
P = slice(0, 3)
Q = slice(3, 7)
V = 7
U_ACCEL, U_PITCH_RATE, U_YAW_RATE = 0, 1, 2


def ca_quat_to_rot(q: ca.SX) -> ca.SX:
    """W_R_B from a (not necessarily renormalised) quaternion, same formula as geometry.quat_to_rot."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def ca_quat_mul(q1: ca.SX, q2: ca.SX) -> ca.SX:
    w1, x1, y1, z1 = q1[0], q1[1], q1[2], q1[3]
    w2, x2, y2, z2 = q2[0], q2[1], q2[2], q2[3]
    return ca.vertcat(
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def ca_dynamics(x: ca.SX, u: ca.SX) -> ca.SX:
    """Continuous-time x_dot = f(x, u), eq. (3)."""
    q = x[Q]
    rot = ca_quat_to_rot(q)
    p_dot = rot[:, 0] * x[V]
    q_dot = 0.5 * ca_quat_mul(q, ca.vertcat(0, 0, u[U_PITCH_RATE], u[U_YAW_RATE]))
    return ca.vertcat(p_dot, q_dot, u[U_ACCEL])


def ca_world_velocity(x: ca.SX) -> ca.SX:
    """W-frame velocity R(q) [v_x, 0, 0]^T (an output of the least-squares cost)."""
    return ca_quat_to_rot(x[Q])[:, 0] * x[V]


def ca_rk4(x: ca.SX, u: ca.SX, dt: float, steps: int) -> ca.SX:
    """x_{k+1} = F(x_k, u_k): RK4 with ``steps`` equal sub-steps over ``dt``."""
    h = dt / steps
    for _ in range(steps):
        k1 = ca_dynamics(x, u)
        k2 = ca_dynamics(x + h / 2 * k1, u)
        k3 = ca_dynamics(x + h / 2 * k2, u)
        k4 = ca_dynamics(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


# -- numpy ------------------------------------------------------------------------------------

def dynamics(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    q = x[Q]
    p_dot = quat_to_rot(q)[:, 0] * x[V]
    q_dot = 0.5 * quat_mul(q, np.array([0.0, 0.0, u[U_PITCH_RATE], u[U_YAW_RATE]]))
    return np.concatenate([p_dot, q_dot, [u[U_ACCEL]]])


def rk4(x: np.ndarray, u: np.ndarray, dt: float, steps: int = 1) -> np.ndarray:
    """Numpy twin of :func:`ca_rk4` (the closed-loop plant of benchmarks and tests)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    h = dt / steps
    for _ in range(steps):
        k1 = dynamics(x, u)
        k2 = dynamics(x + h / 2 * k1, u)
        k3 = dynamics(x + h / 2 * k2, u)
        k4 = dynamics(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def rollout(x0: np.ndarray, u_seq: np.ndarray, dt: float, steps: int = 1) -> np.ndarray:
    """States (len(u_seq) + 1, 8) obtained by applying each u for dt."""
    xs = [np.asarray(x0, dtype=float)]
    for u in u_seq:
        xs.append(rk4(xs[-1], u, dt, steps))
    return np.array(xs)


def rotate_body(q: np.ndarray, omega_y: float, omega_z: float, t: float) -> np.ndarray:
    """q (x) exp(t/2 [0, 0, w_y, w_z]): the attitude after t seconds of constant body rates."""
    w = np.array([0.0, omega_y, omega_z])
    n = float(np.linalg.norm(w))
    if n * t < 1e-12:
        return np.asarray(q, dtype=float)
    return quat_mul(q, quat_from_axis_angle(w / n, n * t))


def state_from_odometry(p: np.ndarray, q: np.ndarray, v_world: np.ndarray,
                        min_speed: float = 0.2) -> np.ndarray:
    """NMPC state from an odometry sample (W = ENU).

    The model's attitude is the *motion* frame (camera looks where the vehicle goes), not the
    physical tilt of a multirotor (which pitches and rolls to accelerate). We keep the odometry
    yaw, take the pitch as minus the flight-path angle when moving faster than ``min_speed``
    (nose-down positive about FLU y, so climbing = negative pitch), zero roll, and
    v_x = max(0, v . forward).
    """
    _, _, yaw = quat_to_euler(np.asarray(q, dtype=float))
    v = np.asarray(v_world, dtype=float)
    v_h = math.hypot(v[0], v[1])
    pitch = -math.atan2(v[2], v_h) if math.hypot(v_h, v[2]) > min_speed else 0.0
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    forward = np.array([cy * cp, sy * cp, -sp])
    q_m = quat_mul(quat_from_axis_angle([0, 0, 1], yaw), quat_from_axis_angle([0, 1, 0], pitch))
    return np.concatenate([np.asarray(p, dtype=float), q_m, [max(0.0, float(v @ forward))]])
