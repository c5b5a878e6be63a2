"""Collision heads: the collision logit as a CasADi function of the camera position in C0.

A head is what the NMPC constrains (paper eqs. (6)-(7)): ``logit <= 0`` is the safe side, the
constraint is ``exp(logit)/2 <= 0.5`` and the score ``sigmoid(logit)`` (both cross 0.5 at 0).

Protocol :class:`CollisionHead`:

* ``n_z``: length of the *image code* handed to ``NeuralNMPC.set_image`` (the latent for a
  network; obstacle parameters for the analytic heads).
* ``n_params`` / ``params(z) -> theta``: the per-solve parameter vector the OCP sees. For the
  network it is ``W_1z z + b_1`` (the z-columns of the first hidden layer applied once per image,
  exactly the same maths as the concatenation [h_a; z], but 64 parameters instead of 128 and no
  128x64 product per node and SQP iteration).
* ``logit(p_c0, c0_pos, c0_rot, theta) -> SX``: ``p_c0`` = C0_p_C (m, camera position at a node
  expressed in the image frame C0), ``c0_pos``/``c0_rot`` = W_p_C0 / W_R_C0 (so world-frame
  heads can go back to W: p_W = c0_pos + c0_rot p_c0).
* ``logit_np(p_c0 (K, 3), c0_pos, c0_rot, theta) -> (K,)``: the same function in numpy (the
  per-node scores reported with every command; far cheaper than a CasADi call from Python).
* ``fingerprint()``: a string that changes whenever the generated code would (cache key).

Heads here: :class:`NetworkHead` (exact expression of :class:`HeadWeights`), :class:`SphereHead`
(an analytic stand-in written in the same form, for tests) and :class:`ObstacleSetHead` (world
obstacles as an oracle for the simulator; see :func:`obstacle_params`).
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Protocol, Sequence, Union, runtime_checkable

import casadi as ca
import numpy as np

from ..geometry import CameraModel, normalize_points
from ..perception.head import HeadWeights


@runtime_checkable
class CollisionHead(Protocol):
    name: str
    n_z: int
    n_params: int

    def logit(self, p_c0: ca.SX, c0_pos: ca.SX, c0_rot: ca.SX, theta: ca.SX) -> ca.SX: ...

    def logit_np(self, p_c0: np.ndarray, c0_pos: np.ndarray, c0_rot: np.ndarray,
                 theta: np.ndarray) -> np.ndarray: ...

    def params(self, z: np.ndarray) -> np.ndarray: ...

    def fingerprint(self) -> str: ...


def _check_code(z: np.ndarray, n: int, what: str) -> np.ndarray:
    z = np.asarray(z, dtype=float).reshape(-1)
    if z.shape != (n,):
        raise ValueError(f"{what} must have {n} values, got {z.size}")
    if not np.all(np.isfinite(z)):
        raise ValueError(f"{what} contains non-finite values")
    return z


class NetworkHead:
    """The trained coordinate head of the paper (Fig. 2, red part) as an exact CasADi expression."""

    name = "network"

    def __init__(self, weights: HeadWeights, camera: CameraModel) -> None:
        weights.validate()
        self.weights = weights
        self.camera = camera
        self.n_z = weights.n_z
        self.n_params = int(weights.hidden_w[0].shape[0])
        w1 = weights.hidden_w[0]
        self._w1a = w1[:, : weights.n_lift]
        self._w1z = w1[:, weights.n_lift:]

    def params(self, z: np.ndarray) -> np.ndarray:
        z = _check_code(z, self.n_z, "latent z")
        return self._w1z @ z + self.weights.hidden_b[0]

    def logit(self, p_c0: ca.SX, c0_pos: ca.SX, c0_rot: ca.SX, theta: ca.SX) -> ca.SX:
        w = self.weights
        a = normalize_points(self.camera, p_c0)
        h = ca.tanh(ca.mtimes(ca.DM(w.w_lift), a) + ca.DM(w.b_lift))
        h = ca.tanh(ca.mtimes(ca.DM(self._w1a), h) + theta)
        for wk, bk in zip(w.hidden_w[1:], w.hidden_b[1:]):
            h = ca.tanh(ca.mtimes(ca.DM(wk), h) + ca.DM(bk))
        return ca.mtimes(ca.DM(w.w_out), h)[0] + float(w.b_out[0])

    def logit_np(self, p_c0: np.ndarray, c0_pos: np.ndarray, c0_rot: np.ndarray,
                 theta: np.ndarray) -> np.ndarray:
        w = self.weights
        a = normalize_points(self.camera, np.asarray(p_c0, dtype=float))
        h = np.tanh(a @ w.w_lift.T + w.b_lift)
        h = np.tanh(h @ self._w1a.T + theta)
        for wk, bk in zip(w.hidden_w[1:], w.hidden_b[1:]):
            h = np.tanh(h @ wk.T + bk)
        return (h @ w.w_out.T)[..., 0] + w.b_out[0]

    def fingerprint(self) -> str:
        hsh = hashlib.sha256(b"network-v1")
        w = self.weights
        for arr in (w.w_lift, w.b_lift, *w.hidden_w, *w.hidden_b, w.w_out, w.b_out):
            hsh.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        hsh.update(repr(sorted(self.camera.to_dict().items())).encode())
        return hsh.hexdigest()


class SphereHead:
    """Analytic stand-in: one world sphere, ``logit = k (r^2 - |p_W - c|^2)`` (m^2 scaled by k).

    Image code / params: ``[c_x, c_y, c_z, r]`` (world frame, metres).
    """

    name = "sphere"
    n_z = 4
    n_params = 4

    def __init__(self, k: float = 4.0) -> None:
        if not (math.isfinite(k) and k > 0):
            raise ValueError(f"sphere head gain k must be > 0, got {k}")
        self.k = float(k)

    def params(self, z: np.ndarray) -> np.ndarray:
        z = _check_code(z, 4, "sphere parameters [cx, cy, cz, r]")
        if z[3] <= 0:
            raise ValueError(f"sphere radius must be > 0, got {z[3]}")
        return z

    def logit(self, p_c0: ca.SX, c0_pos: ca.SX, c0_rot: ca.SX, theta: ca.SX) -> ca.SX:
        p_w = c0_pos + ca.mtimes(c0_rot, p_c0)
        d = p_w - theta[0:3]
        return self.k * (theta[3] ** 2 - ca.dot(d, d))

    def logit_np(self, p_c0: np.ndarray, c0_pos: np.ndarray, c0_rot: np.ndarray,
                 theta: np.ndarray) -> np.ndarray:
        d = np.asarray(p_c0, dtype=float) @ np.asarray(c0_rot).T + c0_pos - theta[0:3]
        return self.k * (theta[3] ** 2 - np.sum(d * d, axis=-1))

    def fingerprint(self) -> str:
        return f"sphere-v1:k={self.k!r}"


# -- the simulator's oracle: a set of world obstacles -----------------------------------------

@dataclass(frozen=True)
class SphereObstacle:
    center: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class CylinderObstacle:
    """Vertical cylinder (axis along world z)."""

    center: tuple[float, float, float]
    radius: float
    half_height: float


@dataclass(frozen=True)
class BoxObstacle:
    """Box with half extents along its own axes, rotated by ``yaw`` about world z."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw: float = 0.0


