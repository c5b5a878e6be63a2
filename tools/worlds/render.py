"""Depth renderer on warp-lang (CPU, or CUDA where present): raw depth and the inflated collision image.

One kernel launch per image computes, for every pixel ray,

* the raw depth: first analytic ray/primitive intersection (slab test for boxes, quadratic + caps for
  capped cylinders, quadratic for spheres), and
* the collision image (paper Sec. III-B, obstacles "inflated" by the drone radius r): the first
  distance along the ray at which it comes within r of an obstacle. Inflated spheres are spheres of
  radius R + r (analytic). A box or cylinder inflated by r is convex, so along a ray f(t) = sdf(t) - r
  is convex; Newton's method started from the left of the first root never overshoots it (the
  tangent of a convex function lies below it) and converges quadratically; a non-negative slope
  means the ray moves away and cannot hit. The start is the entry into a conservative bound (the
  box grown by r, the cylinder grown by r in radius and length).

Depth is along the principal axis z_C divided by d_max, in [0, 1]; 1 = nothing within d_max. A ray
starting inside an (inflated) obstacle has depth 0.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from colpred_daemon.geometry import CameraModel, Pose

from .scene import KIND_BOX, KIND_CYLINDER, Primitives, Scene

wp.config.log_level = wp.LOG_WARNING  # no banner on stdout (CLIs print JSON there)

BIG = wp.constant(1.0e30)
# Newton iterations for the inflated surface; convergence tolerance in metres (well under the
# uint16 quantization of the dataset, d_max / 65535 = 7.6e-5 m at 5 m).
NEWTON_ITERS = wp.constant(32)
NEWTON_TOL = wp.constant(1.0e-5)
# Accept a ray that is still this close after NEWTON_ITERS (only grazing rays get there).
NEWTON_ACCEPT = wp.constant(1.0e-3)


@wp.func
def axis_interval(o: float, d: float, h: float) -> wp.vec2:
    if wp.abs(d) < 1.0e-12:
        if wp.abs(o) <= h:
            return wp.vec2(-BIG, BIG)
        return wp.vec2(BIG, -BIG)
    inv = 1.0 / d
    a = (-h - o) * inv
    b = (h - o) * inv
    return wp.vec2(wp.min(a, b), wp.max(a, b))


@wp.func
def box_interval(o: wp.vec3, d: wp.vec3, h: wp.vec3) -> wp.vec2:
    ix = axis_interval(o[0], d[0], h[0])
    iy = axis_interval(o[1], d[1], h[1])
    iz = axis_interval(o[2], d[2], h[2])
    return wp.vec2(wp.max(ix[0], wp.max(iy[0], iz[0])), wp.min(ix[1], wp.min(iy[1], iz[1])))


@wp.func
def cylinder_interval(o: wp.vec3, d: wp.vec3, radius: float, half_length: float) -> wp.vec2:
    a = d[0] * d[0] + d[1] * d[1]
    rad = wp.vec2(-BIG, BIG)
    if a < 1.0e-12:
        if o[0] * o[0] + o[1] * o[1] > radius * radius:
            return wp.vec2(BIG, -BIG)
    else:
        # Closest approach to the axis, then the half chord: no cancellation near the silhouette.
        tc = -(o[0] * d[0] + o[1] * d[1]) / a
        px = o[0] + tc * d[0]
        py = o[1] + tc * d[1]
        h2 = radius * radius - (px * px + py * py)
        if h2 < 0.0:
            return wp.vec2(BIG, -BIG)
        hw = wp.sqrt(h2 / a)
        rad = wp.vec2(tc - hw, tc + hw)
    iz = axis_interval(o[2], d[2], half_length)
    return wp.vec2(wp.max(rad[0], iz[0]), wp.min(rad[1], iz[1]))


@wp.func
def sphere_interval(o: wp.vec3, d: wp.vec3, radius: float) -> wp.vec2:
    tc = -wp.dot(o, d)
    p = o + tc * d
    h2 = radius * radius - wp.dot(p, p)
    if h2 < 0.0:
        return wp.vec2(BIG, -BIG)
    hw = wp.sqrt(h2)
    return wp.vec2(tc - hw, tc + hw)


@wp.func
def box_sdf_slope(q: wp.vec3, d: wp.vec3, h: wp.vec3) -> wp.vec2:
    """(signed distance, its derivative along unit direction d) for a box of half extents h."""
    c = wp.vec3(wp.clamp(q[0], -h[0], h[0]), wp.clamp(q[1], -h[1], h[1]), wp.clamp(q[2], -h[2], h[2]))
    diff = q - c
    dist = wp.length(diff)
    if dist > 0.0:
        return wp.vec2(dist, wp.dot(diff, d) / dist)
    inside = wp.max(wp.abs(q[0]) - h[0], wp.max(wp.abs(q[1]) - h[1], wp.abs(q[2]) - h[2]))
    return wp.vec2(inside, -1.0)


@wp.func
def cylinder_sdf_slope(q: wp.vec3, d: wp.vec3, radius: float, half_length: float) -> wp.vec2:
    rho = wp.sqrt(q[0] * q[0] + q[1] * q[1])
    scale = 0.0
    if rho > radius:
        scale = 1.0 - radius / rho
    diff = wp.vec3(q[0] * scale, q[1] * scale, q[2] - wp.clamp(q[2], -half_length, half_length))
    dist = wp.length(diff)
    if dist > 0.0:
        return wp.vec2(dist, wp.dot(diff, d) / dist)
    inside = wp.max(rho - radius, wp.abs(q[2]) - half_length)
    return wp.vec2(inside, -1.0)


@wp.func
def newton_hit(kind: int, o: wp.vec3, d: wp.vec3, prm: wp.vec3, r: float, t0: float, t_lim: float) -> float:
    """First t in [t0, t_lim) where the convex primitive's sdf - r <= 0, else BIG."""
    t = t0
    result = BIG
    f = float(BIG)
    exhausted = int(1)
    for _it in range(NEWTON_ITERS):
        q = o + t * d
        fs = wp.vec2(0.0, 0.0)
        if kind == 0:
            fs = box_sdf_slope(q, d, prm)
        else:
            fs = cylinder_sdf_slope(q, d, prm[0], prm[1])
        f = fs[0] - r
        if f <= NEWTON_TOL:
            result = t
            exhausted = 0
            break
        if fs[1] >= -1.0e-9:  # moving away: a convex f has no root further on
            exhausted = 0
            break
        t = t - f / fs[1]
        if t >= t_lim:
            exhausted = 0
            break
    if exhausted != 0 and f < NEWTON_ACCEPT:
        result = t
    return result


