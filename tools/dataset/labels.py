"""The paper's labeller g(I, a) and the point samplers (Sec. III), for numpy arrays and torch tensors.

All points are *normalized* (``colpred_daemon.geometry.normalize_points``): in these coordinates
the FOV F is |a_x| <= a_z, |a_y| <= a_z, 0 < a_z <= 1, and a pixel column is
floor((a_x / a_z + 1) * W / 2) (the pinhole projection with cx = W/2, fx = (W/2) / tan(alpha_h)).

label = 1 (collision) if the point is outside F, beyond d_max, or at/behind the inflated surface
(a_z >= collision image at its pixel); 0 in front of it; and 0 inside the safe ball of radius
``safe_radius`` (metres) around the camera centre O_C, whatever the rest says (the NMPC needs the
current position classified free, paper Sec. III-C).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from colpred_daemon.geometry import CameraModel, normalize_points


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def label_points(collision_depth: Any, a_norm: Any, camera: CameraModel, safe_radius: float) -> Any:
    """Labels (B, P) in {0, 1} (uint8 numpy or torch.uint8) for normalized points (B, P, 3).

    ``collision_depth``: (B, H, W) normalized collision images (float in [0, 1]); numpy or torch
    (both arguments the same kind; torch tensors may live on any device).
    """
    torch_mode = _is_torch(a_norm)
    img = collision_depth if torch_mode else np.asarray(collision_depth)
    if not torch_mode:
        a_norm = np.asarray(a_norm)
    if img.ndim != 3 or a_norm.ndim != 3 or a_norm.shape[-1] != 3 or img.shape[0] != a_norm.shape[0]:
        raise ValueError(f"expected images (B,H,W) and points (B,P,3), got {tuple(img.shape)} and {tuple(a_norm.shape)}")
    b, h, w = img.shape
    if (h, w) != camera.shape:
        raise ValueError(f"image shape {(h, w)} does not match the camera {camera.shape}")
    # Metric scale of the normalized axes, for the safe ball |p| < safe_radius.
    sx, sy, sz = (1.0 / v for v in camera.scale)
    r2_max = safe_radius * safe_radius
    if torch_mode:
        return _label_torch(img, a_norm, h, w, sx, sy, sz, r2_max)
    return _label_numpy(img, a_norm, h, w, sx, sy, sz, r2_max)


def _label_numpy(img, a, h, w, sx, sy, sz, r2_max) -> np.ndarray:
    b = img.shape[0]
    a = a.astype(np.float32, copy=False)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    in_fov = (az > 0) & (az <= 1.0) & (np.abs(ax) <= az) & (np.abs(ay) <= az)
    inv = 1.0 / np.maximum(az, np.float32(1e-12))
    # Pixel of the point; truncation is floor here because values are clipped to >= 0 first.
    col = (ax * inv + 1.0) * np.float32(w / 2.0)
    np.clip(col, 0, w - 1, out=col)
    row = (ay * inv + 1.0) * np.float32(h / 2.0)
    np.clip(row, 0, h - 1, out=row)
    idx = row.astype(np.int64) * w + col.astype(np.int64)
    idx += (np.arange(b, dtype=np.int64) * (h * w))[:, None]
    surface = img.reshape(-1).take(idx)
    collide = ~in_fov | (az >= surface)
    r2 = (ax * np.float32(sx)) ** 2 + (ay * np.float32(sy)) ** 2 + (az * np.float32(sz)) ** 2
    collide &= r2 >= r2_max
    return collide.view(np.uint8)


def _label_torch(img, a, h, w, sx, sy, sz, r2_max):
    import torch

    b = img.shape[0]
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    in_fov = (az > 0) & (az <= 1.0) & (ax.abs() <= az) & (ay.abs() <= az)
    inv = 1.0 / az.clamp_min(1e-12)
    col = ((ax * inv + 1.0) * (w / 2.0)).clamp_(0, w - 1).long()
    row = ((ay * inv + 1.0) * (h / 2.0)).clamp_(0, h - 1).long()
    idx = row * w + col
    surface = torch.gather(img.reshape(b, h * w), 1, idx).to(a.dtype)
    collide = ~in_fov | (az >= surface)
    r2 = (ax * sx) ** 2 + (ay * sy) ** 2 + (az * sz) ** 2
    collide &= r2 >= r2_max
    return collide.to(torch.uint8)


def _uniform(gen: Any, shape: tuple[int, ...], lo: Any, hi: Any) -> Any:
    if isinstance(gen, np.random.Generator):
        return gen.uniform(lo, hi, size=shape)
    import torch

    u = torch.rand(shape, generator=gen, device=gen.device, dtype=torch.float64)
    return lo + (hi - lo) * u


def _normal(gen: Any, shape: tuple[int, ...]) -> Any:
    if isinstance(gen, np.random.Generator):
        return gen.normal(size=shape)
    import torch

    return torch.randn(shape, generator=gen, device=gen.device, dtype=torch.float64)


def _stack(gen: Any, parts: list[Any], axis: int = -1) -> Any:
    if isinstance(gen, np.random.Generator):
        return np.stack(parts, axis=axis)
    import torch

    return torch.stack(parts, dim=axis)


def _finish(gen: Any, pts_cam: Any, camera: CameraModel) -> Any:
    a = normalize_points(camera, pts_cam)
    if isinstance(gen, np.random.Generator):
        return a.astype(np.float32)
    import torch

    return a.to(torch.float32)


def sample_safe_ball(gen: Any, b: int, p: int, camera: CameraModel, safe_radius: float) -> Any:
    """(b, p, 3) normalized points uniform in the ball of radius safe_radius (m) around O_C."""
    v = _normal(gen, (b, p, 3))
    norm = (v * v).sum(-1, keepdims=True) ** 0.5 if isinstance(gen, np.random.Generator) else v.norm(dim=-1, keepdim=True)
    rad = safe_radius * _uniform(gen, (b, p, 1), 0.0, 1.0) ** (1.0 / 3.0)
    return _finish(gen, v / norm * rad, camera)


def sample_training_points(
    gen: Any,
    b: int,
    p: int,
    camera: CameraModel,
    safe_radius: float = 0.1,
    safe_fraction: float = 0.05,
    margin_h: float = 0.2,
    margin_v: float = 0.2,
    radius_factor: float = 1.2,
) -> Any:
    """Training points (b, p, 3), normalized (paper Sec. III-C).

    Uniform in spherical coordinates (radius in [0, radius_factor * d_max], azimuth in
    +-(alpha_h + margin_h), elevation in +-(alpha_v + margin_v), about the optical axis), a volume
    larger than the FOV so that the network also learns label 1 just outside it; the last
    round(safe_fraction * p) points of each row are uniform in the safe ball.
    ``gen``: numpy Generator (returns float32 numpy) or torch.Generator (float32 tensor on its device).
    """
    if b < 0 or p < 0:
        raise ValueError(f"point counts must be >= 0, got b={b}, p={p}")
    n_safe = int(round(safe_fraction * p))
    n_sph = p - n_safe
    az_max = min(camera.alpha_h + margin_h, math.pi)
    el_max = min(camera.alpha_v + margin_v, math.pi / 2)
    rad = _uniform(gen, (b, n_sph), 0.0, radius_factor * camera.d_max)
    az = _uniform(gen, (b, n_sph), -az_max, az_max)
    el = _uniform(gen, (b, n_sph), -el_max, el_max)
    if isinstance(gen, np.random.Generator):
        cos, sin = np.cos, np.sin
    else:
        import torch

        cos, sin = torch.cos, torch.sin
    # Camera frame: x right, y down, z forward; azimuth about y, elevation towards y.
    pts = _stack(gen, [rad * cos(el) * sin(az), rad * sin(el), rad * cos(el) * cos(az)])
    a = _finish(gen, pts, camera)
    if n_safe == 0:
        return a
    ball = sample_safe_ball(gen, b, n_safe, camera, safe_radius)
    if isinstance(gen, np.random.Generator):
        return np.concatenate([a, ball], axis=1)
    import torch

    return torch.cat([a, ball], dim=1)


def sample_frustum_points(gen: Any, b: int, p: int, camera: CameraModel) -> Any:
    """Evaluation points (b, p, 3), normalized, uniform in the FOV pyramid F (volume-uniform)."""
    if b < 0 or p < 0:
        raise ValueError(f"point counts must be >= 0, got b={b}, p={p}")
    # In normalized coordinates F is a square pyramid; density of a_z is 3 a_z^2 on (0, 1].
    az = (1.0 - _uniform(gen, (b, p), 0.0, 1.0)) ** (1.0 / 3.0)
    ax = az * _uniform(gen, (b, p), -1.0, 1.0)
    ay = az * _uniform(gen, (b, p), -1.0, 1.0)
    a = _stack(gen, [ax, ay, az])
    if isinstance(gen, np.random.Generator):
        return a.astype(np.float32)
    import torch

    return a.to(torch.float32)