Obstacle = Union[SphereObstacle, CylinderObstacle, BoxObstacle]

# One primitive covers all three exactly: a yawed 2-D rounded rectangle extruded along z and
# rounded again in 3-D. Layout of its parameter row:
OBSTACLE_FIELDS = ("cx", "cy", "cz", "cos_yaw", "sin_yaw", "hx", "hy", "hz", "r_xy", "r_3d")
N_OBSTACLE_PARAMS = len(OBSTACLE_FIELDS)
# Padding rows: a point obstacle this far below the world never matters (exp underflows to 0).
_FAR = 1.0e4


def _obstacle_row(ob: Obstacle) -> np.ndarray:
    c = np.asarray(ob.center, dtype=float)
    if isinstance(ob, SphereObstacle):
        return np.array([*c, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, ob.radius])
    if isinstance(ob, CylinderObstacle):
        return np.array([*c, 1.0, 0.0, 0.0, 0.0, ob.half_height, ob.radius, 0.0])
    if isinstance(ob, BoxObstacle):
        hx, hy, hz = ob.half_extents
        return np.array([*c, math.cos(ob.yaw), math.sin(ob.yaw), hx, hy, hz, 0.0, 0.0])
    raise ValueError(f"unknown obstacle type {type(ob).__name__}")


def obstacle_distance_np(ob: Obstacle, pts: np.ndarray) -> np.ndarray:
    """Exact signed distance (m) of points (..., 3) to one obstacle (numpy, for sorting/tests)."""
    row = _obstacle_row(ob)
    d = np.asarray(pts, dtype=float) - row[0:3]
    cy, sy = row[3], row[4]
    lx = np.abs(cy * d[..., 0] + sy * d[..., 1]) - row[5]
    ly = np.abs(-sy * d[..., 0] + cy * d[..., 1]) - row[6]
    d2 = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0)) + np.minimum(np.maximum(lx, ly), 0) - row[8]
    wz = np.abs(d[..., 2]) - row[7]
    return np.hypot(np.maximum(d2, 0), np.maximum(wz, 0)) + np.minimum(np.maximum(d2, wz), 0) - row[9]


