"""Frames, units and the quaternion convention used everywhere in colpred-daemon.

Conventions (SI units: metres, seconds, radians):

* World frame W: ENU-like, z up (gravity along -z). Altitude hold is then "keep p_z".
* Body frame B: FLU (x forward, y left, z up), origin at the vehicle centre.
* Camera frame C: optical (x right, y down, z forward = principal axis), as in the paper.
* PX4/MAVLink uses NED/FRD; the conversion lives only in :mod:`colpred_daemon.vehicle`
  through :func:`flu_to_frd` / :func:`enu_to_ned`.

Quaternions are Hamilton, scalar first: q = [w, x, y, z]. ``quat_to_rot(q)`` returns
the matrix R such that v_parent = R @ v_child (so ``W_R_B`` for the body attitude q = W_q_B).
A pose ``Pose(p, q)`` is the child frame expressed in the parent: p = parent_p_child.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

QUAT_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
# Tolerance on |q| before a quaternion is rejected as malformed input (not renormalised).
QUAT_NORM_TOL = 1e-3


def quat_mul(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product q1 ⊗ q2 (scalar first); broadcasts over leading axes."""
    w1, x1, y1, z1 = np.moveaxis(np.asarray(q1, dtype=float), -1, 0)
    w2, x2, y2, z2 = np.moveaxis(np.asarray(q2, dtype=float), -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of a unit quaternion (..., 4), v_parent = R v_child."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(r.shape[:-1] + (3, 3))


def rot_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a single 3x3 rotation matrix (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_from_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Z-Y-X (yaw, pitch, roll) intrinsic Euler angles about the FLU/ENU axes."""
    qz = quat_from_axis_angle([0, 0, 1], yaw)
    qy = quat_from_axis_angle([0, 1, 0], pitch)
    qx = quat_from_axis_angle([1, 0, 0], roll)
    return quat_mul(quat_mul(qz, qy), qx)


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`quat_from_euler`: (roll, pitch, yaw)."""
    w, x, y, z = np.asarray(q, dtype=float)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)


def check_unit_quaternion(q: np.ndarray, what: str = "quaternion") -> np.ndarray:
    """Return q as float array, raising ValueError if it is not finite and unit-norm."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{what} must be 4 finite numbers [w, x, y, z], got {q.tolist()}")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise ValueError(f"{what} must have unit norm, got |q| = {n:.6f}")
    return q


@dataclass(frozen=True)
class Pose:
    """Child frame in the parent frame: p = parent_p_child, q = parent_q_child."""

    p: np.ndarray
    q: np.ndarray

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.zeros(3), QUAT_IDENTITY.copy())

    @property
    def rot(self) -> np.ndarray:
        return quat_to_rot(self.q)

    def compose(self, child: "Pose") -> "Pose":
        """self = A_T_B, child = B_T_C -> A_T_C."""
        return Pose(self.p + self.rot @ child.p, quat_normalize(quat_mul(self.q, child.q)))

    def inverse(self) -> "Pose":
        r_t = self.rot.T
        return Pose(-r_t @ self.p, quat_conj(self.q))

    def transform(self, pts_child: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the child frame -> parent frame."""
        return np.asarray(pts_child) @ self.rot.T + self.p

    def inverse_transform(self, pts_parent: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the parent frame -> child frame."""
        return (np.asarray(pts_parent) - self.p) @ self.rot

    def as_array(self) -> np.ndarray:
        """[px, py, pz, qw, qx, qy, qz], the layout of pose arrays in files."""
        return np.concatenate([self.p, self.q]).astype(float)

    @staticmethod
    def from_array(a: np.ndarray) -> "Pose":
        a = np.asarray(a, dtype=float)
        return Pose(a[:3].copy(), a[3:7].copy())


@dataclass(frozen=True)
class PoseSample:
    """A stamped body pose with velocity, W_T_B: p (ENU, m), q (W_q_B, FLU body, [w,x,y,z]),
    v (ENU, m/s), stamp (s, the daemon clock). What pose sources and autopilot links produce."""

    stamp: float
    p: np.ndarray
    q: np.ndarray
    v: np.ndarray

    @property
    def pose(self) -> Pose:
        return Pose(self.p, self.q)


# Optical camera axes expressed in the FLU body frame: x_C = -y_B, y_C = -z_B, z_C = x_B.
R_FLU_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Body vector FLU -> FRD (PX4 body frame)."""
    v = np.asarray(v, dtype=float)
    return v * np.array([1.0, -1.0, -1.0])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """World vector ENU -> NED (PX4 local frame)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


ned_to_enu = enu_to_ned  # the swap is its own inverse
frd_to_flu = flu_to_frd
