"""Simulated quadrotor behind the fake PX4: velocity-body + yaw-rate setpoints -> pose.

What it models (and why), in the spirit of PX4's multicopter velocity control:

* The setpoint is PX4's ``MAV_FRAME_BODY_NED`` velocity: forward/right/down in the *heading*
  frame (PX4 rotates body-frame velocity setpoints by yaw only) plus a yaw rate about "down"
  (FRD sense: positive turns right). Internally everything is W = ENU / B = FLU.
* Velocity loop: a first-order response ``a_cmd = (v_sp - v) / tau_v`` with horizontal and
  vertical acceleration limits (PX4's MPC_ACC_HOR_MAX / MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX) and
  velocity-setpoint limits (MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_*).
* Attitude: the thrust direction needed for ``a_cmd`` gives desired roll/pitch (limited to a
  maximum tilt, MPC_TILTMAX_AIR); the actual roll/pitch follow through a first-order attitude
  response ``tau_att``, and the *actual* acceleration comes from the actual thrust direction. So the
  body (and the camera bolted to it) tilts with the acceleration, with the attitude lag in front of
  the translational response, as on a real multicopter.
* Yaw: the yaw rate follows its setpoint through a first-order response with rate and
  acceleration limits (MC_YAWRATE_MAX).
* Optional linear drag (disturbance the velocity loop has to fight, off by default).

:class:`Odometry` samples the state at a fixed rate (PX4 ODOMETRY / LOCAL_POSITION_NED ~ 30-50 Hz)
through its parts (:mod:`tools.sim.sensing`: seeded white noise, a seeded random-walk drift of
position and yaw, VIO-like).

Scalar state in plain Python floats: the model is stepped ~250 times per simulated second in
batches, so numpy per-step overhead would dominate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from colpred_daemon.geometry import Pose, quat_from_euler, quat_to_rot

from .sensing import Estimate, OdometryEffect

GRAVITY = 9.81


class BodyVelocitySetpoint(Protocol):
    """What the vehicle accepts: PX4 velocity-body (FRD, m/s) + yaw rate (rad/s, about down)."""

    forward: float
    right: float
    down: float
    yaw_rate: float


@dataclass(frozen=True)
class VelocitySetpoint:
    """A concrete :class:`BodyVelocitySetpoint` (the NMPC's ``ControlCommand`` also fits)."""

    forward: float = 0.0
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0


HOVER = VelocitySetpoint()


@dataclass(frozen=True)
class QuadrotorParams:
    """Response times (s), limits (SI) of the closed-loop vehicle; LMF-like defaults."""

    tau_v_xy: float = 0.35  # horizontal velocity loop time constant
    tau_v_z: float = 0.40  # vertical velocity loop time constant
    acc_max_xy: float = 4.0  # m/s^2 (PX4 MPC_ACC_HOR_MAX-like)
    acc_max_up: float = 3.0
    acc_max_down: float = 2.0
    vel_max_xy: float = 5.0  # setpoints are clamped like PX4 does (MPC_XY_VEL_MAX)
    vel_max_up: float = 2.0
    vel_max_down: float = 1.5
    tilt_max: float = math.radians(35.0)  # MPC_TILTMAX_AIR
    tau_att: float = 0.08  # roll/pitch response to the desired tilt
    tau_yaw: float = 0.15  # yaw-rate response
    yaw_rate_max: float = math.radians(120.0)  # MC_YAWRATE_MAX
    yaw_acc_max: float = math.radians(600.0)
    drag: float = 0.0  # linear drag 1/s (a = ... - drag * v), uncompensated disturbance
    max_substep: float = 0.004  # integration step bound (s)

    def validate(self) -> None:
        for name in ("tau_v_xy", "tau_v_z", "tau_att", "tau_yaw", "acc_max_xy", "acc_max_up",
                     "acc_max_down", "vel_max_xy", "vel_max_up", "vel_max_down", "yaw_rate_max",
                     "yaw_acc_max", "max_substep"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"vehicle {name} must be a positive number, got {v}")
        if not 0 < self.tilt_max < math.pi / 2:
            raise ValueError(f"vehicle tilt_max must be in (0, pi/2), got {self.tilt_max}")
        if not (math.isfinite(self.drag) and self.drag >= 0):
            raise ValueError(f"vehicle drag must be >= 0, got {self.drag}")


@dataclass(frozen=True)
class VehicleState:
    """True state: W = ENU, B = FLU. ``q`` = W_q_B; ``v`` world velocity; ``a`` world accel."""

    t: float
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    roll: float
    pitch: float
    yaw: float
    yaw_rate: float  # rad/s about z up (FLU sense)

    @property
    def pose(self) -> Pose:
        """W_T_B."""
        return Pose(self.p.copy(), self.q.copy())

    @property
    def v_body(self) -> np.ndarray:
        """Velocity in B (FLU)."""
        return quat_to_rot(self.q).T @ self.v

    @property
    def tilt(self) -> float:
        """Angle between the body z axis and the vertical (rad)."""
        return math.acos(max(-1.0, min(1.0, math.cos(self.roll) * math.cos(self.pitch))))


class Quadrotor:
    """Closed-loop multicopter (velocity controller included) integrated on simulated time.

    ``step(dt, setpoint)`` holds the setpoint for ``dt`` seconds and returns the new state; this
    is the ``VehicleModel`` plugged into :mod:`tools.sim.fake_px4` and used by the lockstep loop.
    """

    def __init__(
        self,
        params: QuadrotorParams | None = None,
        position: Any = (0.0, 0.0, 1.0),
        yaw: float = 0.0,
        t0: float = 0.0,
    ) -> None:
        self.params = params or QuadrotorParams()
        self.params.validate()
        p = [float(x) for x in np.asarray(position, dtype=float).reshape(3)]
        if not all(math.isfinite(x) for x in p) or not math.isfinite(yaw):
            raise ValueError(f"vehicle initial position/yaw must be finite, got {p}, {yaw}")
        self.t = float(t0)
        self._p = p
        self._v = [0.0, 0.0, 0.0]
        self._a = [0.0, 0.0, 0.0]
        self._roll = 0.0
        self._pitch = 0.0
        self._yaw = float(yaw)
        self._r = 0.0  # yaw rate, FLU sense (about z up)

    # -- the VehicleModel interface ------------------------------------------------------------
    def step(self, dt: float, setpoint: BodyVelocitySetpoint | None = None) -> VehicleState:
        """Advance ``dt`` s holding ``setpoint`` (None = hover in place, zero velocity)."""
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"vehicle step dt must be finite and >= 0, got {dt}")
        sp = setpoint if setpoint is not None else HOVER
        fwd, right, down, yr = (float(sp.forward), float(sp.right), float(sp.down),
                                float(sp.yaw_rate))
        if not all(math.isfinite(x) for x in (fwd, right, down, yr)):
            # PX4 ignores a non-finite setpoint; the safest equivalent here is hover.
            fwd = right = down = yr = 0.0
        n = max(1, int(math.ceil(dt / self.params.max_substep - 1e-9)))
        h = dt / n
        for _ in range(n):
            self._substep(h, fwd, right, down, yr)
        return self.state()

    def state(self) -> VehicleState:
        q = quat_from_euler(self._roll, self._pitch, self._yaw)
        return VehicleState(
            t=self.t,
            p=np.array(self._p),
            q=q,
            v=np.array(self._v),
            a=np.array(self._a),
            roll=self._roll,
            pitch=self._pitch,
            yaw=self._yaw,
            yaw_rate=self._r,
        )

    # -- dynamics ---------------------------------------------------------------------------------
    def _substep(self, h: float, fwd: float, right: float, down: float, yr_frd: float) -> None:
        pr = self.params
        cy, sy = math.cos(self._yaw), math.sin(self._yaw)
        # Setpoint in the heading frame, FRD -> FLU, clamped like PX4, then rotated by yaw.
        vf, vl, vu = fwd, -right, -down
        nh = math.hypot(vf, vl)
        if nh > pr.vel_max_xy:
            vf, vl = vf * pr.vel_max_xy / nh, vl * pr.vel_max_xy / nh
        vu = min(max(vu, -pr.vel_max_down), pr.vel_max_up)
        vsx, vsy = cy * vf - sy * vl, sy * vf + cy * vl

        vx, vy, vz = self._v
        # Velocity loop: first-order, acceleration-limited.
        ax = (vsx - vx) / pr.tau_v_xy
        ay = (vsy - vy) / pr.tau_v_xy
        na = math.hypot(ax, ay)
        if na > pr.acc_max_xy:
            ax, ay = ax * pr.acc_max_xy / na, ay * pr.acc_max_xy / na
        az = min(max((vu - vz) / pr.tau_v_z, -pr.acc_max_down), pr.acc_max_up)

        # Desired thrust direction in the heading frame, tilt-limited.
        hf, hl = cy * ax + sy * ay, -sy * ax + cy * ay
        fz = az + GRAVITY
        horiz = math.hypot(hf, hl)
        max_h = fz * math.tan(pr.tilt_max)
        if horiz > max_h:  # PX4 keeps altitude priority: scale the horizontal part down
            hf, hl = hf * max_h / horiz, hl * max_h / horiz
        norm = math.sqrt(hf * hf + hl * hl + fz * fz)
        bx, by = hf / norm, hl / norm
        # body z in heading frame for Z-Y-X Euler: [cos(roll) sin(pitch), -sin(roll), c c].
        roll_d = math.asin(max(-1.0, min(1.0, -by)))
        pitch_d = math.asin(max(-1.0, min(1.0, bx / max(math.cos(roll_d), 1e-9))))
        k_att = 1.0 - math.exp(-h / pr.tau_att)  # exact discretization of the first order
        self._roll += (roll_d - self._roll) * k_att
        self._pitch += (pitch_d - self._pitch) * k_att

        # Yaw rate: first-order with rate and angular-acceleration limits (FRD -> FLU sense).
        r_sp = min(max(-yr_frd, -pr.yaw_rate_max), pr.yaw_rate_max)
        dr = (r_sp - self._r) * (1.0 - math.exp(-h / pr.tau_yaw))
        dr = min(max(dr, -pr.yaw_acc_max * h), pr.yaw_acc_max * h)
        self._r += dr

        # Actual acceleration from the actual attitude; collective thrust keeps the vertical loop.
        cr, sr = math.cos(self._roll), math.sin(self._roll)
        cp, sp_ = math.cos(self._pitch), math.sin(self._pitch)
        bzf, bzl, bzu = cr * sp_, -sr, cr * cp
        thrust = min(max(fz / max(bzu, 0.2), 0.0), 2.5 * GRAVITY)
        a_f, a_l = thrust * bzf, thrust * bzl
        a_x = cy * a_f - sy * a_l - pr.drag * vx
        a_y = sy * a_f + cy * a_l - pr.drag * vy
        a_z = thrust * bzu - GRAVITY - pr.drag * vz

        # Semi-implicit Euler.
        vx, vy, vz = vx + a_x * h, vy + a_y * h, vz + a_z * h
        self._p[0] += vx * h
        self._p[1] += vy * h
        self._p[2] += vz * h
        self._v = [vx, vy, vz]
        self._a = [a_x, a_y, a_z]
        self._yaw = math.remainder(self._yaw + self._r * h, math.tau)
        self.t += h


