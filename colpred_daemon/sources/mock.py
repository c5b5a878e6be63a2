"""A mock depth camera for tests and demos: ray-cast vertical cylinders and a ground plane.

Device convention (docs/architecture.md, "Seams"): metres, 0 = no measurement, a depth beyond
d_max = free up to d_max. The mock's world is its pillars and optional ground inside open,
textured surroundings: a ray that hits nothing within d_max sees those surroundings farther away,
so it reads ``no_hit_m`` (default ``BEYOND_RANGE_FACTOR * d_max``, a far return), not 0. Set
``no_hit_m=0`` for a blind device (sky everywhere), as a D455 reads the sky; 0 otherwise only
comes from ``hole_fraction`` (stereo holes).

Deterministic for a seed. With ``body_pose_fn`` (returns the current W_T_B) it renders from the
vehicle's pose, which closes the loop against the fake PX4; without it the camera is static.
Faults for failsafe tests: ``paused`` (no frames: stale depth), ``bad_every`` (every n-th frame is
NaN-filled, which preprocessing must reject).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import AsyncIterator, Callable, Sequence

import numpy as np

from ..geometry import CameraModel, CameraMount, Pose
from ..timebase import Clock
from .base import BEYOND_RANGE_FACTOR, DepthFrame, Intrinsics


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder (infinite height) at (x, y) in W, radius r (m)."""

    x: float
    y: float
    r: float


def render_depth(camera: CameraModel, cam_pose: Pose, cylinders: Sequence[Cylinder],
                 ground_z: float | None = 0.0, rays: np.ndarray | None = None,
                 no_hit_m: float = 0.0) -> np.ndarray:
    """Depth along z_C (m) of the first hit per pixel; ``no_hit_m`` where nothing is hit within
    d_max (0 by default: the bare geometry; the mock source passes its device reading)."""
    if not cylinders and ground_z is None:  # nothing to hit: every pixel reads no_hit_m
        return np.full((camera.height, camera.width), no_hit_m, np.float32)
    rays_c = camera.pixel_rays() if rays is None else rays  # (H, W, 3), z = 1
    d = rays_c.reshape(-1, 3) @ cam_pose.rot.T  # world directions, scaled so that t = z_C depth
    o = cam_pose.p
    t_best = np.full(d.shape[0], np.inf)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    for c in cylinders:
        ox, oy = o[0] - c.x, o[1] - c.y
        b = 2 * (ox * d[:, 0] + oy * d[:, 1])
        cc = ox * ox + oy * oy - c.r * c.r
        disc = b * b - 4 * a * cc
        ok = (disc >= 0) & (a > 1e-12)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t = np.where(ok, (-b - sq) / (2 * np.where(a > 1e-12, a, 1.0)), np.inf)
        t = np.where(t > 1e-6, t, np.inf)
        t_best = np.minimum(t_best, t)
    if ground_z is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ground_z - o[2]) / d[:, 2]
        t_best = np.minimum(t_best, np.where(t > 1e-6, t, np.inf))
    t_best[t_best > camera.d_max] = no_hit_m
    return t_best.reshape(camera.height, camera.width).astype(np.float32)


@dataclass
class MockDepthSource:
    camera: CameraModel = field(default_factory=CameraModel)
    mount: CameraMount = field(default_factory=CameraMount)
    rate_hz: float = 30.0
    cylinders: tuple[Cylinder, ...] = ()
    ground_z: float | None = None
    hole_fraction: float = 0.0  # random pixels dropped to 0, like stereo holes
    no_hit_m: float | None = None  # reading where nothing is hit; None = BEYOND_RANGE_FACTOR * d_max
    noise_m: float = 0.0
    seed: int = 0
    body_pose_fn: Callable[[], Pose | None] | None = None
    max_frames: int | None = None
    bad_every: int = 0
    paused: bool = False

    def frames(self, clock: Clock) -> AsyncIterator[DepthFrame]:
        return self._gen(clock)

    async def _gen(self, clock: Clock) -> AsyncIterator[DepthFrame]:
        rng = np.random.default_rng(self.seed)
        intr = Intrinsics.from_camera(self.camera)
        rays = self.camera.pixel_rays()
        period = 1.0 / self.rate_hz
        no_hit = float(BEYOND_RANGE_FACTOR * self.camera.d_max if self.no_hit_m is None else self.no_hit_m)
        t_next = clock.now()
        seq = 0
        while self.max_frames is None or seq < self.max_frames:
            await clock.sleep_until(t_next)
            t_next += period
            if self.paused:
                continue
            stamp = clock.now()
            body = self.body_pose_fn() if self.body_pose_fn is not None else Pose.identity()
            if body is None:
                continue
            if not self.cylinders and self.ground_z is None:
                # An empty world reads no_hit everywhere: no ray casting, no worker hop. The
                # mock then costs what a real camera's driver costs the daemon (next to
                # nothing); ray-casting 480x270 rays took 9-190 ms a frame on 2 loaded cores,
                # and the frame aged by that before it reached the depth slot (issue 15).
                depth = np.full(self.camera.shape, no_hit, np.float32)
            else:
                depth = await clock.run_blocking(render_depth, self.camera,
                                                 self.mount.camera_pose(body), self.cylinders,
                                                 self.ground_z, rays, no_hit, lane="background")
            if self.noise_m > 0:
                hit = (depth > 0) & (depth <= self.camera.d_max)
                depth = np.where(hit, depth + rng.normal(0, self.noise_m, depth.shape),
                                 depth).astype(np.float32)
            if self.hole_fraction > 0:
                depth[rng.random(depth.shape) < self.hole_fraction] = 0.0
            seq += 1
            if self.bad_every and seq % self.bad_every == 0:
                depth = np.full_like(depth, np.nan)
            yield DepthFrame(depth, stamp, seq, intr)


@dataclass
class StaticPoseSource:
    """A pose source that holds one pose (bench/tests without a vehicle)."""

    pose: Pose = field(default_factory=Pose.identity)
    rate_hz: float = 100.0

    def poses(self, clock: Clock):
        return self._gen(clock)

    async def _gen(self, clock: Clock):
        from ..geometry import PoseSample

        t = clock.now()
        while True:
            await clock.sleep_until(t)
            yield PoseSample(clock.now(), self.pose.p.copy(), self.pose.q.copy(), np.zeros(3))
            t += 1.0 / self.rate_hz
