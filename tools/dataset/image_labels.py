"""Image-based collision images: every observed surface point inflated by the drone radius.

The paper scores its real images this way (Table I, "real images": metrics "computed against the
filled depth image", obstacles "inflated" by the drone radius as in Kulkarni et al.). With no scene geometry,
each pixel of the (filled) depth image is a surface point P = z * ray, and the collision image at a
pixel is the depth along z_C at which that pixel's ray first comes within ``radius`` of any
observed point, normalized by d_max and clipped to 1: the same convention as the renderer's exact
collision image (tools/worlds/render.py), with the union of balls B(P, r) in place of the inflated
obstacles. A camera within ``radius`` of an observed point sees 0 everywhere (as a camera inside an
inflated obstacle does). Pixels with no return (1) are not surfaces; the image says nothing about
obstacles outside the field of view or behind the visible surface, which is where these labels
and the exact ones differ (see the model card).

Speed: a near point's ball covers thousands of pixels, but neighbouring points at nearly the same
depth give nearly the same balls. The points are thinned per depth: a point at depth z stands for
the s x s block and depth slab (3 gaps deep) around it (the nearest pixel of each block and slab
is kept, s a power of two) while the block's lateral
size z s / f stays under the gap ``sqrt(8 r tol)``; on a dense surface the union of the kept balls
then dips at most ``tol`` between two kept balls (the sagitta of two balls a gap apart) and ``2 tol``
amid four. Silhouette pixels are thinned among themselves, in blocks of at most 2 cm, so
outlines recede by no more than that. Each kept ball is then intersected
exactly with the rays of the pixels in its projected bounding box, vectorised, with
``np.minimum.at`` taking the nearest entry per pixel.
"""
from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from colpred_daemon.geometry import CameraModel

DEFAULT_TOL_M = 0.01  # thinning tolerance (m): dips of at most 1-2 cm on a dense surface
_CHUNK_ELEMENTS = 1 << 20  # (points x window pixels) per vectorised step: bounded memory
_MAX_BLOCK = 64
_EDGE_GAP_M = 0.02  # block size on silhouettes: outlines within 2 cm
_SLAB = 3.0  # depth slab of the thinning, in gaps (measured: 3 costs little accuracy, see docs)
DEFAULT_GRID = 2  # computed on a 2x coarser pixel grid (2x2 min-pooled depth), then upsampled


@functools.lru_cache(maxsize=8)
def _rays(camera: CameraModel) -> np.ndarray:
    """Flat (H*W, 3) pixel rays with z = 1."""
    return camera.pixel_rays().reshape(-1, 3)


def _pixel_range(lat: np.ndarray, z: np.ndarray, radius: float, f: float, c: float,
                 n: int) -> tuple[np.ndarray, np.ndarray]:
    """First and last pixel index (inclusive, clipped to [0, n-1]) whose centre ray can meet the
    ball of centre (lat, z) in the plane of one image axis: the tangents from the camera centre."""
    rho = np.hypot(lat, z)
    inside = rho <= radius
    phi = np.arctan2(lat, z)
    half = np.arcsin(np.minimum(radius / np.maximum(rho, 1e-12), 1.0))
    lo, hi = phi - half, phi + half
    big = math.pi / 2 - 1e-6
    u_lo = np.where(lo <= -big, -np.inf, f * np.tan(np.clip(lo, -big, big)) + c)
    u_hi = np.where(hi >= big, np.inf, f * np.tan(np.clip(hi, -big, big)) + c)
    first = np.clip(np.ceil(np.where(inside, -np.inf, u_lo) - 0.5), 0, n - 1).astype(np.int64)
    last = np.clip(np.floor(np.where(inside, np.inf, u_hi) - 0.5), -1, n - 1).astype(np.int64)
    return first, last


def _thinned_points(z: np.ndarray, camera: CameraModel, radius: float, tol: float) -> np.ndarray:
    """Flat pixel indices of the kept surface points: the nearest point of each (block, depth
    slab), blocks of s x s pixels with s the largest power of two keeping z s / f under the gap,
    slabs of the gap's depth (see the module docstring)."""
    h, w = z.shape
    f = min(camera.fx, camera.fy)
    gap = math.sqrt(8.0 * radius * tol)
    pix = np.flatnonzero(np.isfinite(z))
    zz = z.reshape(-1)[pix]
    lvl = np.clip(np.floor(np.log2(np.maximum(gap * f / np.maximum(zz, 1e-9), 1.0))), 0,
                  math.log2(_MAX_BLOCK)).astype(np.int64)
    row, col = pix // w, pix % w
    slab = gap * _SLAB
    n_slabs = int(camera.d_max / slab) + 2
    # Silhouette pixels (a neighbour farther by more than the gap, or without a return, or the
    # image border) are thinned among themselves only: the union's outline is set by them.
    zf = np.where(np.isfinite(z), z, np.float32(1e6))
    far = cv2.dilate(zf, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                     borderValue=1e6)
    edge = (far.reshape(-1)[pix] - zz) > gap
    # Blocks move an outline inwards by up to a block: silhouettes get blocks of _EDGE_GAP_M.
    lvl_edge = np.clip(np.floor(np.log2(np.maximum(_EDGE_GAP_M * f / np.maximum(zz, 1e-9), 1.0))),
                       0, math.log2(_MAX_BLOCK)).astype(np.int64)
    lvl = np.where(edge, lvl_edge, lvl)
    key = ((((lvl * h + (row >> lvl)) * w + (col >> lvl)) * n_slabs
            + np.minimum((zz / slab).astype(np.int64), n_slabs - 1)) * 2 + edge)
    order = np.lexsort((zz, key))
    first = np.ones(len(order), bool)
    first[1:] = key[order[1:]] != key[order[:-1]]
    return pix[order[first]]