def obstacle_params(obstacles: Sequence[Obstacle], max_obstacles: int,
                    near: np.ndarray | None = None) -> np.ndarray:
    """Image code for :class:`ObstacleSetHead`: (max_obstacles * 10,) rows of OBSTACLE_FIELDS.

    With more obstacles than slots, keeps the ``max_obstacles`` nearest to ``near`` (W point,
    e.g. the vehicle position; required then). Unused slots are padded with a far point.
    """
    obs = list(obstacles)
    if len(obs) > max_obstacles:
        if near is None:
            raise ValueError(f"{len(obs)} obstacles for {max_obstacles} slots: pass `near` to choose")
        dist = [float(obstacle_distance_np(o, np.asarray(near, dtype=float))) for o in obs]
        obs = [obs[i] for i in np.argsort(dist, kind="stable")[:max_obstacles]]
    rows = [_obstacle_row(o) for o in obs]
    pad = np.array([0.0, 0.0, -_FAR, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    rows += [pad] * (max_obstacles - len(rows))
    out = np.concatenate(rows) if rows else np.zeros(0)
    if not np.all(np.isfinite(out)):
        raise ValueError("obstacle parameters contain non-finite values")
    return out


def _snorm(a: ca.SX, b: ca.SX) -> ca.SX:
    # sqrt(a^2 + b^2) with a tiny floor so the gradient is defined at 0 (1e-4 m bias, negligible)
    return ca.sqrt(a * a + b * b + 1e-8)


class ObstacleSetHead:
    """Oracle head: up to ``max_obstacles`` world obstacles, smooth signed distance -> logit.

    ``logit = k (radius - softmin_i d_i(p_W))``, with ``radius`` = drone radius + margin and the
    soft-min a log-sum-exp of sharpness ``beta`` (1/m), which is <= the true min (conservative).
    """

    name = "obstacles"

    def __init__(self, max_obstacles: int = 8, radius: float = 0.3, k: float = 8.0,
                 beta: float = 8.0) -> None:
        if max_obstacles < 1:
            raise ValueError(f"max_obstacles must be >= 1, got {max_obstacles}")
        for nm, v in (("radius", radius), ("k", k), ("beta", beta)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"obstacle head {nm} must be > 0, got {v}")
        self.max_obstacles = int(max_obstacles)
        self.radius, self.k, self.beta = float(radius), float(k), float(beta)
        self.n_z = self.n_params = self.max_obstacles * N_OBSTACLE_PARAMS

    def params(self, z: np.ndarray) -> np.ndarray:
        return _check_code(z, self.n_z, f"obstacle parameters ({self.max_obstacles} x {N_OBSTACLE_PARAMS})")

    def distance(self, p_w: ca.SX, theta: ca.SX) -> ca.SX:
        """Soft-min signed distance (m) from p_w to the obstacle set."""
        ds = []
        for i in range(self.max_obstacles):
            r = theta[i * N_OBSTACLE_PARAMS:(i + 1) * N_OBSTACLE_PARAMS]
            d = p_w - r[0:3]
            lx = ca.fabs(r[3] * d[0] + r[4] * d[1]) - r[5]
            ly = ca.fabs(-r[4] * d[0] + r[3] * d[1]) - r[6]
            d2 = _snorm(ca.fmax(lx, 0), ca.fmax(ly, 0)) + ca.fmin(ca.fmax(lx, ly), 0) - r[8]
            wz = ca.fabs(d[2]) - r[7]
            ds.append(_snorm(ca.fmax(d2, 0), ca.fmax(wz, 0)) + ca.fmin(ca.fmax(d2, wz), 0) - r[9])
        m = ds[0]
        for d in ds[1:]:
            m = ca.fmin(m, d)
        acc = 0
        for d in ds:
            acc = acc + ca.exp(-self.beta * (d - m))
        return m - ca.log(acc) / self.beta

    def logit(self, p_c0: ca.SX, c0_pos: ca.SX, c0_rot: ca.SX, theta: ca.SX) -> ca.SX:
        p_w = c0_pos + ca.mtimes(c0_rot, p_c0)
        return self.k * (self.radius - self.distance(p_w, theta))

    def distance_np(self, p_w: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Numpy twin of :meth:`distance` for points (K, 3)."""
        rows = np.asarray(theta, dtype=float).reshape(self.max_obstacles, N_OBSTACLE_PARAMS)
        d = np.asarray(p_w, dtype=float)[:, None, :] - rows[None, :, 0:3]  # (K, M, 3)
        c, s_ = rows[:, 3], rows[:, 4]
        lx = np.abs(c * d[..., 0] + s_ * d[..., 1]) - rows[:, 5]
        ly = np.abs(-s_ * d[..., 0] + c * d[..., 1]) - rows[:, 6]
        d2 = (np.sqrt(np.maximum(lx, 0) ** 2 + np.maximum(ly, 0) ** 2 + 1e-8)
              + np.minimum(np.maximum(lx, ly), 0) - rows[:, 8])
        wz = np.abs(d[..., 2]) - rows[:, 7]
        ds = (np.sqrt(np.maximum(d2, 0) ** 2 + np.maximum(wz, 0) ** 2 + 1e-8)
              + np.minimum(np.maximum(d2, wz), 0) - rows[:, 9])
        m = ds.min(axis=1)
        return m - np.log(np.exp(-self.beta * (ds - m[:, None])).sum(axis=1)) / self.beta

    def logit_np(self, p_c0: np.ndarray, c0_pos: np.ndarray, c0_rot: np.ndarray,
                 theta: np.ndarray) -> np.ndarray:
        p_w = np.asarray(p_c0, dtype=float) @ np.asarray(c0_rot).T + c0_pos
        return self.k * (self.radius - self.distance_np(p_w, theta))

    def fingerprint(self) -> str:
        return (f"obstacles-v1:M={self.max_obstacles}:r={self.radius!r}:k={self.k!r}"
                f":beta={self.beta!r}")
