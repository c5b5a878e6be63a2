"""Simulated sensing parts (tools.sim.sensing): each effect's statistics or geometry, latency as
measured by the daemon's side, odometry drift, presets, flags and seeding."""
from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, CameraMount, Pose
from tools.sim.camera import SimCameraParams, SimDepthCamera, SimDepthSource
from tools.sim.sensing import (PRESETS, EdgeHoles, FrameDrops, Latency, NoReturn, OdometryDrift,
                               OdometryNoise, Optics, RandomHoles, StereoNoise, StereoShadow, preset,
                               with_overrides)
from tools.sim.vehicle import Odometry, OdometryParams, Quadrotor
from tools.worlds.scene import Scene, Wall

CAM = CameraModel()  # 480 x 270, fx ~ 240 px: the D455 mode of field-facts.md
OPTICS = Optics(CAM.width, CAM.height, CAM.fx, CAM.d_max)
LEVEL = Pose(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0, 0, 0]))


def flat(z: float) -> np.ndarray:
    return np.full(CAM.shape, z, dtype=float)


def near_box(bg: float = 4.0, fg: float = 1.0, cols=(200, 260), rows=(100, 170)) -> np.ndarray:
    t = flat(bg)
    t[rows[0]:rows[1], cols[0]:cols[1]] = fg
    return t


def test_stereo_noise_std_grows_with_z_squared():
    rng = np.random.default_rng(0)
    e = StereoNoise(k=0.0035)
    for z in (2.0, 4.0):
        out = e.corrupt(flat(z), flat(z), rng, OPTICS)
        std = float(np.std(out - z))
        assert std == pytest.approx(0.0035 * z * z, rel=0.02)  # 1.4 % of 4 m = 5.6 cm
        assert abs(float(np.mean(out - z))) < 0.002
    truth = flat(3.0)
    truth[:10] = 0.0
    truth[10:20] = np.inf
    out = e.corrupt(truth.copy(), truth, rng, OPTICS)
    assert (out[:10] == 0).all() and np.isinf(out[10:20]).all()  # holes and no-hit stay as they are


def test_random_holes_share():
    out = RandomHoles(0.05).corrupt(flat(2.0), flat(2.0), np.random.default_rng(1), OPTICS)
    assert (out == 0).mean() == pytest.approx(0.05, abs=0.003)


def test_edge_holes_lie_on_depth_edges_only():
    truth = near_box()
    out = EdgeHoles(jump=0.1, width_px=1).corrupt(truth.copy(), truth, None, OPTICS)
    holes = out == 0
    # the border of the box, one pixel on each side of each edge, and nothing else
    expect = np.zeros(CAM.shape, bool)
    expect[99:171, 199:261] = True
    expect[101:169, 201:259] = False
    np.testing.assert_array_equal(holes, expect)
    wide = EdgeHoles(jump=0.1, width_px=3).corrupt(truth.copy(), truth, None, OPTICS) == 0
    # width 3: the two edge pixels grown by 2 on each side, on both edges of the box
    np.testing.assert_array_equal(np.flatnonzero(wide[135]), [*range(197, 203), *range(257, 263)])
    # a slanted plane is not an edge: depth changes 0.5 % per pixel
    ramp = np.tile(np.linspace(2.0, 2.0 * 1.005 ** 479, 480), (270, 1))
    assert not (EdgeHoles(0.1).corrupt(ramp.copy(), ramp, None, OPTICS) == 0).any()


def test_stereo_shadow_left_of_near_objects_and_left_band():
    truth = near_box(bg=4.0, fg=1.0)
    out = StereoShadow(baseline_m=0.095).corrupt(truth.copy(), truth, None, OPTICS)
    row = out[135] == 0
    fb = CAM.fx * 0.095
    shadow = fb * (1 / 1.0 - 1 / 4.0)  # 17.1 px: the background hidden from the right imager
    band = fb / 4.0  # 5.7 px at the left border, outside the right image
    cols = np.flatnonzero(row)
    left_band = cols[cols < 100]
    beside = cols[(cols > 100) & (cols < 200)]
    assert len(left_band) == pytest.approx(band, abs=1)
    assert beside.max() == 199 and len(beside) == pytest.approx(shadow, abs=1)
    assert not row[200:].any()  # the object itself and its right side are seen by both imagers
    assert not (out[50] == 0)[10:].any()  # rows without a near object: only the border band
    mirrored = StereoShadow(0.095, side="left").corrupt(truth.copy(), truth, None, OPTICS)
    assert (mirrored[135, 260:277] == 0).all() and not (mirrored[135, 100:260] == 0).any()