@dataclass(frozen=True)
class OdometryParams:
    """Odometry stream: rate (Hz), its parts (:mod:`tools.sim.sensing`: white noise, drift) in the
    order they act, and the seed of their noise."""

    rate_hz: float = 50.0
    effects: tuple[OdometryEffect, ...] = ()
    seed: int = 0

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"odometry rate_hz must be > 0, got {self.rate_hz}")
        for e in self.effects:
            if not isinstance(e, OdometryEffect):
                raise ValueError(f"odometry effects must be tools.sim.sensing parts, got {e!r}")
            e.validate()


@dataclass(frozen=True)
class OdometrySample:
    """What the autopilot reports: estimated pose W_T_B, world velocity, body rates (FLU)."""

    t: float
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    yaw_rate: float

    @property
    def pose(self) -> Pose:
        return Pose(self.p.copy(), self.q.copy())

    @property
    def v_body(self) -> np.ndarray:
        return quat_to_rot(self.q).T @ self.v

    def nmpc_state(self) -> np.ndarray:
        """The paper's x = [p, q, v_x] (v_x = forward body speed)."""
        return np.concatenate([self.p, self.q, [float(self.v_body[0])]])


@dataclass
class Odometry:
    """Samples a :class:`VehicleState` at ``rate_hz`` through its parts; seeded (same seed, same
    samples). The sample is stamped with the state's time, as an autopilot stamps its estimate."""

    params: OdometryParams = field(default_factory=OdometryParams)
    _rng: np.random.Generator = field(init=False, repr=False)
    _memory: list[dict] = field(init=False, repr=False)
    _next_t: float | None = field(init=False, default=None, repr=False)
    _last_t: float | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        self.params.validate()
        self._rng = np.random.default_rng(self.params.seed)
        self._memory = [{} for _ in self.params.effects]

    @property
    def period(self) -> float:
        return 1.0 / self.params.rate_hz

    def due(self, t: float) -> bool:
        """True when a sample is due at time ``t`` (first call: immediately)."""
        return self._next_t is None or t >= self._next_t - 1e-9

    def sample(self, s: VehicleState) -> OdometrySample:
        if self._next_t is None:
            self._next_t = s.t
        self._next_t += self.period
        if not self.params.effects:
            return OdometrySample(s.t, s.p.copy(), s.q.copy(), s.v.copy(), s.yaw_rate)
        dt = 0.0 if self._last_t is None else max(0.0, s.t - self._last_t)
        self._last_t = s.t
        est = Estimate(s.p.copy(), s.v.copy(), s.roll, s.pitch, s.yaw, s.yaw_rate)
        for e, memory in zip(self.params.effects, self._memory):
            e.apply(est, dt, self._rng, memory)
        q = quat_from_euler(est.roll, est.pitch, est.yaw)
        return OdometrySample(s.t, est.p, q, est.v, est.yaw_rate)


def with_seed(params: OdometryParams, seed: int) -> OdometryParams:
    return replace(params, seed=int(seed))
