"""The collision field the guidance layer looks at: is a camera position free, for this image?

:class:`CollisionField` is what the layer needs; :class:`NetworkField` asks the NMPC's own head
(``NeuralNMPC.collision_logits``: the same C0 transform and range limit as the OCP's nodes), the
simulator's oracle answers with exact geometry (tools.sim.controllers.ExactField).
"""
from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from ...geometry import Pose


class CollisionField(Protocol):
    half_fov: float  # horizontal half FOV of the camera (rad)

    def view(self) -> Pose | None:
        """W_T_C of the image the field belongs to; None before the first image."""

    def free(self, points_w: np.ndarray) -> np.ndarray:
        """(K,) bool: is a camera at each of the W points (K, 3) free of collision."""


def frozen(field: CollisionField) -> CollisionField:
    """The field of the current image, frozen (it answers for that image whatever arrives
    next: safe to query on another thread), if the field can be frozen (``frozen()``); else the
    field itself (test doubles, queried where they are asked)."""
    freeze = getattr(field, "frozen", None)
    return field if freeze is None else freeze()


class _FrozenImageField:
    """A field of one image (the controller's :class:`ImageField`: its code, camera pose and,
    when made, its frame's profile), safe to query on another thread."""

    def __init__(self, image: Any, half_fov: float) -> None:
        self.image = image
        self.half_fov = float(half_fov)

    def view(self) -> Pose | None:
        return None if self.image is None else self.image.c0

    def _held(self) -> Any:
        if self.image is None:
            raise ValueError("no image yet")
        return self.image


class _ControllerField:
    """A field of the controller's current image."""

    def __init__(self, ctrl: Any) -> None:
        self.ctrl = ctrl
        camera = getattr(getattr(ctrl, "head", None), "camera", None)
        self.half_fov = float(camera.alpha_h) if camera is not None else math.pi / 4

    def view(self) -> Pose | None:
        return self.ctrl.image_pose


class FrozenNetworkField(_FrozenImageField):
    """:class:`NetworkField` of one image."""

    def __init__(self, image: Any, free_logit: float, half_fov: float) -> None:
        super().__init__(image, half_fov)
        self.free_logit = float(free_logit)

    def free(self, points_w: np.ndarray) -> np.ndarray:
        return self._held().logits(points_w) <= self.free_logit


class NetworkField(_ControllerField):
    """The network's field, from the controller that holds the current image's code."""

    def __init__(self, ctrl: Any, margin_logit: float = 0.0) -> None:
        super().__init__(ctrl)
        self.margin = float(margin_logit)

    def free(self, points_w: np.ndarray) -> np.ndarray:
        return self.ctrl.collision_logits(points_w) <= self.ctrl.free_logit - self.margin

    def frozen(self) -> FrozenNetworkField:
        return FrozenNetworkField(self.ctrl.image_field(), self.ctrl.free_logit - self.margin,
                                  self.half_fov)


class FrozenDepthField(_FrozenImageField):
    """:class:`DepthField` of one image: its horizon profile seen from its camera pose."""

    SURFACE_EVERY = 4  # columns between the surface points a clearance is measured to

    def __init__(self, image: Any, clearance_m: float, half_fov: float) -> None:
        super().__init__(image, half_fov)
        self.clearance_m = float(clearance_m)

    def free(self, points_w: np.ndarray) -> np.ndarray:
        image = self._held()
        pts = np.asarray(points_w, dtype=float).reshape(-1, 3)
        profile = image.profile
        if profile is None:  # an image without a profile says nothing is free
            return np.zeros(len(pts), bool)
        cam = profile.camera
        view = image.c0
        pc = (pts - view.p) @ view.rot  # camera frame (optical: z forward)
        x, z = pc[:, 0], pc[:, 2]
        _, col = cam.project(pc)
        ok = (z > 0) & (np.abs(x) < z * math.tan(cam.alpha_h)) & (z < cam.d_max)
        ok &= z < profile.z[col]  # in front of its column's surface (not behind a wall)
        surf = profile.surface_xz(self.SURFACE_EVERY)
        if len(surf) and ok.any():
            q = np.stack([x[ok], z[ok]], axis=1)
            d2 = ((q[:, None, :] - surf[None, :, :]) ** 2).sum(axis=2).min(axis=1)
            ok[ok] = d2 > self.clearance_m ** 2
        return ok


class DepthField(_ControllerField):
    """The depth frame's own field (guidance ``field: depth``): a camera position is free when
    the image sees it, in front of the surface in its column, and ``clearance_m`` from every
    surface of the frame's horizon profile (perception/profile.py). It needs the controller's
    image to carry its profile (the daemon attaches one when this field is chosen)."""

    def __init__(self, ctrl: Any, clearance_m: float) -> None:
        super().__init__(ctrl)
        self.clearance_m = float(clearance_m)

    def free(self, points_w: np.ndarray) -> np.ndarray:
        return self.frozen().free(points_w)

    def frozen(self) -> FrozenDepthField:
        return FrozenDepthField(self.ctrl.image_field(), self.clearance_m, self.half_fov)


def camera_yaw(view: Pose) -> float:
    """Yaw (rad, ENU) of the optical axis z_C of a camera pose."""
    axis = view.rot[:, 2]
    return math.atan2(axis[1], axis[0])


def ray_samples(field: CollisionField, origin: np.ndarray, yaws: np.ndarray, start: float,
                step: float, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples every ``step`` from ``start`` to ``depth`` (m) along horizontal rays from
    ``origin`` at world ``yaws``: (free (H, S) bool, sample depths (S,)). One field query."""
    ds = np.arange(start, depth + 1e-9, step)
    u = np.stack([np.cos(yaws), np.sin(yaws), np.zeros_like(yaws)], axis=1)  # (H, 3)
    pts = origin[None, None, :] + ds[None, :, None] * u[:, None, :]  # (H, S, 3)
    ok = np.asarray(field.free(pts.reshape(-1, 3)), dtype=bool).reshape(len(yaws), len(ds))
    return ok, ds


def ray_free_depths(field: CollisionField, origin: np.ndarray, yaws: np.ndarray,
                    start: float, step: float, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Free depth (m) of horizontal rays from ``origin`` at world ``yaws``: the depth of the last
    free sample before the first blocked one (``depth`` if none is blocked; ``start`` less a step
    if the first is). Returns (free depths (H,), sample depths (S,)). One field query."""
    ok, ds = ray_samples(field, origin, yaws, start, step, depth)
    first_blocked = np.where(ok.all(axis=1), len(ds), np.argmin(ok, axis=1))
    free = np.where(first_blocked == 0, max(start - step, 0.0), ds[np.maximum(first_blocked - 1, 0)])
    free = np.where(first_blocked == len(ds), depth, free)
    return free, ds