def _wall_camera(x: float, effects, seed: int = 0, renderer=None) -> SimDepthCamera:
    scene = Scene((Wall([x, -40.0], [x, 40.0], -30.0, 30.0, 0.2),))
    return SimDepthCamera(scene, CAM, CameraMount(position=(0, 0, 0)),
                          SimCameraParams(effects=tuple(effects), seed=seed), renderer=renderer)


def test_no_return_reads_zero_and_far_surfaces_are_measured():
    ideal = _wall_camera(20.0, ()).capture(LEVEL)[0]
    assert (ideal == 2 * CAM.d_max).all()  # an ideal device: nothing within d_max = a far return
    far = _wall_camera(20.0, (NoReturn(range_m=6.0),)).capture(LEVEL)[0]
    assert (far == 0).all()  # nothing within the device's range: no measurement, like a D455
    beyond_dmax = _wall_camera(5.6, (NoReturn(range_m=6.0),)).capture(LEVEL)[0]  # face at 5.5 m
    assert beyond_dmax.min() == pytest.approx(5.5, abs=1e-3) and (beyond_dmax > CAM.d_max).all()
    too_near = _wall_camera(0.4, (NoReturn(range_m=6.0, min_m=0.4),)).capture(LEVEL)[0]  # at 0.3 m
    assert (too_near == 0).all()


class FlatRenderer:
    def render(self, scene, camera_pose, inflate=0.0):
        return np.full(CAM.shape, 0.5, np.float32)


def test_frame_drops_share_and_seed():
    def kept(seed: int) -> list[int]:
        cam = _wall_camera(3.0, (FrameDrops(0.25),), seed, FlatRenderer())
        return [f.index for k in range(400) for f in cam.poll(k / 30, LEVEL)]

    a = kept(4)
    assert a == kept(4) and a != kept(5)
    assert 1 - len(a) / 400 == pytest.approx(0.25, abs=0.06)


def test_latency_direct_engine_arrival_is_capture_plus_latency():
    cam = _wall_camera(3.0, (Latency(0.05),), renderer=FlatRenderer())
    arrivals = []
    while cam.next_event < 1.0:  # the direct engine steps from event to event
        t = cam.next_event
        arrivals += [(t, f.stamp) for f in cam.poll(t, LEVEL)]
    lat = np.array([t - s for t, s in arrivals])
    assert len(arrivals) == 29 and np.allclose(lat, 0.05, atol=1e-9)  # not 67 ms (the next capture)


def test_latency_daemon_source_arrival_is_capture_plus_latency():
    """The daemon's capture task sees each frame at capture + 50 ms exactly, stamped at capture."""
    from colpred_daemon.runtime.clock import SimClock

    cam = _wall_camera(3.0, (Latency(0.05),), renderer=FlatRenderer())
    quad = Quadrotor(position=(0, 0, 1.5))
    src = SimDepthSource(cam, lambda t: quad.step(max(0.0, t - quad.t)))

    async def run() -> list[tuple[float, float]]:
        clock = SimClock()
        got: list[tuple[float, float]] = []

        async def consume():
            async for fr in src.frames(clock):
                got.append((clock.now(), fr.stamp))

        task = asyncio.get_running_loop().create_task(consume())
        for k in range(1, 101):
            await clock.advance_to(k * 0.01)
        task.cancel()
        return got

    got = asyncio.run(run())
    lat = np.array([t - s for t, s in got])
    stamps = np.array([s for _, s in got])
    assert len(got) == 29 and np.allclose(lat, 0.05, atol=1e-9)
    np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=1e-9)  # capture instants, not arrivals


def _still_stream(params: OdometryParams, seconds: float) -> np.ndarray:
    base = Quadrotor(position=(0, 0, 1.5), yaw=0.3).state()
    odo = Odometry(params)
    n = int(round(seconds * params.rate_hz))
    return np.array([np.r_[s.p, s.v, s.yaw_rate] for s in
                     (odo.sample(replace(base, t=k / params.rate_hz)) for k in range(n + 1))])


def test_odometry_noise_std_and_seed():
    p = OdometryParams(effects=(OdometryNoise(pos_std=0.01, vel_std=0.03),), seed=2)
    a = _still_stream(p, 20.0)
    assert np.std(a[:, 0:3] - [0, 0, 1.5]) == pytest.approx(0.01, rel=0.1)
    assert np.std(a[:, 3:6]) == pytest.approx(0.03, rel=0.1)
    np.testing.assert_array_equal(a, _still_stream(p, 20.0))
    assert not np.array_equal(a, _still_stream(replace(p, seed=3), 20.0))


