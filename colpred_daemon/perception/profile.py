"""A depth frame's horizon profile: the nearest surface in each image column, at flight height.

The guidance layer's ``depth`` field (control/guidance/field.py, ``guidance.field: depth``) reads
walls and openings from it: per column, the nearest measured surface within ``band_m`` above or
below the optical axis (the drone's own height band), from the frame as the camera measured it
on the model camera (``DepthPreprocessor.measured``: nothing filled, so a stereo hole or a
no-return region says nothing, as the device says nothing there). Camera frame and units as in
geometry/camera.py (depth along z_C, normalized by d_max; 0 = no data).

A profile is made when first read, not when the frame arrives: the daemon's perception task
only wraps the frame (the setpoint path pays nothing), and the layer's field task, which reads
it at the layer's rate on its own lane, makes it there (0.9 / 5.1 ms p50 / p99 a frame,
docs/benchmarks.md "The layer's own field").
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..geometry import CameraModel

FAR_SHARE = 0.98  # a column whose nearest surface is this close to d_max has none (no return)


@dataclass(frozen=True, eq=False)
class DepthProfile:
    image: np.ndarray  # (H, W) the frame on the model camera, normalized depth (0 = no data)
    camera: CameraModel
    band_m: float  # half height (m) of the band around the optical axis

    @cached_property
    def z(self) -> np.ndarray:
        """(W,) depth along z_C of the nearest surface in the band (m); d_max where none: in
        each column the smallest depth among the pixels whose point lies within ``band_m`` of
        the optical axis's height."""
        cam = self.camera
        z = np.asarray(self.image, np.float32) * np.float32(cam.d_max)
        rows = np.abs((np.arange(cam.height, dtype=np.float32) + 0.5 - cam.cy) / cam.fy)
        inside = (rows[:, None] * z <= self.band_m) & (z > 0)
        return np.where(inside, z, np.float32(cam.d_max)).min(axis=0).astype(float)

    @property
    def far(self) -> np.ndarray:
        """(W,) columns with no surface in range."""
        return self.z >= FAR_SHARE * self.camera.d_max

    def surface_xz(self, every: int = 1) -> np.ndarray:
        """(K, 2) camera-frame (x, z) of the surfaces of every ``every``-th column."""
        u = np.arange(0, self.camera.width, every)
        keep = ~self.far[u]
        u, z = u[keep], self.z[u[keep]]
        x = (u + 0.5 - self.camera.cx) / self.camera.fx * z
        return np.stack([x, z], axis=1)


def depth_profile(image: np.ndarray, camera: CameraModel, band_m: float) -> DepthProfile:
    """Profile of a frame on the model camera (H, W), normalized depth (0 = no data); made when
    first read (:attr:`DepthProfile.z`). The frame must not change afterwards (the
    preprocessor's measured frame is a new array each time)."""
    if np.shape(image) != camera.shape:
        raise ValueError(f"image shape {np.shape(image)} is not the camera's {camera.shape}")
    return DepthProfile(image, camera, float(band_m))
