"""Simulated depth camera rigidly mounted on the simulated quadrotor.

The camera frame is ``W_T_C = W_T_B(true) * B_T_C(mount)``: the body's roll and pitch (which come
from its acceleration, see :mod:`tools.sim.vehicle`) tilt the view exactly as on the real drone.
Frames are rendered from the *true* pose at each capture instant with
:class:`tools.worlds.render.DepthRenderer` (the daemon pairs them with its *estimated* pose, as in
flight), then pass through the camera's parts (:mod:`tools.sim.sensing`: no-return ranges, stereo
shadows, edge holes, z^2 noise, random holes, frame drops, latency), in order, with one seeded
generator (same seed, same bytes).

A frame is what a device delivers: float32 metres along z_C on the device grid, 0 = no
measurement, a depth beyond d_max = free up to d_max, stamped with its capture time, and it
arrives at capture + latency exactly. :class:`SimDepthSource` (simulated time) and
``tools.sim.realtime.WallDepthSource`` (wall clock) are the daemon's ``DepthSource`` over it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Protocol

import numpy as np

from colpred_daemon.geometry import CameraModel, CameraMount, Pose
from colpred_daemon.sources.base import BEYOND_RANGE_FACTOR, DepthFrame, Intrinsics

from .sensing import CameraEffect, Optics


class Renderer(Protocol):
    def render(self, scene: Any, camera_pose: Pose, inflate: float = 0.0) -> np.ndarray: ...


_RENDERERS: dict[tuple, Any] = {}


def shared_renderer(camera: CameraModel) -> Any:
    """One warp renderer per camera per process (its device buffers are reused across episodes)."""
    from tools.worlds.render import DepthRenderer

    key = tuple(sorted(camera.to_dict().items()))
    if key not in _RENDERERS:
        _RENDERERS[key] = DepthRenderer(camera)
    return _RENDERERS[key]


def device_depth_m(depth: np.ndarray, d_max: float) -> np.ndarray:
    """Normalized sim image (1 = nothing within d_max, 0 = hole) -> device metres (0 = hole), as an
    ideal device reads it: nothing within d_max is a far return (see ``BEYOND_RANGE_FACTOR``)."""
    d = np.float32(d_max)
    return np.where(depth < 1.0, depth * d, d * np.float32(BEYOND_RANGE_FACTOR)).astype(np.float32)


@dataclass(frozen=True)
class SimCameraParams:
    """Capture rate (Hz), the camera's parts in the order they act, and the seed of its noise."""

    rate_hz: float = 30.0
    effects: tuple[CameraEffect, ...] = ()
    seed: int = 0

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"camera rate_hz must be > 0, got {self.rate_hz}")
        for e in self.effects:
            if not isinstance(e, CameraEffect):
                raise ValueError(f"camera effects must be tools.sim.sensing parts, got {e!r}")
            e.validate()

    @property
    def latency_s(self) -> float:
        return float(sum(e.delay_s for e in self.effects))

    def render_range_m(self, d_max: float) -> float:
        return max([float(d_max)] + [float(e.render_range_m) for e in self.effects])


@dataclass(frozen=True)
class SimFrame:
    """One delivered frame: device depth (metres, 0 = no measurement), capture stamp, and the true
    camera pose W_T_C (for plots and tests; the daemon never gets it)."""

    depth_m: np.ndarray
    stamp: float
    camera_pose: Pose
    index: int


