"""Exact signed distance from points to a scene (negative inside an obstacle), vectorized.

Each primitive's signed distance is the exact Euclidean one (box, capped cylinder, sphere), and the
scene's is their minimum, which is exact outside obstacles (the union's distance) and a valid
negative value inside.
"""
from __future__ import annotations

import numpy as np

from .scene import KIND_BOX, KIND_CYLINDER, KIND_SPHERE, Primitives, Scene


def _box_sdf(q: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = np.abs(q) - h
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return outside + inside


def _cylinder_sdf(q: np.ndarray, radius: float, half_length: float) -> np.ndarray:
    dr = np.hypot(q[..., 0], q[..., 1]) - radius
    dz = np.abs(q[..., 2]) - half_length
    outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    inside = np.minimum(np.maximum(dr, dz), 0.0)
    return outside + inside


def primitive_distances(prims: Primitives, pts: np.ndarray) -> np.ndarray:
    """(N, M) signed distances of N points to each of the M primitives."""
    pts = np.asarray(pts, dtype=float).reshape(-1, 3)
    out = np.empty((pts.shape[0], len(prims)))
    for j in range(len(prims)):
        q = (pts - prims.center[j]) @ prims.rot[j]  # world -> primitive local frame
        k, prm = int(prims.kind[j]), prims.params[j]
        if k == KIND_BOX:
            out[:, j] = _box_sdf(q, prm)
        elif k == KIND_CYLINDER:
            out[:, j] = _cylinder_sdf(q, prm[0], prm[1])
        elif k == KIND_SPHERE:
            out[:, j] = np.linalg.norm(q, axis=-1) - prm[0]
        else:
            raise ValueError(f"unknown primitive kind {k}")
    return out


def clearance(scene: Scene | Primitives, pts: np.ndarray) -> np.ndarray:
    """Signed distance (N,) from points (N, 3) in W to the nearest obstacle; +inf for an empty scene."""
    prims = scene.primitives() if isinstance(scene, Scene) else scene
    pts = np.asarray(pts, dtype=float)
    shape = pts.shape[:-1]
    if len(prims) == 0:
        return np.full(shape, np.inf)
    return primitive_distances(prims, pts).min(axis=1).reshape(shape)
