"""Simulated depth camera rigidly mounted on the simulated quadrotor.

The camera frame is ``W_T_C = W_T_B(true) * B_T_C(mount)``: the body's roll and pitch (which come
from its acceleration, see :mod:`tools.sim.vehicle`) tilt the view exactly as on the real drone.
Frames are rendered from the *true* pose (the daemon pairs them with its *estimated* pose, as in
flight) at ``rate_hz`` with :class:`tools.worlds.render.DepthRenderer`.

Imperfections, all optional and seeded (same seed, same frames):

* ``noise_std``: stereo-like depth noise, std ``noise_std * z^2`` metres at depth ``z`` metres
  (a Realsense's error grows with the square of the range); values stay clipped to [0, 1].
* ``hole_fraction``: that fraction of pixels invalid (0, like the D455's holes, for the daemon's
  hole filling to deal with).
* ``dropout_prob``: probability that a frame is not delivered at all.
* ``latency_s``: delivery delay after capture (the frame keeps its capture stamp).

Images use the project's convention: float32 (H, W), depth along z_C / d_max, 1 = no return.
:class:`SimDepthSource` is the daemon's ``DepthSource`` (frames in metres, like a RealSense: 0 = no
data, i.e. the holes above; a surface beyond d_max reads as a depth beyond d_max, see
:func:`device_depth_m`) on the daemon's clock, rendered at each capture instant from the true
vehicle state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from colpred_daemon.geometry import CameraModel, CameraMount, Pose
from colpred_daemon.sources.base import DepthFrame, Intrinsics


class Renderer(Protocol):
    def render(self, scene: Any, camera_pose: Pose, inflate: float = 0.0) -> np.ndarray: ...


# What the simulated device reports where nothing lies within d_max: a measured depth beyond the
# model's range (a D455 measures well past the 5 m the model uses). The daemon's preprocessing
# reads it as "free up to d_max"; 0 would be a hole and get filled from the nearest surface.
BEYOND_RANGE_FACTOR = 2.0


def device_depth_m(depth: np.ndarray, d_max: float) -> np.ndarray:
    """Normalized sim image (1 = nothing within d_max, 0 = hole) -> device metres (0 = hole)."""
    d = np.float32(d_max)
    return np.where(depth < 1.0, depth * d, d * np.float32(BEYOND_RANGE_FACTOR)).astype(np.float32)


@dataclass(frozen=True)
class SimCameraParams:
    rate_hz: float = 30.0
    noise_std: float = 0.0  # m per m^2 of range
    hole_fraction: float = 0.0
    dropout_prob: float = 0.0
    latency_s: float = 0.0
    seed: int = 0

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"camera rate_hz must be > 0, got {self.rate_hz}")
        for name in ("noise_std", "latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"camera {name} must be >= 0, got {v}")
        for name in ("hole_fraction", "dropout_prob"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"camera {name} must be in [0, 1), got {v}")


@dataclass(frozen=True)
class SimFrame:
    """One delivered frame: normalized depth, capture stamp, the true camera pose W_T_C."""

    depth: np.ndarray
    stamp: float
    camera_pose: Pose
    index: int


class SimDepthCamera:
    """Renders frames on a fixed schedule from the pose given by ``pose_at(t) -> W_T_B``.

    Lockstep use: call :meth:`poll(t, body_pose)` after every vehicle step; it captures the frames
    whose capture time has come and returns those whose delivery time (capture + latency) has
    come, in order.
    """

    def __init__(
        self,
        scene: Any,
        camera: CameraModel,
        mount: CameraMount,
        params: SimCameraParams | None = None,
        renderer: Renderer | None = None,
        t0: float = 0.0,
    ) -> None:
        self.params = params or SimCameraParams()
        self.params.validate()
        self.scene = scene
        self.camera = camera
        self.mount = mount
        if renderer is None:
            from tools.worlds.render import DepthRenderer

            renderer = DepthRenderer(camera)
        self.renderer = renderer
        self._prims = scene.primitives() if hasattr(scene, "primitives") else scene
        self._bound = _bounding_radii(self._prims)
        self._rng = np.random.default_rng(self.params.seed)
        self._t0 = float(t0)
        self._index = 0  # frames captured or dropped so far; capture k happens at t0 + k / rate
        self._pending: list[SimFrame] = []
        self.rendered = 0
        self.dropped = 0

    @property
    def period(self) -> float:
        return 1.0 / self.params.rate_hz

    @property
    def next_capture(self) -> float:
        return self._t0 + self._index / self.params.rate_hz

    def camera_pose(self, body_pose: Pose) -> Pose:
        """W_T_C of the rigidly mounted camera for the body pose W_T_B (tilt included)."""
        return self.mount.camera_pose(body_pose)

    def render(self, body_pose: Pose) -> tuple[np.ndarray, Pose]:
        """Noise-free normalized depth seen from the body pose, and the camera pose used."""
        cam_pose = self.camera_pose(body_pose)
        depth = np.asarray(self.renderer.render(self.visible_primitives(cam_pose), cam_pose),
                           dtype=np.float32)
        self.rendered += 1
        return depth, cam_pose

    def visible_primitives(self, cam_pose: Pose):
        """The primitives whose bounding sphere reaches into the view (within d_max, not behind).

        The renderer's cost grows with the number of primitives per pixel; culling the rest is
        exact (a primitive entirely farther than d_max or behind the image plane cannot be hit).
        """
        prims = self._prims
        if len(prims) == 0:
            return prims
        rel = prims.center - cam_pose.p
        dist = np.linalg.norm(rel, axis=1)
        ahead = rel @ cam_pose.rot[:, 2]  # along the optical axis z_C
        keep = (dist - self._bound < self.camera.d_max) & (ahead > -self._bound)
        if keep.all():
            return prims
        return type(prims)(prims.kind[keep], prims.center[keep], prims.rot[keep], prims.params[keep])

    def _corrupt(self, depth: np.ndarray) -> np.ndarray:
        p = self.params
        out = depth
        if p.noise_std > 0:
            z_m = depth.astype(np.float64) * self.camera.d_max
            noisy = z_m + self._rng.standard_normal(depth.shape) * (p.noise_std * z_m * z_m)
            valid = depth < 1.0  # "no return" stays no return
            out = np.where(valid, np.clip(noisy / self.camera.d_max, 0.0, 1.0), 1.0)
            out = out.astype(np.float32)
        if p.hole_fraction > 0:
            holes = self._rng.random(depth.shape) < p.hole_fraction
            out = np.where(holes, np.float32(0.0), out).astype(np.float32)
        return out

    def poll(self, t: float, body_pose_at: Callable[[float], Pose] | Pose) -> list[SimFrame]:
        """Capture due frames (pose at capture time) and return the frames delivered by ``t``."""
        while self.next_capture <= t + 1e-9:
            tc = self.next_capture
            pose = body_pose_at(tc) if callable(body_pose_at) else body_pose_at
            # Draw the dropout before rendering, so a dropped frame costs nothing and the random
            # stream does not depend on image content.
            if self.params.dropout_prob > 0 and self._rng.random() < self.params.dropout_prob:
                self.dropped += 1
                self._index += 1
                continue
            depth, cam_pose = self.render(pose)
            self._pending.append(SimFrame(self._corrupt(depth), tc, cam_pose, self._index))
            self._index += 1
        ready = [f for f in self._pending if f.stamp + self.params.latency_s <= t + 1e-9]
        self._pending = [f for f in self._pending if f.stamp + self.params.latency_s > t + 1e-9]
        return ready


class SimSourceBase:
    """What the simulator's ``DepthSource`` implementations share: the camera, device intrinsics,
    the delivered-frame count and ``frames(clock)``; subclasses write ``_gen(clock)``.
    ``render=False`` delivers empty frames (metres, 0 = no data) on the same schedule."""

    def __init__(self, camera: SimDepthCamera, render: bool = True) -> None:
        self.camera = camera
        self.render = render
        self.intr = Intrinsics.from_camera(camera.camera)
        self.delivered = 0
        self.d_max = np.float32(camera.camera.d_max)
        self.empty = np.zeros(camera.camera.shape, np.float32)

    def frames(self, clock: Any):
        return self._gen(clock)

    async def _gen(self, clock: Any):  # pragma: no cover - interface
        raise NotImplementedError
        yield


class SimDepthSource(SimSourceBase):
    """``DepthSource`` of the simulated camera on simulated time. ``state_fn(t)`` returns the true
    vehicle state at simulated time t (stepping the vehicle there)."""

    def __init__(self, camera: SimDepthCamera, state_fn: Any, render: bool = True) -> None:
        super().__init__(camera, render)
        self.state_fn = state_fn

    async def _gen(self, clock: Any):
        cam = self.camera
        d_max, empty = self.d_max, self.empty
        seq = 0
        k = 0
        while True:
            if not self.render:  # same schedule, no image: for controllers the image cannot steer
                k += 1
                await clock.sleep_until(k / cam.params.rate_hz)
                seq += 1
                self.delivered += 1
                yield DepthFrame(empty, clock.now(), seq, self.intr)
                continue
            await clock.sleep_until(cam.next_capture)
            now = clock.now()
            st = self.state_fn(now)  # the vehicle exactly at the capture instant
            for f in cam.poll(now, Pose(np.asarray(st.p, float), np.asarray(st.q, float))):
                if cam.params.latency_s > 0:
                    await clock.sleep_until(f.stamp + cam.params.latency_s)
                seq += 1
                self.delivered += 1
                depth_m = device_depth_m(f.depth, d_max)
                yield DepthFrame(depth_m, f.stamp, seq, self.intr)


def _bounding_radii(prims) -> np.ndarray:
    """Radius of a sphere around each primitive's centre that contains it."""
    from tools.worlds.scene import KIND_BOX, KIND_CYLINDER

    out = np.empty(len(prims))
    for j in range(len(prims)):
        k, prm = int(prims.kind[j]), prims.params[j]
        if k == KIND_BOX:
            out[j] = float(np.linalg.norm(prm))
        elif k == KIND_CYLINDER:
            out[j] = float(math.hypot(prm[0], prm[1]))
        else:
            out[j] = float(prm[0])
    return out