def test_odometry_drift_is_a_random_walk_of_the_expected_size():
    rw, seconds = 0.02, 4.0
    finals = np.array([_still_stream(OdometryParams(effects=(OdometryDrift(pos_rw=rw),), seed=s),
                                     seconds)[-1, :3] - [0, 0, 1.5] for s in range(120)])
    # per axis, after T s: std rw sqrt(T) = 4 cm; mean 0
    assert np.std(finals) == pytest.approx(rw * math.sqrt(seconds), rel=0.15)
    assert abs(np.mean(finals)) < 0.01
    one = _still_stream(OdometryParams(effects=(OdometryDrift(pos_rw=rw),), seed=0), seconds)
    steps = np.linalg.norm(np.diff(one[:, :3], axis=0), axis=1)
    assert steps.max() < 0.02  # slow: 50 Hz steps of rw sqrt(0.02 s) ~ 3 mm, not jumps


def test_yaw_drift_turns_the_estimated_frame_consistently():
    from colpred_daemon.geometry import quat_to_euler

    q = Quadrotor(position=(0, 0, 1.5))
    odo = Odometry(OdometryParams(effects=(OdometryDrift(yaw_rw=0.05),), seed=1))
    from tools.sim.vehicle import VelocitySetpoint

    first = odo.sample(q.state())
    for _ in range(150):  # 3 s flying forward at ~1 m/s
        st = q.step(0.02, VelocitySetpoint(forward=1.0))
        s = odo.sample(st)
    dyaw = quat_to_euler(s.q)[2] - st.yaw
    assert abs(dyaw) > 1e-3
    # the estimated displacement and velocity are the true ones turned by the same yaw drift
    ang = math.atan2(s.p[1] - first.p[1], s.p[0] - first.p[0]) - math.atan2(st.p[1], st.p[0] - 0.0)
    assert ang == pytest.approx(dyaw, abs=1e-6)
    assert math.atan2(s.v[1], s.v[0]) - math.atan2(st.v[1], st.v[0]) == pytest.approx(dyaw, abs=1e-6)


def test_d455_camera_same_seed_same_bytes():
    def frame(seed: int) -> bytes:
        cam = _wall_camera(3.0, PRESETS["d455"].camera, seed)
        fr = []
        t = 0.0
        while not fr:
            fr = cam.poll(t, LEVEL)
            t = cam.next_event
        return fr[0].depth_m.tobytes()

    assert frame(7) == frame(7) and frame(7) != frame(8)


def test_presets_and_flag_overrides():
    d455 = preset("d455")
    kinds = {type(p) for p in d455.camera}
    assert kinds == {NoReturn, StereoShadow, EdgeHoles, StereoNoise, RandomHoles, FrameDrops, Latency}
    assert next(p for p in d455.camera if isinstance(p, Latency)).seconds == 0.040
    assert next(p for p in d455.camera if isinstance(p, StereoNoise)).k == pytest.approx(0.0035)
    assert preset("ideal").camera == () and preset("ideal").odometry == ()
    s = with_overrides(d455, latency=0.06, holes=0, odom_drift=0.05)
    assert next(p for p in s.camera if isinstance(p, Latency)).seconds == 0.06
    assert not any(isinstance(p, RandomHoles) for p in s.camera)
    assert next(p for p in s.odometry if isinstance(p, OdometryDrift)).pos_rw == 0.05
    assert s.name == "d455+latency=0.06+holes=0+odom_drift=0.05"
    added = with_overrides(preset("ideal"), latency=0.03)
    assert added.camera == (Latency(0.03),)
    with pytest.raises(ValueError, match="unknown sensing preset 'd435'"):
        preset("d435")
    with pytest.raises(ValueError, match="FrameDrops.prob"):
        with_overrides(d455, dropout=1.5)


def test_cli_sensing_flags_reach_the_spec(capsys):
    from tools.sim.__main__ import build_base_spec, main, parse_args

    spec = build_base_spec(parse_args(["--sensing", "d455", "--latency", "0.05", "--hole-rule", "free"]))
    assert spec.sensing == "d455+latency=0.05" and spec.camera.latency_s == pytest.approx(0.05)
    assert spec.hole_rule == "free" and spec.preprocessor().large_hole == "free"
    assert any(isinstance(p, OdometryDrift) for p in spec.odometry.effects)
    assert main(["--sensing", "foggy", "--controller", "oracle"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown sensing preset 'foggy'" in err and len(err.splitlines()) == 1
    assert main(["--latency", "-1", "--controller", "oracle"]) == 2
    assert "Latency.seconds must be >= 0" in capsys.readouterr().err