@wp.kernel
def render_kernel(
    kinds: wp.array(dtype=wp.int32),
    rel_centers: wp.array(dtype=wp.vec3),
    bound_radii: wp.array(dtype=float),
    local_origins: wp.array(dtype=wp.vec3),
    local_rots: wp.array(dtype=wp.mat33),
    params: wp.array(dtype=wp.vec3),
    n_prims: int,
    r_wc: wp.mat33,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    d_max: float,
    radius: float,
    do_raw: int,
    do_inflated: int,
    depth: wp.array(dtype=float),
    collision: wp.array(dtype=float),
):
    """Per pixel; per primitive j the host precomputes (float64, then cast):
    rel_centers = centre - camera origin (W), bound_radii = circumscribed radius + inflation,
    local_origins = camera origin in the primitive frame, local_rots = j_R_W @ W_R_C."""
    tid = wp.tid()
    row = tid / width
    col = tid - row * width
    dc = wp.vec3((float(col) + 0.5 - cx) / fx, (float(row) + 0.5 - cy) / fy, 1.0)
    n = wp.length(dc)
    dcu = dc / n
    dw = r_wc * dcu
    # Unit-direction ray length at which the depth along z_C reaches d_max.
    t_lim = d_max * n
    best_raw = t_lim
    best_inf = t_lim
    for j in range(n_prims):
        # Cheap reject against the bounding sphere (rotation invariant, so in W).
        oc = rel_centers[j]
        rb = bound_radii[j]
        b = wp.dot(oc, dw)
        c = wp.dot(oc, oc) - rb * rb
        disc = b * b - c
        if disc < 0.0:
            continue
        t_entry = b - wp.sqrt(disc)
        if b + wp.sqrt(disc) < 0.0:
            continue
        if t_entry >= wp.max(best_raw, best_inf):
            continue
        o = local_origins[j]
        d = local_rots[j] * dcu
        kind = kinds[j]
        prm = params[j]
        if do_raw != 0 and t_entry < best_raw:
            iv = wp.vec2(BIG, -BIG)
            if kind == 0:
                iv = box_interval(o, d, prm)
            elif kind == 1:
                iv = cylinder_interval(o, d, prm[0], prm[1])
            else:
                iv = sphere_interval(o, d, prm[0])
            if iv[0] <= iv[1] and iv[1] >= 0.0:
                t = wp.max(iv[0], 0.0)
                if t < best_raw:
                    best_raw = t
        if do_inflated != 0 and t_entry < best_inf:
            if kind == 2:
                iv = sphere_interval(o, d, prm[0] + radius)
                if iv[0] <= iv[1] and iv[1] >= 0.0:
                    t = wp.max(iv[0], 0.0)
                    if t < best_inf:
                        best_inf = t
            else:
                bound = wp.vec2(BIG, -BIG)
                if kind == 0:
                    bound = box_interval(o, d, prm + wp.vec3(radius, radius, radius))
                else:
                    bound = cylinder_interval(o, d, prm[0] + radius, prm[1] + radius)
                if bound[0] <= bound[1] and bound[1] >= 0.0:
                    t0 = wp.max(bound[0], 0.0)
                    if t0 < best_inf:
                        t = newton_hit(kind, o, d, prm, radius, t0, wp.min(best_inf, bound[1]))
                        if t < best_inf:
                            best_inf = t
    if do_raw != 0:
        depth[tid] = wp.min(best_raw / t_lim, 1.0)
    if do_inflated != 0:
        collision[tid] = wp.min(best_inf / t_lim, 1.0)


