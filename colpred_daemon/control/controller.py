"""NeuralNMPC: the collision predictor as a constraint of a receding-horizon controller.

    ctrl = NeuralNMPC.from_config(cfg, model, mount)   # builds or loads the cached solver
    ctrl.set_image(z, W_T_C0)                           # latent + camera pose at capture
    ctrl.set_odometry(p, q, v)                          # or set_state(x), x = [p, q, v_x]
    ctrl.set_goal(p_goal, speed)
    cmd = ctrl.step()                                   # never raises

Behaviour
* Before the first image (or without a state or goal) the controller HOLDS: zero velocity,
  status "no_image_hold" ("no_state" / "no_goal"). Avoidance is thus never off while moving.
* A new image, a new goal or toggling avoidance change solver *parameters* only: no rebuild.
* Solver failure or a non-finite solution: zero-velocity command, status "solver_failed". The
  next step starts from the last good solution (a first failure) or from a cold guess (a second
  failure in a row), with the solver's multipliers and QP memory cleared either way.
* Bad input (non-finite state/latent/goal, quaternion norm off by > 1e-3, wrong sizes): the
  ``set_*`` call does not raise; it is rejected, and ``step()`` returns a zero command with status
  "invalid_input" and a message until a valid value of that kind arrives. Construction errors
  (unknown backend, head not fitting the config) raise ValueError with a one-line message.

Setpoint mapping (NMPC solution -> PX4 velocity-body + yaw-rate setpoint)
  PX4 takes a velocity in its body frame FRD (forward, right, down; rotated by the current yaw
  only) and a yaw rate about "down". The model applies u_0 = [a_x, w_y, w_z] over the whole first
  interval, so we command the model's state a short ``setpoint_lookahead_s`` (tau) ahead:
    v     = clip(v_x0 + a_x0 * tau, 0, v_max)        # speed along the body x axis
    q_tau = q_0 (x) exp(tau/2 [0, 0, w_y0, w_z0])      # attitude after tau of constant rates
    d     = R(q_tau) e_x                               # unit flight direction in W (ENU)
    forward = v * |d_xy| cos(lead),  right = -v * |d_xy| sin(lead),  down = -v * d_z
    lead  = heading of d_xy - current yaw      (setpoint_lateral_lead; else lead = 0, right = 0)
    yaw_rate = -(w_y0 sin(roll) + w_z0 cos(roll)) / cos(pitch)   # Euler yaw rate, sign: ENU
                                                                  # z-up -> FRD/NED z-down
  Why not a node: node 0 is the measurement itself (commanding v_x0 means "no acceleration",
  so the vehicle would never speed up or brake), and node 1 is 0.4 s = 40 control periods ahead
  (commanding it would over-accelerate). tau about the autopilot velocity-loop time constant turns
  the planned acceleration into the velocity error the loop needs to realise it; at 100 Hz the
  next step corrects with fresh state. Heading changes are commanded through the yaw rate; the
  lead (about w_z tau) is what the same first-order loop needs to turn the *velocity* with the
  heading: without it the velocity lags the heading by ~w_z tau in every turn, the vehicle slides
  outward of the plan, and at 3 m/s even the exact-geometry oracle grazed pillars (8/20 corridor
  tuning episodes without the lead, 20/20 with it). So the camera keeps looking where the
  vehicle goes because the velocity follows the heading, not because right = 0.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry import CameraMount, Pose
from ..geometry.frames import QUAT_NORM_TOL
from ..perception.head import HeadWeights
from ..perception.profile import DepthProfile
from .backend import SolveResult, SolverBackend
from .config import NMPCConfig
from .dynamics import NU, NX, P, Q, U_ACCEL, U_PITCH_RATE, U_YAW_RATE, V, state_from_odometry
from .heads import CollisionHead, NetworkHead
from .ocp import (OcpDescription, build_ocp, range_limited, sensing_range, shifted_guess,
                  velocity_reference)


@dataclass
class ControlCommand:
    status: str
    ok: bool
    forward: float = 0.0   # m/s, PX4 body FRD (yaw-rotated) velocity setpoint
    right: float = 0.0
    down: float = 0.0
    yaw_rate: float = 0.0  # rad/s about "down" (FRD/NED convention)
    x_horizon: np.ndarray = field(default_factory=lambda: np.zeros((0, NX)))
    u_horizon: np.ndarray = field(default_factory=lambda: np.zeros((0, NU)))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))  # sigmoid(logit) per node
    solve_time_s: float = 0.0
    message: str = ""
    logits: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def velocity_frd(self) -> np.ndarray:
        return np.array([self.forward, self.right, self.down])


def _head_from_model(model: object, cfg: NMPCConfig) -> CollisionHead:
    weights = getattr(model, "head", None)
    if isinstance(weights, HeadWeights):  # a LoadedModel (perception.model_file)
        radius = float(getattr(model, "drone_radius", 0.0) or 0.0)
        if radius > 0 and abs(radius - cfg.drone_radius) > 1e-6:
            raise ValueError(f"model drone_radius {radius} m does not fit nmpc.drone_radius "
                             f"{cfg.drone_radius} m (labels were inflated by the model's radius)")
        n_z = int(getattr(model, "n_z", weights.n_z))
        if n_z != weights.n_z:
            raise ValueError(f"model n_z {n_z} does not match its head ({weights.n_z} latent inputs)")
        return NetworkHead(weights, model.camera)
    if isinstance(model, CollisionHead):
        return model
    raise ValueError(f"model must be a LoadedModel or a CollisionHead, got {type(model).__name__}")


def make_backend(ocp: OcpDescription, cache_root: str | None = None) -> SolverBackend:
    if ocp.cfg.backend == "acados":
        from .acados_backend import AcadosBackend

        return AcadosBackend(ocp, cache_root=cache_root)
    if ocp.cfg.backend == "casadi":
        from .casadi_backend import CasadiBackend

        return CasadiBackend(ocp)
    raise ValueError(f"unknown NMPC backend {ocp.cfg.backend!r} (expected acados or casadi)")


def stopping_distance(cfg: NMPCConfig, v: float) -> float:
    """Distance flown from speed ``v`` before the vehicle is at rest: the velocity loop's lag
    (``setpoint_lookahead_s``), braking at ``accel_min``, and ``stopping_margin_m``."""
    v = max(v, 0.0)
    return v * cfg.setpoint_lookahead_s + v * v / (2.0 * -cfg.accel_min) + cfg.stopping_margin_m


def stopping_tail_weights(cfg: NMPCConfig, v0: float, plan_p: np.ndarray | None) -> np.ndarray:
    """The ``avoid`` weight of nodes 1..N: 1 up to the stopping point, ``stopping_tail_weight`` after.

    A node's distance is the path length along the last good plan's positions ``plan_p``
    ((N + 1) x 3, where the current plan starts from); without one, the current speed times the
    node's time.
    """
    if plan_p is not None and len(plan_p) == cfg.nodes + 1:
        s = np.cumsum(np.linalg.norm(np.diff(np.asarray(plan_p, dtype=float), axis=0), axis=1))
    else:
        s = max(v0, 0.0) * cfg.dt * np.arange(1, cfg.nodes + 1)
    return np.where(s > stopping_distance(cfg, v0), cfg.stopping_tail_weight, 1.0)


@dataclass(frozen=True)
class ImageField:
    """One image's collision field, frozen: its code and camera pose (W_T_C0), the head and the
    range limit. The logits are the OCP's for that image; nothing here changes when the next
    image arrives, so it may be queried on another thread (the guidance layer's field rays)."""

    head: CollisionHead
    theta: np.ndarray
    c0: Pose
    c0_rot: np.ndarray
    z_limit: float
    profile: DepthProfile | None = None  # the frame's horizon profile (guidance field: depth)

    def logits(self, p_cam_w: np.ndarray) -> np.ndarray:
        """Head logits of camera positions (K, 3) in W, as the OCP judges its nodes."""
        pts = np.asarray(p_cam_w, dtype=float).reshape(-1, 3)
        p_c0 = (pts - self.c0.p) @ self.c0_rot
        if self.z_limit > 0:
            p_c0 = range_limited(p_c0, self.z_limit)
        return self.head.logit_np(p_c0, self.c0.p, self.c0_rot, self.theta)


class NeuralNMPC:
    def __init__(self, cfg: NMPCConfig, head: CollisionHead, mount: CameraMount,
                 cache_root: str | None = None) -> None:
        cfg.validate()
        cfg = cfg.resolved()
        self.cfg = cfg
        self.head = head
        self.mount = mount
        t0 = time.perf_counter()
        self.ocp = build_ocp(cfg, head, mount)
        self.backend = make_backend(self.ocp, cache_root)
        self.start_s = time.perf_counter() - t0
        n = cfg.nodes
        self.n_nodes = n
        lay = self.ocp.layout
        self._params = np.zeros((n + 1, lay.n))
        self._b_p_c = np.asarray(mount.position, dtype=float)
        self._z_limit = sensing_range(cfg, head)
        self.forget_inputs()
        # The last solution that passed, to re-seed the solver after a failed solve (see _step).
        self._last_good: tuple[np.ndarray, np.ndarray] | None = None
        self._failures = 0

    @staticmethod
    def from_config(cfg: NMPCConfig, model: object, mount: CameraMount | None = None,
                    cache_root: str | None = None) -> "NeuralNMPC":
        """``model``: a perception LoadedModel (network head) or any CollisionHead."""
        cfg.validate()
        return NeuralNMPC(cfg, _head_from_model(model, cfg), mount or CameraMount(), cache_root)

    # -- inputs (never raise; rejected values are reported by step()) -------------------------
    def set_image(self, z: np.ndarray, camera_pose: Pose,
                  profile: DepthProfile | None = None) -> bool:
        """The latent of a new image and its camera pose at capture (W_T_C0); ``profile``: the
        frame's horizon profile, kept for the guidance layer's depth field (not used by the OCP)."""
        try:
            theta = self.head.params(z)
            cp = np.asarray(camera_pose.p, dtype=float).reshape(3)
            cq = np.asarray(camera_pose.q, dtype=float).reshape(4)
            if not (np.all(np.isfinite(cp)) and np.all(np.isfinite(cq))):
                raise ValueError("camera pose contains non-finite values")
            if abs(float(np.linalg.norm(cq)) - 1.0) > QUAT_NORM_TOL:
                raise ValueError(f"camera pose quaternion norm {np.linalg.norm(cq):.6f} is not 1")
        except (ValueError, TypeError, AttributeError) as e:
            self._errors["image"] = f"image rejected: {e}"
            return False
        self._theta = theta
        # A preparation (split RTI) was linearised with the previous image: the next step runs a
        # full iteration, so the first command after a new image is computed with it.
        discard = getattr(self.backend, "discard_preparation", None)
        if discard is not None:
            discard()
        self._c0 = Pose(cp, cq / np.linalg.norm(cq))
        self._c0_rot = self._c0.rot
        # The image part of every node's parameter row, packed once per image.
        self._params[:] = self.ocp.layout.pack(theta, self._c0, np.zeros(3), 0.0, 0.0)
        self._profile = profile
        self._errors.pop("image", None)
        return True

    def set_state(self, x: np.ndarray) -> bool:
        try:
            x = np.asarray(x, dtype=float).reshape(-1)
            if x.shape != (NX,):
                raise ValueError(f"state must have {NX} values [p, q, v_x], got {x.size}")
            if not np.all(np.isfinite(x)):
                raise ValueError("state contains non-finite values")
            n = float(np.linalg.norm(x[Q]))
            if abs(n - 1.0) > QUAT_NORM_TOL:
                raise ValueError(f"state quaternion norm {n:.6f} is not 1 (tolerance {QUAT_NORM_TOL})")
        except (ValueError, TypeError) as e:
            self._errors["state"] = f"state rejected: {e}"
            return False
        x = x.copy()
        x[Q] /= n
        self._x = x
        self._errors.pop("state", None)
        return True

    def set_odometry(self, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> bool:
        """The state from an odometry sample: position and velocity in W (ENU), the *body*
        attitude W_q_B (FLU, tilt included). The model's attitude is the motion frame
        (dynamics.state_from_odometry): with the physical tilt (~10 deg nose-down to accelerate)
        the model would predict, and the setpoint mapping command, a descent."""
        try:
            q = np.asarray(q, dtype=float).reshape(-1)
            if q.shape != (4,) or not np.all(np.isfinite(q)):
                raise ValueError(f"odometry attitude must be 4 finite numbers, got {q.tolist()}")
            n = float(np.linalg.norm(q))
            if abs(n - 1.0) > QUAT_NORM_TOL:
                raise ValueError(f"odometry quaternion norm {n:.6f} is not 1 (tolerance {QUAT_NORM_TOL})")
            x = state_from_odometry(np.asarray(p, dtype=float).reshape(3), q / n,
                                    np.asarray(v, dtype=float).reshape(3))
        except (ValueError, TypeError) as e:
            self._errors["state"] = f"state rejected: {e}"
            return False
        return self.set_state(x)

    def set_goal(self, p_goal: np.ndarray, speed: float | None = None) -> bool:
        try:
            g = np.asarray(p_goal, dtype=float).reshape(-1)
            if g.shape != (3,) or not np.all(np.isfinite(g)):
                raise ValueError(f"goal must be 3 finite numbers, got {g.tolist()}")
            s = self.cfg.speed if speed is None else float(speed)
            if not (math.isfinite(s) and 0.0 <= s <= self.cfg.v_max):
                raise ValueError(f"speed must be in [0, {self.cfg.v_max}] m/s, got {speed}")
        except (ValueError, TypeError) as e:
            self._errors["goal"] = f"goal rejected: {e}"
            return False
        self._goal, self._speed = g, s
        self._z_start = float(self._x[2]) if self._x is not None else float(g[2])
        self._errors.pop("goal", None)
        return True

    def set_avoidance(self, on: bool) -> None:
        self._avoid = bool(on)

    @property
    def avoidance(self) -> bool:
        return self._avoid

    def reset(self) -> None:
        """Forget the warm start."""
        self.backend.reset()
        self._last_good = None
        self._failures = 0

    def forget_inputs(self) -> None:
        """Forget the image, state, goal and rejected inputs: the controller then holds
        (``no_state``, ``no_goal``, ``no_image_hold``) until each is set again, as a new one
        would. For reusing one solver over several flights (the simulator's episodes): without
        it, a new flight's first steps would fly the last flight's image."""
        self._params[:] = 0.0
        self._x: np.ndarray | None = None
        self._goal: np.ndarray | None = None
        self._z_start = 0.0
        self._speed = self.cfg.speed
        self._theta: np.ndarray | None = None
        self._c0: Pose | None = None
        self._c0_rot = np.eye(3)
        self._profile: DepthProfile | None = None
        self._avoid = self.cfg.avoidance
        self._errors: dict[str, str] = {}

    def _recover(self, x0: np.ndarray) -> None:
        """After a failed solve: re-seed from the last good solution (first failure), else cold.

        The cold guess puts every node at x0, where the collision constraint is linearised at
        the current (free) position and says nothing of the obstacles ahead; in a gap that is
        several blind control periods. An occasional HPIPM NaN should cost one period, not that.
        """
        self._failures += 1
        self.backend.reset()  # also clears the multipliers and QP memory a NaN may have left
        if self._failures == 1 and self._last_good is not None:
            self.backend.set_guess(*shifted_guess(*self._last_good, x0))
        else:
            self._last_good = None

    def prepare(self) -> bool:
        """Optional split real-time iteration (acados only): call right after sending a command.

        Runs the RTI *preparation* phase (all linearisations, i.e. the network evaluations) with
        the current image, goal and state, so that the next ``step()`` only runs the *feedback*
        phase (one QP with the new x0) and answers with a fraction of the latency. A new image
        (``set_image``) between ``prepare()`` and ``step()`` discards the preparation: that step
        runs a full iteration with it. A new goal or avoidance flag in between is used from the
        next preparation on (one step later). Never raises; False when not applicable (no
        image/state/goal, casadi).
        """
        try:
            if (self.backend.name != "acados" or self._errors or self._x is None
                    or self._goal is None or self._theta is None or self.cfg.rti_iterations != 1):
                return False
            return self.backend.prepare(self._x, self._fill_params(self._x)) in (0, 2)
        except Exception:
            return False

    # -- the control step ----------------------------------------------------------------------
    def step(self) -> ControlCommand:
        t0 = time.perf_counter()
        try:
            cmd = self._step()
        except Exception as e:  # step() never raises: a safe hold with the reason
            try:
                self.backend.reset()
            except Exception:
                pass
            cmd = ControlCommand(status="internal_error", ok=False, message=f"{type(e).__name__}: {e}")
        cmd.solve_time_s = time.perf_counter() - t0
        return cmd

    def _hold(self, status: str, message: str = "") -> ControlCommand:
        return ControlCommand(status=status, ok=False, message=message)

    def _fill_params(self, x0: np.ndarray) -> np.ndarray:
        lay, cfg = self.ocp.layout, self.cfg
        v_ref = velocity_reference(x0[P], self._goal, self._speed, cfg.arrival_radius)
        z_ref = self._goal[2] if cfg.altitude_reference == "goal" else self._z_start
        self._params[:, lay.v_ref] = v_ref
        self._params[:, lay.z_ref] = z_ref
        self._params[1:, lay.avoid] = self._node_avoid(x0) if self._avoid else 0.0
        self._params[0, lay.avoid] = 0.0  # node 0 is fixed by x0 (see ocp.py)
        return self._params

    def _node_avoid(self, x0: np.ndarray) -> np.ndarray | float:
        """Avoidance weight of nodes 1..N (see :func:`stopping_tail_weights`)."""
        if self.cfg.stopping_tail_weight >= 1.0:
            return 1.0
        plan = self._last_good[0][:, P] if self._last_good is not None else None
        return stopping_tail_weights(self.cfg, float(x0[V]), plan)

    def _step(self) -> ControlCommand:
        if self._errors:
            return self._hold("invalid_input", "; ".join(self._errors.values()))
        if self._x is None:
            return self._hold("no_state", "no state received yet")
        if self._goal is None:
            return self._hold("no_goal", "no goal set")
        if self._theta is None:
            return self._hold("no_image_hold", "holding until the first depth image")
        x0 = self._x
        params = self._fill_params(x0)
        if self.backend.name == "acados":
            res: SolveResult = self.backend.solve(x0, params, iterations=self.cfg.rti_iterations)
        else:
            res = self.backend.solve(x0, params)
        if not res.ok:
            self._recover(x0)
            return ControlCommand(status="solver_failed", ok=False, x_horizon=res.x, u_horizon=res.u,
                                  message=f"{self.backend.name}: {res.message} (status {res.status})")
        self._failures = 0
        self._last_good = (res.x, res.u)
        logits = self.node_logits(res.x)
        cmd = self._setpoint(x0, res.u[0])
        cmd.x_horizon, cmd.u_horizon = res.x, res.u
        cmd.logits = logits
        cmd.scores = 1.0 / (1.0 + np.exp(-np.clip(logits, -50, 50)))
        if not all(math.isfinite(v) for v in (cmd.forward, cmd.down, cmd.yaw_rate)):
            self.reset()
            return self._hold("solver_failed", "non-finite setpoint")
        return cmd

    def node_logits(self, xs: np.ndarray) -> np.ndarray:
        """Head logits at the camera positions of states xs (K, 8), for the current image."""
        w, v = xs[:, 3:4], xs[:, 4:7]
        b = self._b_p_c
        t = 2.0 * np.cross(v, b)  # R(q) b = b + w t + v x t (unit q), vectorised over nodes
        return self.collision_logits(b + w * t + np.cross(v, t) + xs[:, P])

    # -- the collision field of the current image (for the guidance layer above) ---------------
    @property
    def image_pose(self) -> Pose | None:
        """W_T_C0 of the image the NMPC holds, or None before the first image."""
        return self._c0

    @property
    def free_logit(self) -> float:
        """The logit at which the NMPC's constraint exp(logit)/2 <= collision_bound is active."""
        return math.log(2.0 * self.cfg.collision_bound)

    def collision_logits(self, p_cam_w: np.ndarray) -> np.ndarray:
        """Head logits of camera positions ``p_cam_w`` (K, 3) in W for the current image, as
        the OCP judges its nodes (same C0 transform and range limit); ValueError before an image.
        Queries only: the solver's parameters and warm start are untouched."""
        field = self.image_field()
        if field is None:
            raise ValueError("no image yet")
        return field.logits(p_cam_w)

    def image_field(self) -> ImageField | None:
        """The current image's field, frozen (:class:`ImageField`); None before an image."""
        if self._c0 is None or self._theta is None:
            return None
        return ImageField(self.head, self._theta, self._c0, self._c0_rot, self._z_limit,
                          self._profile)

    def _setpoint(self, x0: np.ndarray, u0: np.ndarray) -> ControlCommand:
        # Scalar maths on purpose: numpy on 3/4-vectors costs ~10x more at 100 Hz.
        cfg = self.cfg
        tau = cfg.setpoint_lookahead_s
        a_x, w_y, w_z = float(u0[U_ACCEL]), float(u0[U_PITCH_RATE]), float(u0[U_YAW_RATE])
        v = min(max(float(x0[V]) + a_x * tau, 0.0), cfg.v_max)
        qw, qx, qy, qz = (float(c) for c in x0[Q])
        # q_tau = q0 (x) [cos(n tau/2), sin(n tau/2) w/n] with w = (0, w_y, w_z)
        n = math.hypot(w_y, w_z)
        if n * tau > 1e-12:
            c, s_ = math.cos(0.5 * n * tau), math.sin(0.5 * n * tau) / n
            by, bz = s_ * w_y, s_ * w_z
            qw, qx, qy, qz = (qw * c - qy * by - qz * bz, qx * c + qy * bz - qz * by,
                              qy * c + qw * by + qx * bz, qz * c + qw * bz - qx * by)
        # d = first column of R(q_tau): the flight direction in W
        dx = 1 - 2 * (qy * qy + qz * qz)
        dy = 2 * (qx * qy + qw * qz)
        dz = 2 * (qx * qz - qw * qy)
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        qw0, qx0, qy0, qz0 = (float(c) for c in x0[Q])
        roll = math.atan2(2 * (qw0 * qx0 + qy0 * qz0), 1 - 2 * (qx0 * qx0 + qy0 * qy0))
        pitch = math.asin(min(1.0, max(-1.0, 2 * (qw0 * qy0 - qz0 * qx0))))
        yaw_rate_enu = (w_y * math.sin(roll) + w_z * math.cos(roll)) / max(math.cos(pitch), 1e-3)
        v_h = v * math.hypot(dx, dy) / dn
        right = 0.0
        if cfg.setpoint_lateral_lead:
            # The horizontal direction tau ahead, in the current heading frame (FRD right =
            # -left): during a turn the setpoint leads the heading by about w_z tau, which is
            # what a first-order velocity loop of time constant tau needs to keep the velocity
            # on the heading instead of lagging it (sideslip toward the outside of the turn).
            yaw0 = math.atan2(2 * (qw0 * qz0 + qx0 * qy0), 1 - 2 * (qy0 * qy0 + qz0 * qz0))
            lead = math.atan2(dy, dx) - yaw0
            forward, right = v_h * math.cos(lead), -v_h * math.sin(lead)
        else:
            forward = v_h
        return ControlCommand(status="ok", ok=True, forward=forward, right=right,
                              down=-v * dz / dn, yaw_rate=-yaw_rate_enu)
