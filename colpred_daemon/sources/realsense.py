"""Intel RealSense D4xx depth (and T265 pose where the installed librealsense supports it).

``pyrealsense2`` is imported only when a RealSense source is built, so the rest of the daemon works
without it. Frames are read on a worker thread (``wait_for_frames`` blocks) via the clock's
``run_blocking``; intrinsics come from the device's stream profile.
"""
from __future__ import annotations

from typing import Any, AsyncIterator

import numpy as np

from ..geometry import PoseSample
from ..timebase import Clock
from .base import DepthFrame, Intrinsics, SourceError


def _import_rs() -> Any:
    try:
        import pyrealsense2 as rs  # type: ignore[import-not-found]
    except ImportError:
        raise SourceError("camera source 'realsense' needs pyrealsense2 "
                          "(pip install 'colpred-daemon[realsense]')") from None
    return rs


class RealSenseDepthSource:
    def __init__(self, width: int = 480, height: int = 270, fps: int = 30,
                 serial: str | None = None, timeout_ms: int = 1000) -> None:
        self.rs = _import_rs()
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self.timeout_ms = timeout_ms
        self._pipe: Any = None
        self._scale = 0.001
        self._intr: Intrinsics | None = None

    def _start(self) -> None:
        rs = self.rs
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        self._pipe = rs.pipeline()
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as e:
            raise SourceError(f"realsense: cannot start depth stream ({e})") from None
        self._scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        vp = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        i = vp.get_intrinsics()
        # librealsense's ppx/ppy are pixel-centre coordinates; ours are pixel-edge (+0.5).
        self._intr = Intrinsics(i.width, i.height, i.fx, i.fy, i.ppx + 0.5, i.ppy + 0.5)

    def _read(self) -> np.ndarray | None:
        try:
            frames = self._pipe.wait_for_frames(self.timeout_ms)
        except RuntimeError:
            return None  # timeout: the daemon sees stale depth and reacts
        d = frames.get_depth_frame()
        if not d:
            return None
        return np.asanyarray(d.get_data()).astype(np.float32) * self._scale

    def frames(self, clock: Clock) -> AsyncIterator[DepthFrame]:
        return self._gen(clock)

    async def _gen(self, clock: Clock) -> AsyncIterator[DepthFrame]:
        await clock.run_blocking(self._start)
        seq = 0
        try:
            while True:
                depth = await clock.run_blocking(self._read, lane="background")
                if depth is None:
                    continue
                seq += 1
                # Stamp on arrival: the D455's exposure-to-host latency (~ one frame) is small
                # against the pose history span; use the device timestamp once clocks are synced.
                yield DepthFrame(depth, clock.now(), seq, self._intr)  # type: ignore[arg-type]
        finally:
            try:
                self._pipe.stop()
            except Exception:
                pass


class T265PoseSource:
    """Pose from a T265 (supported by librealsense <= 2.53 only). T265 frame: x right, y up,
    z backward; converted to W = ENU-like with z up, B = FLU."""

    def __init__(self, serial: str | None = None) -> None:
        self.rs = _import_rs()
        if not hasattr(self.rs.stream, "pose"):
            raise SourceError("pose source 't265': installed librealsense has no pose stream")
        self.serial = serial

    def poses(self, clock: Clock) -> AsyncIterator[PoseSample]:
        return self._gen(clock)

    async def _gen(self, clock: Clock) -> AsyncIterator[PoseSample]:
        rs = self.rs
        pipe = rs.pipeline()
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.pose)
        try:
            await clock.run_blocking(pipe.start, cfg)
        except RuntimeError as e:
            raise SourceError(f"t265: cannot start pose stream ({e})") from None
        # T265 axes (x right, y up, z back) -> FLU/ENU-like: x_w = -z, y_w = -x, z_w = y.
        m = np.array([[0, 0, -1], [-1, 0, 0], [0, 1, 0]], float)
        from ..geometry import quat_to_rot, rot_to_quat

        try:
            while True:
                frames = await clock.run_blocking(pipe.wait_for_frames, 1000, lane="background")
                pf = frames.get_pose_frame()
                if not pf:
                    continue
                d = pf.get_pose_data()
                p = m @ np.array([d.translation.x, d.translation.y, d.translation.z])
                v = m @ np.array([d.velocity.x, d.velocity.y, d.velocity.z])
                r = quat_to_rot(np.array([d.rotation.w, d.rotation.x, d.rotation.y,
                                          d.rotation.z]))
                yield PoseSample(clock.now(), p, rot_to_quat(m @ r @ m.T), v)
        finally:
            pipe.stop()