def _bound_radii(prims: Primitives) -> np.ndarray:
    """Circumscribed sphere radius of each primitive (box: |h|, cylinder: hypot(R, L), sphere: R)."""
    p = prims.params
    return np.where(
        prims.kind == KIND_BOX, np.linalg.norm(p, axis=1),
        np.where(prims.kind == KIND_CYLINDER, np.hypot(p[:, 0], p[:, 1]), p[:, 0]),
    )


class DepthRenderer:
    """Renders normalized depth images of a Scene from camera poses W_T_C (optical frame)."""

    def __init__(self, camera: CameraModel | None = None, device: str | None = None) -> None:
        wp.init()
        self.camera = camera or CameraModel()
        self.device = device or ("cuda:0" if wp.is_cuda_available() else "cpu")
        if self.device.startswith("cuda") and not wp.is_cuda_available():
            raise ValueError("CUDA device requested but warp finds no CUDA driver/GPU")
        n = self.camera.width * self.camera.height
        self._depth = wp.zeros(n, dtype=float, device=self.device)
        self._coll = wp.zeros(n, dtype=float, device=self.device)

    def _launch(self, scene: Scene | Primitives, camera_pose: Pose, radius: float, raw: bool, inflated: bool) -> None:
        prims = scene.primitives() if isinstance(scene, Scene) else scene
        if not radius >= 0.0:
            raise ValueError(f"inflation radius must be >= 0 m, got {radius}")
        m = len(prims)
        dev = self.device
        origin = np.asarray(camera_pose.p, dtype=float)
        r_wc = np.asarray(camera_pose.rot, dtype=float)
        if m:
            rel = prims.center - origin
            local_o = np.einsum("mji,mj->mi", prims.rot, -rel)  # j_R_W (o - c)
            local_r = np.einsum("mji,jk->mik", prims.rot, r_wc)  # j_R_W W_R_C
            bounds = _bound_radii(prims) + radius
            kind, params = prims.kind, prims.params
        else:  # bind non-empty arrays; n_prims = 0 skips them
            rel, local_o, params = (np.zeros((1, 3)),) * 3
            local_r, bounds, kind = np.zeros((1, 3, 3)), np.zeros(1), np.zeros(1, np.int32)
        f32 = np.float32
        cam = self.camera
        wp.launch(
            render_kernel,
            dim=cam.width * cam.height,
            inputs=[
                wp.array(kind.astype(np.int32), dtype=wp.int32, device=dev),
                wp.array(rel.astype(f32), dtype=wp.vec3, device=dev),
                wp.array(bounds.astype(f32), dtype=float, device=dev),
                wp.array(local_o.astype(f32), dtype=wp.vec3, device=dev),
                wp.array(local_r.astype(f32), dtype=wp.mat33, device=dev),
                wp.array(params.astype(f32), dtype=wp.vec3, device=dev),
                m, wp.mat33(*r_wc.astype(f32).flatten()), float(cam.fx), float(cam.fy),
                float(cam.cx), float(cam.cy), cam.width, float(cam.d_max), float(radius),
                int(raw), int(inflated), self._depth, self._coll,
            ],
            device=dev,
        )

    def render(self, scene: Scene | Primitives, camera_pose: Pose, inflate: float = 0.0) -> np.ndarray:
        """float32 (H, W) normalized depth; ``inflate=r`` gives the collision image."""
        if inflate > 0.0:
            self._launch(scene, camera_pose, inflate, raw=False, inflated=True)
            return self._coll.numpy().reshape(self.camera.shape).copy()
        self._launch(scene, camera_pose, 0.0, raw=True, inflated=False)
        return self._depth.numpy().reshape(self.camera.shape).copy()

    def render_pair(self, scene: Scene | Primitives, camera_pose: Pose, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(raw depth, collision image), both float32 (H, W), from one kernel launch."""
        self._launch(scene, camera_pose, radius, raw=True, inflated=True)
        shape = self.camera.shape
        return self._depth.numpy().reshape(shape).copy(), self._coll.numpy().reshape(shape).copy()
