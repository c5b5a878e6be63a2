"""Sources and link helpers without hardware: RealSense (fake pyrealsense2 module), clock offset
of MAVLink telemetry, mock camera faults."""
from __future__ import annotations

import asyncio
import sys
import types

import numpy as np
import pytest

from colpred_daemon.runtime.clock import SimClock
from colpred_daemon.sources.base import SourceError
from colpred_daemon.vehicle.mavsdk_link import ClockOffset


def test_realsense_missing_driver_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails
    from colpred_daemon.sources.realsense import RealSenseDepthSource

    with pytest.raises(SourceError, match="needs pyrealsense2"):
        RealSenseDepthSource()


def _fake_rs(n_frames=3, w=480, h=270):
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(depth="depth")
    rs.format = types.SimpleNamespace(z16="z16")
    state = {"n": 0, "stopped": False, "enabled": None}

    class Intr:
        width, height, fx, fy, ppx, ppy = w, h, 300.0, 310.0, 239.5, 134.5

    class Profile:
        def get_device(self):
            return types.SimpleNamespace(first_depth_sensor=lambda: types.SimpleNamespace(
                get_depth_scale=lambda: 0.001))

        def get_stream(self, s):
            return types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(
                get_intrinsics=lambda: Intr()))

    class Frame:
        def __init__(self, k):
            self.k = k

        def __bool__(self):
            return True

        def get_data(self):
            return np.full((h, w), 1000 + self.k, np.uint16)

    class Pipeline:
        def start(self, cfg):
            return Profile()

        def wait_for_frames(self, timeout):
            state["n"] += 1
            if state["n"] == 2:
                raise RuntimeError("Frame didn't arrive within 1000")
            return types.SimpleNamespace(get_depth_frame=lambda: Frame(state["n"]))

        def stop(self):
            state["stopped"] = True

    class Config:
        def enable_stream(self, *a):
            state["enabled"] = a

        def enable_device(self, s):
            pass

    rs.pipeline, rs.config = Pipeline, Config
    return rs, state


def test_realsense_frames_intrinsics_and_timeouts(monkeypatch):
    rs, state = _fake_rs()
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    from colpred_daemon.sources.realsense import RealSenseDepthSource

    src = RealSenseDepthSource(480, 270, 30)

    async def main():
        clock = SimClock()
        out = []
        gen = src.frames(clock)
        async for f in gen:
            out.append(f)
            if len(out) == 2:
                break
        await gen.aclose()
        return out

    frames = asyncio.run(main())
    assert state["enabled"] == ("depth", 480, 270, "z16", 30)
    f = frames[0]
    assert f.depth_m.dtype == np.float32 and f.depth_m[0, 0] == pytest.approx(1.001)
    assert (f.intrinsics.fx, f.intrinsics.cx, f.intrinsics.cy) == (300.0, 240.0, 135.0)
    assert [fr.seq for fr in frames] == [1, 2]  # the timed-out read was skipped, not a crash
    assert state["stopped"]


def test_clock_offset_maps_vehicle_time_and_exposes_delay():
    off = ClockOffset()
    # vehicle clock 100 s behind ours, packets 2-5 ms in flight
    for k in range(50):
        t_v = k * 0.02
        off.map(t_v, t_v + 100.0 + 0.002 + 0.003 * (k % 2))
    assert off.offset == pytest.approx(100.002, abs=1e-4)
    # then the link adds 0.3 s: the mapped stamp stays at the capture time -> the pose is old
    t_v = 1.0
    stamp = off.map(t_v, t_v + 100.302)
    assert (t_v + 100.302) - stamp == pytest.approx(0.3, abs=1e-3)


def test_mock_camera_pause_and_bad_frames():
    from colpred_daemon.geometry import CameraModel
    from colpred_daemon.sources.mock import MockDepthSource

    src = MockDepthSource(camera=CameraModel(32, 18, 0.785, 0.442, 5.0), rate_hz=10.0,
                          max_frames=6, bad_every=3)

    async def main():
        clock = SimClock()
        got = []

        async def consume():
            async for f in src.frames(clock):
                got.append((round(clock.now(), 3), f.seq, bool(np.isnan(f.depth_m).any())))
                if f.seq == 2:
                    src.paused = True

        t = asyncio.create_task(consume())
        await clock.advance_to(0.5)
        src.paused = False
        await clock.advance_to(2.0)
        await t
        return got

    got = asyncio.run(main())
    assert [g[1] for g in got] == [1, 2, 3, 4, 5, 6]
    assert got[2][0] >= 0.5  # nothing while paused
    assert [g[2] for g in got] == [False, False, True, False, False, True]


def test_mock_camera_follows_the_device_depth_convention():
    """No hit within d_max reads a far return (free), holes read 0; no_hit_m=0 is a blind device."""
    from colpred_daemon.geometry import CameraModel
    from colpred_daemon.sources.base import BEYOND_RANGE_FACTOR
    from colpred_daemon.sources.mock import Cylinder, MockDepthSource

    cam = CameraModel(64, 36, 0.785, 0.442, 5.0)

    def first(**kw) -> np.ndarray:
        src = MockDepthSource(camera=cam, rate_hz=10.0, max_frames=1, cylinders=(Cylinder(3.0, 0.0, 0.5),),
                              **kw)

        async def main():
            clock = SimClock()
            async for f in src.frames(clock):
                return f.depth_m

        return asyncio.run(main())

    d = first()
    pillar = d < cam.d_max
    assert 0.1 < pillar.mean() < 0.6 and (d[pillar] > 2.0).all()
    assert (d[~pillar] == BEYOND_RANGE_FACTOR * cam.d_max).all() and not (d == 0).any()
    holed = first(hole_fraction=0.05, seed=1)
    assert (holed == 0).mean() == pytest.approx(0.05, abs=0.03)
    blind = first(no_hit_m=0.0)
    assert ((blind == 0) == ~pillar).all()
def test_mock_camera_empty_world_costs_no_ray_casting(monkeypatch):
    """No geometry: every pixel reads the no-hit value (what ray casting gives), without casting
    130k rays per frame on the daemon's CPU (issue 15: the mock's own cost aged its frames)."""
    from colpred_daemon.geometry import CameraModel, CameraMount, Pose
    from colpred_daemon.sources import mock
    from colpred_daemon.sources.mock import Cylinder, MockDepthSource, render_depth

    cam = CameraModel(32, 18, 0.785, 0.442, 5.0)
    far = render_depth(cam, CameraMount().camera_pose(Pose.identity()),
                       (Cylinder(100.0, 0.0, 0.5),), None, no_hit_m=7.5)  # ray cast, no hit
    assert np.array_equal(render_depth(cam, Pose.identity(), (), None, no_hit_m=7.5), far)
    monkeypatch.setattr(mock, "render_depth", lambda *a, **k: pytest.fail("ray cast"))
    src = MockDepthSource(camera=cam, rate_hz=10.0, max_frames=3)

    async def main():
        clock = SimClock()
        got = []

        async def consume():
            async for f in src.frames(clock):
                got.append(f)

        t = asyncio.create_task(consume())
        await clock.advance_to(1.0)
        await t
        return got

    got = asyncio.run(main())
    assert len(got) == 3 and all(f.depth_m.shape == (18, 32) for f in got)
    assert all(np.all(f.depth_m == f.depth_m.flat[0]) and f.depth_m.flat[0] > cam.d_max
               for f in got)  # the far return everywhere (default no_hit_m)
