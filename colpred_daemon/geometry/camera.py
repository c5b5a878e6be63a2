"""The depth camera model: pinhole from half-FOVs, extrinsics, and the paper's point normalization.

Everything that projects, back-projects, renders, labels or normalizes points imports this module.

* Image: ``height x width`` pixels (n_V x n_H), row 0 at the top, pixel centres at (u+0.5, v+0.5).
* Depth: distance along the principal axis z_C (not along the ray), normalized by ``d_max`` to
  [0, 1]; "no return" (nothing within d_max) is 1.
* FOV F: the pyramid |x| <= z tan(alpha_h), |y| <= z tan(alpha_v), 0 < z <= d_max (camera frame).
* Normalization (paper, eq. scale_inputs): a = (1/d_max) [x / tan(alpha_h), y / tan(alpha_v), z].
  In normalized coordinates F is |a_x| <= a_z, |a_y| <= a_z, 0 < a_z <= 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .frames import R_FLU_OPTICAL, Pose, rot_to_quat


@dataclass(frozen=True)
class CameraModel:
    """Pinhole depth camera defined by its half-FOVs (rad), resolution and max depth (m)."""

    width: int = 480
    height: int = 270
    alpha_h: float = 0.785
    alpha_v: float = 0.442
    d_max: float = 5.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera resolution must be positive, got {self.width}x{self.height}")
        for name in ("alpha_h", "alpha_v"):
            a = getattr(self, name)
            if not (0.0 < a < math.pi / 2):
                raise ValueError(f"camera {name} must be in (0, pi/2) rad, got {a}")
        if not self.d_max > 0:
            raise ValueError(f"camera d_max must be > 0 m, got {self.d_max}")

    # -- intrinsics -------------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(self.alpha_h)

    @property
    def fy(self) -> float:
        return (self.height / 2.0) / math.tan(self.alpha_v)

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width), the shape of a depth image array."""
        return (self.height, self.width)

    @property
    def scale(self) -> np.ndarray:
        """Per-axis factors of the normalization a = scale * p (camera frame, metres)."""
        return np.array(
            [
                1.0 / (self.d_max * math.tan(self.alpha_h)),
                1.0 / (self.d_max * math.tan(self.alpha_v)),
                1.0 / self.d_max,
            ]
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "alpha_h": self.alpha_h,
            "alpha_v": self.alpha_v,
            "d_max": self.d_max,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "CameraModel":
        return CameraModel(
            width=int(d["width"]),
            height=int(d["height"]),
            alpha_h=float(d["alpha_h"]),
            alpha_v=float(d["alpha_v"]),
            d_max=float(d["d_max"]),
        )

    def matches(self, other: "CameraModel", tol: float = 1e-6) -> bool:
        return (
            self.width == other.width
            and self.height == other.height
            and abs(self.alpha_h - other.alpha_h) < tol
            and abs(self.alpha_v - other.alpha_v) < tol
            and abs(self.d_max - other.d_max) < tol
        )

    # -- rays and projection -----------------------------------------------------------------
    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) ray directions in the camera frame, scaled so that z = 1 (depth = t)."""
        u = (np.arange(self.width) + 0.5 - self.cx) / self.fx
        v = (np.arange(self.height) + 0.5 - self.cy) / self.fy
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv, np.ones_like(uu)], axis=-1)

    def project(self, pts_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel indices (row, col) of camera-frame points (..., 3); only meaningful where z > 0.

        Indices are clipped into the image; use :meth:`in_fov` to know which points are inside.
        """
        p = np.asarray(pts_cam, dtype=float)
        z = np.where(p[..., 2] > 1e-9, p[..., 2], 1e-9)
        col = np.floor(p[..., 0] / z * self.fx + self.cx).astype(np.int64)
        row = np.floor(p[..., 1] / z * self.fy + self.cy).astype(np.int64)
        return np.clip(row, 0, self.height - 1), np.clip(col, 0, self.width - 1)

    def in_fov(self, pts_cam: np.ndarray) -> np.ndarray:
        """Boolean mask of camera-frame points inside the FOV pyramid F (z <= d_max included)."""
        a = normalize_points(self, np.asarray(pts_cam, dtype=float))
        return (a[..., 2] > 0) & (a[..., 2] <= 1.0) & (np.abs(a[..., 0]) <= a[..., 2]) & (
            np.abs(a[..., 1]) <= a[..., 2]
        )


def normalize_points(camera: CameraModel, pts_cam: Any) -> Any:
    """The paper's input scaling, eq. (scale_inputs): camera-frame metres -> normalized a.

    Works for numpy arrays (..., 3), torch tensors (..., 3) and CasADi column vectors (3, 1).
    """
    s = camera.scale
    mod = type(pts_cam).__module__
    if mod.startswith("casadi"):
        import casadi as ca

        return ca.vertcat(pts_cam[0] * s[0], pts_cam[1] * s[1], pts_cam[2] * s[2])
    if mod.startswith("torch"):
        import torch

        return pts_cam * torch.as_tensor(s, dtype=pts_cam.dtype, device=pts_cam.device)
    return np.asarray(pts_cam, dtype=float) * s


def denormalize_points(camera: CameraModel, a: np.ndarray) -> np.ndarray:
    """Inverse of :func:`normalize_points` for numpy arrays."""
    return np.asarray(a, dtype=float) / camera.scale


@dataclass(frozen=True)
class CameraMount:
    """Rigid extrinsics of the camera on the body: B_p_C (m) and B_R_C.

    ``pitch`` tilts the optical axis about the body y axis (positive = nose-down view in FLU).
    """

    position: tuple[float, float, float] = (0.10, 0.0, 0.0)
    pitch: float = 0.0

    @property
    def rot(self) -> np.ndarray:
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        r_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        return r_pitch @ R_FLU_OPTICAL

    @property
    def pose(self) -> Pose:
        """B_T_C."""
        return Pose(np.array(self.position, dtype=float), rot_to_quat(self.rot))

    def camera_pose(self, body_pose: Pose) -> Pose:
        """W_T_C from W_T_B."""
        return body_pose.compose(self.pose)