def collision_from_depth(depth: np.ndarray, camera: CameraModel, radius: float,
                         tol: float = DEFAULT_TOL_M, grid: int = DEFAULT_GRID) -> np.ndarray:
    """Normalized collision image (H, W) float32 from a normalized depth image (H, W) alone.

    ``grid`` > 1 computes on a ``grid`` times coarser pixel grid (same field of view) from the
    block-minimum depth (the nearest surface of each block, conservative) and repeats each value
    over its block: ``grid`` squared times faster, outlines within a block (see docs/benchmarks).
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.shape != camera.shape:
        raise ValueError(f"depth image shape {d.shape} does not match the camera {camera.shape}")
    if not radius > 0 or not tol > 0:
        raise ValueError(f"radius and tol must be > 0 m, got {radius} and {tol}")
    if grid > 1:
        h, w = camera.shape
        hc, wc = -(-h // grid), -(-w // grid)
        pad = np.ones((hc * grid, wc * grid), np.float32)
        pad[:h, :w] = d
        coarse = pad.reshape(hc, grid, wc, grid).min(axis=(1, 3))
        cam_c = CameraModel(wc, hc, camera.alpha_h, camera.alpha_v, camera.d_max)
        out = collision_from_depth(coarse, cam_c, radius, tol, grid=1)
        return np.repeat(np.repeat(out, grid, axis=0), grid, axis=1)[:h, :w]
    h, w = d.shape
    rays = _rays(camera)
    ru = ((np.arange(w) + 0.5 - camera.cx) / camera.fx).astype(np.float32)
    rv = ((np.arange(h) + 0.5 - camera.cy) / camera.fy).astype(np.float32)
    z = np.where((d < 1.0) & np.isfinite(d), np.maximum(d, 0.0) * np.float32(camera.d_max),
                 np.inf).astype(np.float32)
    out = np.full(h * w, np.inf)
    pix = _thinned_points(z, camera, radius, tol)
    if pix.size == 0:
        return np.ones((h, w), np.float32)
    pts = (rays[pix] * z.reshape(-1)[pix, None]).astype(np.float32)
    c = (pts * pts).sum(-1) - np.float32(radius * radius)
    if (c <= 0).any():  # the camera is within the radius of an observed surface
        return np.zeros((h, w), np.float32)
    c0, c1 = _pixel_range(pts[:, 0], pts[:, 2], radius, camera.fx, camera.cx, w)
    r0, r1 = _pixel_range(pts[:, 1], pts[:, 2], radius, camera.fy, camera.cy, h)
    nw, nh = np.maximum(c1 - c0 + 1, 0), np.maximum(r1 - r0 + 1, 0)
    order = np.argsort(nw * nh, kind="stable")
    start = 0
    while start < len(order):
        # Grow the chunk while (points x largest window) stays within the element budget.
        stop = start + 1
        while stop < len(order):
            k = order[stop]
            if (stop + 1 - start) * nw[k] * nh[k] > _CHUNK_ELEMENTS:
                break
            stop += 1
        sel = order[start:stop]
        start = stop
        mw, mh = int(nw[sel].max()), int(nh[sel].max())
        if mw == 0 or mh == 0:
            continue
        # Rays are separable: (u[col], v[row], 1); b = ray . P and |ray|^2 broadcast per point.
        cols = np.minimum(c0[sel, None] + np.arange(mw), w - 1)  # (n, mw)
        rows = np.minimum(r0[sel, None] + np.arange(mh), h - 1)  # (n, mh)
        uu, vv = ru[cols], rv[rows]
        p = pts[sel]
        b = (p[:, 0, None, None] * uu[:, None, :] + p[:, 1, None, None] * vv[:, :, None]
             + p[:, 2, None, None])
        a2 = uu[:, None, :] ** 2 + vv[:, :, None] ** 2 + np.float32(1.0)
        disc = b * b - a2 * c[sel, None, None]
        hit = ((disc >= 0) & (b > 0) & (np.arange(mw) < nw[sel, None])[:, None, :]
               & (np.arange(mh) < nh[sel, None])[:, :, None])
        t = (b[hit] - np.sqrt(disc[hit])) / a2[hit]
        idx = (rows[:, :, None] * w + cols[:, None, :])[hit]
        np.minimum.at(out, idx, t)
    return np.minimum(out / camera.d_max, 1.0).reshape(h, w).astype(np.float32)