class SimDepthCamera:
    """Captures on a fixed schedule (capture k at t0 + k / rate) and delivers at capture + latency.

    Lockstep use: advance time to :attr:`next_event` (the next capture or arrival), then call
    :meth:`poll(t, body_pose)`: it captures the frames whose capture time has come (from the
    pose given for that instant) and returns those whose arrival time has come, in order.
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
        # The renderer looks as far as the farthest-ranging part needs (a surface between d_max and
        # that range is a measurement the device makes); an ideal camera renders to d_max.
        self.render_camera = replace(camera, d_max=self.params.render_range_m(camera.d_max))
        self.renderer = renderer if renderer is not None else shared_renderer(self.render_camera)
        self.optics = Optics(camera.width, camera.height, camera.fx, camera.d_max)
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

    @property
    def next_event(self) -> float:
        """The next instant something happens: a capture or a frame's arrival."""
        arrivals = [f.stamp + self.params.latency_s for f in self._pending]
        return min([self.next_capture, *arrivals])

    def start_at(self, t0: float) -> None:
        """Put capture 0 at ``t0`` (a camera switched on at that time); before the first poll."""
        self._t0 = float(t0)

    def camera_pose(self, body_pose: Pose) -> Pose:
        """W_T_C of the rigidly mounted camera for the body pose W_T_B (tilt included)."""
        return self.mount.camera_pose(body_pose)

    def render(self, body_pose: Pose) -> tuple[np.ndarray, Pose]:
        """Noise-free normalized depth (by the render range) seen from the body pose, and the
        camera pose used."""
        cam_pose = self.camera_pose(body_pose)
        depth = np.asarray(self.renderer.render(self.visible_primitives(cam_pose), cam_pose),
                           dtype=np.float32)
        self.rendered += 1
        return depth, cam_pose

    def visible_primitives(self, cam_pose: Pose):
        """The primitives whose bounding sphere reaches into the view (within the render range,
        not behind).

        The renderer's cost grows with the number of primitives per pixel; culling the rest is
        exact (a primitive entirely farther than the range or behind the image plane cannot be hit).
        """
        prims = self._prims
        if len(prims) == 0:
            return prims
        rel = prims.center - cam_pose.p
        dist = np.linalg.norm(rel, axis=1)
        ahead = rel @ cam_pose.rot[:, 2]  # along the optical axis z_C
        keep = (dist - self._bound < self.render_camera.d_max) & (ahead > -self._bound)
        if keep.all():
            return prims
        return type(prims)(prims.kind[keep], prims.center[keep], prims.rot[keep], prims.params[keep])

    def device_image(self, depth: np.ndarray) -> np.ndarray:
        """A rendered image (normalized by the render range) through the camera's parts, as the
        device delivers it (float32 metres, 0 = no measurement)."""
        if not self.params.effects:  # ideal: exactly today's conversion, byte for byte
            return device_depth_m(depth, self.render_camera.d_max)
        r = np.float32(self.render_camera.d_max)
        truth = np.where(depth < 1.0, (depth * r).astype(np.float64), np.inf)
        z = truth.copy()
        for e in self.params.effects:
            z = e.corrupt(z, truth, self._rng, self.optics)
        far = np.float32(self.camera.d_max * BEYOND_RANGE_FACTOR)  # nothing hit, nothing said 0
        return np.where(np.isfinite(z), z, far).astype(np.float32)

    def capture(self, body_pose: Pose) -> tuple[np.ndarray, Pose]:
        """One device frame (metres) from the body pose, and the true camera pose."""
        depth, cam_pose = self.render(body_pose)
        return self.device_image(depth), cam_pose

    def poll(self, t: float, body_pose_at: Callable[[float], Pose] | Pose) -> list[SimFrame]:
        """Capture due frames (pose at capture time) and return the frames arrived by ``t``."""
        while self.next_capture <= t + 1e-9:
            tc = self.next_capture
            # Draw the drops before rendering, so a dropped frame costs nothing and the random
            # stream does not depend on image content; every part draws (no short-circuit).
            drops = [e.drops(self._rng) for e in self.params.effects]
            self._index += 1
            if any(drops):
                self.dropped += 1
                continue
            pose = body_pose_at(tc) if callable(body_pose_at) else body_pose_at
            depth_m, cam_pose = self.capture(pose)
            self._pending.append(SimFrame(depth_m, tc, cam_pose, self._index - 1))
        lat = self.params.latency_s
        ready = [f for f in self._pending if f.stamp + lat <= t + 1e-9]
        self._pending = [f for f in self._pending if f.stamp + lat > t + 1e-9]
        return ready


class SimSourceBase:
    """What the simulator's ``DepthSource`` implementations share: the camera, device intrinsics,
    the delivered-frame count and ``frames(clock)``. The frames are the camera's, each yielded at
    its arrival time (capture + latency) with its capture stamp. Subclasses say how to get the
    true body pose at a capture instant (``_body_pose``) and how to run a poll (inline or off the
    loop). ``render=False`` delivers empty frames (metres, 0 = no data) on the capture schedule."""

    def __init__(self, camera: SimDepthCamera, render: bool = True) -> None:
        self.camera = camera
        self.render = render
        self.intr = Intrinsics.from_camera(camera.camera)
        self.delivered = 0
        self.empty = np.zeros(camera.camera.shape, np.float32)

    def frames(self, clock: Any):
        return self._gen(clock)

    def _body_pose(self, t: float) -> Pose:  # pragma: no cover - interface
        raise NotImplementedError

    async def _poll(self, t: float) -> list[SimFrame]:
        return self.camera.poll(t, self._body_pose)

    async def _gen(self, clock: Any):
        cam = self.camera
        seq = 0
        k = 0
        while True:
            if not self.render:  # same schedule, no image: for controllers the image cannot steer
                k += 1
                await clock.sleep_until(cam.next_capture + k / cam.params.rate_hz)
                seq += 1
                self.delivered += 1
                yield DepthFrame(self.empty, clock.now(), seq, self.intr)
                continue
            await clock.sleep_until(cam.next_event)
            for f in await self._poll(clock.now()):
                seq += 1
                self.delivered += 1
                yield DepthFrame(f.depth_m, f.stamp, seq, self.intr)


class SimDepthSource(SimSourceBase):
    """``DepthSource`` of the simulated camera on simulated time. ``state_fn(t)`` returns the true
    vehicle state at simulated time t (stepping the vehicle there)."""

    def __init__(self, camera: SimDepthCamera, state_fn: Any, render: bool = True) -> None:
        super().__init__(camera, render)
        self.state_fn = state_fn

    def _body_pose(self, t: float) -> Pose:
        st = self.state_fn(t)  # the vehicle exactly at the capture instant
        return Pose(np.asarray(st.p, float), np.asarray(st.q, float))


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
