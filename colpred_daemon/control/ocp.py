"""One OCP description (paper eq. (8)) shared by the acados and CasADi backends.

    min  sum_{k<N} dt * 1/2 |y(x_k, u_k) - 0|^2_W  +  1/2 |y_N(x_N) - 0|^2_{W_N}
    s.t. x_0 = x(t),  x_{k+1} = RK4(x_k, u_k),  0 <= v_x,k <= v_max,  u_min <= u_k <= u_max,
         avoid_k * exp(logit_k) / 2 <= 0.5 + s_k,  s_k >= 0   (k = 1..N; s_k penalised L1 + L2)

Residuals (the reference is folded into the residual through parameters, so acados' y_ref is 0):

* ``v_W(x) - v_ref``   world velocity R(q) [v_x, 0, 0] vs the constant-norm reference toward the goal,
* ``p_z - z_ref``      altitude hold,
* ``u``                input effort,
* ``avoid * exp(logit / 2)`` the collision score: squared and weighted by ``w_collision`` it is
  exactly the paper's ``w * exp(logit)/2`` term (acados' NLS cost carries the 1/2). Writing the
  score as a residual keeps the cost a least-squares one, so the Gauss-Newton Hessian
  J^T J = (w/4) e^logit grad(logit) grad(logit)^T stays positive semi-definite (no indefinite
  network curvature enters the QP).

The terminal weight is ``dt * W`` (x-part) so every node weighs the same, as in the paper's sum.
Stage 0 keeps only the input term: with x_0 fixed the other residuals are constants.

Two departures from the paper's raw use of the network, both switchable in the config:

* ``logit_saturation`` L: the exponentials see L tanh(logit / L), the same 0.5 boundary (logit 0)
  but e^logit capped at e^L, so a node deep in "collision" (logit ~ +10) cannot blow up the
  Gauss-Newton Hessian and make the QP fail.
* ``range_limit``: the network was trained with every point beyond d_max labelled collision
  (outside the FOV, paper eq. (3)); the 4 s horizon at 1.5 m/s reaches 6 m > d_max = 5 m, so its
  last nodes would always be "in collision". A node deeper than range_limit * d_max is judged at
  that depth on its own ray (:func:`range_limited`): an obstacle seen on the ray still counts,
  only the unseen stretch beyond the sensor's range does not. The vehicle replans with every
  image, long before it gets there.

Node 0 is fixed by x_0: neither its score nor its constraint can be changed by the controls, so
its ``avoid`` parameter is always 0 (the constraint there would only make the QP infeasible when
the current pose is predicted unsafe, and the cost term is a constant). The constraint acts on
nodes 1..N. ``avoid`` = 0 on every node switches avoidance off without regenerating code.

Parameters per node (``ParamLayout``): head theta | W_p_C0 (3) | W_R_C0 (9, column-major) |
v_ref (3) | z_ref | avoid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..geometry import CameraMount, Pose
from .config import NMPCConfig
from .dynamics import NU, NX, P, Q, ca_dynamics, ca_quat_to_rot, ca_rk4, ca_world_velocity
from .heads import CollisionHead

# acados needs a finite lower bound on h; h >= 0 always (exp >= 0, avoid >= 0), so -1 is inactive.
H_LOWER = -1.0


@dataclass(frozen=True)
class ParamLayout:
    n_theta: int

    @property
    def theta(self) -> slice:
        return slice(0, self.n_theta)

    @property
    def c0_pos(self) -> slice:
        return slice(self.n_theta, self.n_theta + 3)

    @property
    def c0_rot(self) -> slice:
        return slice(self.n_theta + 3, self.n_theta + 12)

    @property
    def v_ref(self) -> slice:
        return slice(self.n_theta + 12, self.n_theta + 15)

    @property
    def z_ref(self) -> int:
        return self.n_theta + 15

    @property
    def avoid(self) -> int:
        return self.n_theta + 16

    @property
    def n(self) -> int:
        return self.n_theta + 17

    def pack(self, theta: np.ndarray, c0: Pose, v_ref: np.ndarray, z_ref: float,
             avoid: float, out: np.ndarray | None = None) -> np.ndarray:
        p = np.empty(self.n) if out is None else out
        p[self.theta] = theta
        p[self.c0_pos] = c0.p
        p[self.c0_rot] = c0.rot.flatten(order="F")
        p[self.v_ref] = v_ref
        p[self.z_ref] = z_ref
        p[self.avoid] = avoid
        return p


@dataclass
class OcpDescription:
    """Symbols, expressions, weights and bounds of the NLP; both backends read only this."""

    cfg: NMPCConfig
    head: CollisionHead
    mount: CameraMount
    layout: ParamLayout
    x: ca.SX
    u: ca.SX
    p: ca.SX
    f_expl: ca.SX          # continuous dynamics (acados ERK integrates it)
    f_disc: ca.SX          # RK4 discrete dynamics (CasADi backend), same scheme
    y: ca.SX               # stage residual (x, u, p)
    y_e: ca.SX             # terminal residual (x, p)
    w_diag: np.ndarray     # stage weights (diagonal)
    w_e_diag: np.ndarray   # terminal weights
    logit: ca.SX           # head logit at the camera position of x, in C0
    logit_sym: ca.SX       # placeholder symbol: y_l / y_e_l are y / y_e with logit -> logit_sym
    y_l: ca.SX
    y_e_l: ca.SX
    h: ca.SX               # avoid * exp(logit) / 2 <= collision_bound
    u_min: np.ndarray
    u_max: np.ndarray

    @property
    def u_slice(self) -> slice:
        """Where the inputs sit in the stage residual y."""
        return slice(4, 4 + NU)

    @property
    def n_nodes(self) -> int:
        return self.cfg.nodes

    @property
    def dt(self) -> float:
        return self.cfg.dt


def camera_in_c0(x: ca.SX, b_p_c: np.ndarray, c0_pos: ca.SX, c0_rot: ca.SX) -> ca.SX:
    """C0_p_C = W_R_C0^T (W_R_B B_p_C + W_p_B - W_p_C0) (paper Sec. IV-A)."""
    r_b = ca_quat_to_rot(x[Q])
    return ca.mtimes(c0_rot.T, ca.mtimes(r_b, ca.DM(b_p_c)) + x[P] - c0_pos)


# Sharpness (1/m) of the smooth min in range_limited: within ~1/k of the limit the depth bends.
RANGE_SHARPNESS = 4.0


def range_limited(p_c0, z_max: float, k: float = RANGE_SHARPNESS):
    """Point scaled along its ray so its depth is a smooth min(z, z_max) (CasADi or numpy).

    The pixel of the point (its ray) is kept, so an obstacle seen on that ray within range still
    constrains it; only the unseen stretch beyond the sensing range is not judged. Points with
    z <= z_max / 2 (including behind the camera) are unchanged; the switch at z_max / 2 moves the
    point by e^(-k z_max / 2) / k there (6e-4 m at the default z_max = 3 m, 3e-5 m at 4.5 m)."""
    if isinstance(p_c0, np.ndarray):
        z = p_c0[..., 2:3]
        zc = z - np.logaddexp(0.0, k * (z - z_max)) / k
        scale = np.where(z > 0.5 * z_max, zc / np.maximum(z, 1e-9), 1.0)
        return p_c0 * scale
    z = p_c0[2]
    zc = z - ca.log1p(ca.exp(k * (z - z_max))) / k
    scale = ca.if_else(z > 0.5 * z_max, zc / ca.fmax(z, 1e-9), 1.0)
    return p_c0 * scale


def sensing_range(cfg: NMPCConfig, head: CollisionHead) -> float:
    """The depth (m) beyond which horizon points are range-limited; 0 = not applied."""
    camera = getattr(head, "camera", None)
    if cfg.range_limit <= 0 or camera is None:
        return 0.0
    return float(cfg.range_limit * camera.d_max)


def build_ocp(cfg: NMPCConfig, head: CollisionHead, mount: CameraMount) -> OcpDescription:
    cfg.validate()
    cfg = cfg.resolved()  # the speed-aware horizon (a no-op on a resolved config)
    layout = ParamLayout(head.n_params)
    # SX: scalar expression graphs (straight-line C); MX: matrix graphs, where the network's
    # layers stay dense mat-vec products (compact C that compiles in seconds, not minutes).
    sym = ca.MX.sym if cfg.symbolics == "MX" else ca.SX.sym
    x = sym("x", NX)
    u = sym("u", NU)
    p = sym("p", layout.n)
    c0_pos = p[layout.c0_pos]
    c0_rot = ca.reshape(p[layout.c0_rot], 3, 3)
    p_c0 = camera_in_c0(x, np.asarray(mount.position, dtype=float), c0_pos, c0_rot)
    z_lim = sensing_range(cfg, head)
    if z_lim > 0:
        p_c0 = range_limited(p_c0, z_lim)
    logit = head.logit(p_c0, c0_pos, c0_rot, p[layout.theta])
    avoid = p[layout.avoid]
    logit_sym = sym("logit")
    # Smooth saturation L tanh(l / L) before the exponentials: identical at the 0.5 boundary
    # (l = 0, slope 1) and for |l| << L, but caps e^l at e^L. A trained head reaches logits of
    # +-10 within centimetres (safe ball vs. outside the FOV). Off by default (the paper's raw
    # exponential).
    lsat = cfg.logit_saturation
    l_eff = lsat * ca.tanh(logit_sym / lsat) if lsat > 0 else logit_sym
    score_res = avoid * ca.exp(l_eff / 2)
    track = ca.vertcat(ca_world_velocity(x) - p[layout.v_ref], x[P][2] - p[layout.z_ref])
    y_l = ca.vertcat(track, u, score_res)
    y_e_l = ca.vertcat(track, score_res)
    y = ca.substitute(y_l, logit_sym, logit)
    y_e = ca.substitute(y_e_l, logit_sym, logit)
    w_track = np.array([*cfg.w_velocity, cfg.w_altitude])
    w_diag = np.concatenate([w_track, cfg.w_input, [cfg.w_collision]])
    w_e_diag = cfg.dt * np.concatenate([w_track, [cfg.w_collision]])
    return OcpDescription(
        cfg=cfg, head=head, mount=mount, layout=layout, x=x, u=u, p=p,
        f_expl=ca_dynamics(x, u), f_disc=ca_rk4(x, u, cfg.dt, cfg.integrator_steps),
        y=y, y_e=y_e, w_diag=w_diag, w_e_diag=w_e_diag, logit=logit,
        logit_sym=logit_sym, y_l=y_l, y_e_l=y_e_l,
        h=ca.substitute(avoid * ca.exp(l_eff) / 2, logit_sym, logit),
        u_min=np.array([cfg.accel_min, -cfg.pitch_rate_max, -cfg.yaw_rate_max]),
        u_max=np.array([cfg.accel_max, cfg.pitch_rate_max, cfg.yaw_rate_max]),
    )


def velocity_reference(p: np.ndarray, goal: np.ndarray, speed: float,
                       arrival_radius: float) -> np.ndarray:
    """Horizontal W velocity of norm ``speed`` toward the goal (paper Sec. V-A), recomputed each
    step; its norm ramps down linearly inside ``arrival_radius`` so the vehicle stops at the goal.
    Altitude is handled by the z residual, not by this vector (its z component is 0)."""
    d = np.asarray(goal, dtype=float)[:2] - np.asarray(p, dtype=float)[:2]
    dist = float(math.hypot(d[0], d[1]))
    if dist < 1e-9:
        return np.zeros(3)
    scale = speed * min(1.0, dist / arrival_radius) / dist
    return np.array([d[0] * scale, d[1] * scale, 0.0])


def initial_guess(x0: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Cold-start trajectory: hold x0's attitude, keep the speed, zero inputs (no knowledge)."""
    xs = np.repeat(np.asarray(x0, dtype=float)[None, :], n_nodes + 1, axis=0)
    return xs, np.zeros((n_nodes, NU))


def shifted_guess(xs: np.ndarray, us: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Warm start for the next step: the last solution with node 0 replaced by the new x0.

    The control period (10 ms) is 1/40 of a shooting interval (0.4 s), so shifting by whole
    nodes would be wrong; the previous trajectory is already the best guess."""
    xs = xs.copy()
    xs[0] = x0
    return xs, us.copy()
