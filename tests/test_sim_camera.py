"""Simulated depth camera: rigid mount (tilts with the body), schedule, noise, dropouts, culling."""
from __future__ import annotations

import math

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_from_euler
from tools.sim.camera import SimCameraParams, SimDepthCamera
from tools.sim.sensing import FrameDrops, Latency, RandomHoles, StereoNoise
from tools.sim.vehicle import Quadrotor, VelocitySetpoint
from tools.worlds.scene import Cylinder, Scene, Wall

SMALL = CameraModel(width=96, height=54)


class RecordingRenderer:
    """Stands in for the warp renderer to observe the camera pose it is asked for."""

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        self.poses: list[Pose] = []

    def render(self, scene, camera_pose, inflate=0.0):
        self.poses.append(camera_pose)
        return np.full(self.camera.shape, 0.5, np.float32)


def wall_scene(x: float = 3.0) -> Scene:
    return Scene((Wall([x, -5.0], [x, 5.0], -5.0, 8.0, 0.2),), Pose(np.zeros(3) + [0, 0, 1.5], np.array([1.0, 0, 0, 0])))


def test_camera_pose_includes_body_tilt():
    rr = RecordingRenderer(SMALL)
    mount = CameraMount(position=(0.1, 0.0, 0.0), pitch=0.0)
    cam = SimDepthCamera(wall_scene(), SMALL, mount, renderer=rr)
    q = Quadrotor(position=(0, 0, 1.5))
    s = None
    for _ in range(20):  # accelerate forward: the body pitches nose-down
        s = q.step(0.01, VelocitySetpoint(forward=2.0))
    assert s.pitch > math.radians(5)
    cam.poll(0.0, s.pose)
    pose = rr.poses[-1]
    z_c = pose.rot[:, 2]  # optical axis in W
    # the optical axis points forward and *down* by the body pitch
    assert z_c[0] > 0.9
    assert math.asin(-z_c[2]) == pytest.approx(s.pitch, abs=1e-9)
    # camera position = body position + R_body @ mount offset
    np.testing.assert_allclose(pose.p, s.p + s.pose.rot @ np.array([0.1, 0.0, 0.0]), atol=1e-12)


def test_tilted_body_sees_the_wall_tilted():
    """Real render: a nose-down camera facing a wall (plane x = 2.9 m): z_C depth of a ray (u, v, 1)
    is 2.9 / (cos(pitch) - v sin(pitch)), so rows above the axis (v < 0) read *less* depth."""
    cam = SimDepthCamera(wall_scene(3.0), SMALL, CameraMount(position=(0.0, 0.0, 0.0)))
    level, _ = cam.render(Pose(np.array([0, 0, 1.5]), quat_from_euler(0, 0, 0)))
    tilted, _ = cam.render(Pose(np.array([0, 0, 1.5]), quat_from_euler(0, 0.2, 0)))
    # level: a plane perpendicular to the axis, depth constant = distance to its face
    assert np.allclose(level, (3.0 - 0.1) / SMALL.d_max, atol=1e-4)
    top, bottom = tilted[2].mean(), tilted[-3].mean()
    assert top < bottom
    v_top = (2 + 0.5 - SMALL.cy) / SMALL.fy
    assert top * SMALL.d_max == pytest.approx(2.9 / (math.cos(0.2) - v_top * math.sin(0.2)), abs=0.01)
    centre = tilted[SMALL.height // 2 - 1: SMALL.height // 2 + 1, SMALL.width // 2].mean()
    assert centre * SMALL.d_max == pytest.approx(2.9 / math.cos(0.2), abs=0.05)


def test_schedule_rate_latency_and_dropouts():
    rr = RecordingRenderer(SMALL)
    cam = SimDepthCamera(wall_scene(), SMALL, CameraMount(), SimCameraParams(rate_hz=30.0, effects=(Latency(0.02),)),
                         renderer=rr)
    got = []
    pose = Pose(np.array([0, 0, 1.5]), np.array([1.0, 0, 0, 0]))
    for k in range(101):  # 1 s at 100 Hz
        for f in cam.poll(k * 0.01, pose):
            got.append((k * 0.01, f.stamp))
    stamps = np.array([s for _, s in got])
    assert len(rr.poses) == 31  # captures at 0, 1/30, ..., 1.0
    np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=1e-9)
    assert all(t_del - st >= 0.02 - 1e-9 for t_del, st in got)  # delivered after the latency

    def delivered(seed: int) -> list[int]:
        c = SimDepthCamera(wall_scene(), SMALL, CameraMount(),
                           SimCameraParams(effects=(FrameDrops(0.3),), seed=seed), renderer=RecordingRenderer(SMALL))
        return [f.index for k in range(300) for f in c.poll(k / 30, pose)]

    a, b = delivered(3), delivered(3)
    assert a == b and 150 < len(a) < 270  # ~30 % of 300 frames dropped, reproducibly


def test_noise_and_holes_are_seeded_and_bounded():
    def frame(seed: int) -> np.ndarray:
        cam = SimDepthCamera(wall_scene(2.0), SMALL, CameraMount(position=(0, 0, 0)),
                             SimCameraParams(effects=(StereoNoise(0.01), RandomHoles(0.05)), seed=seed))
        return cam.poll(0.0, Pose(np.array([0, 0, 1.5]), np.array([1.0, 0, 0, 0])))[0].depth_m

    a, b, c = frame(0), frame(0), frame(1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.min() >= 0.0
    holes = a == 0.0
    assert 0.02 < holes.mean() < 0.08
    # depth noise std ~ k z^2 = 0.01 * 1.9^2 = 3.6 cm
    vals = a[~holes]
    assert np.std(vals) == pytest.approx(0.01 * 1.9 ** 2, rel=0.3)


def test_culling_is_exact():
    obs = tuple(Cylinder([x, y, 1.5], 0.2, 1.5, "z") for x in (-6.0, 1.0, 2.5, 4.0, 12.0) for y in (-1.0, 0.5))
    scene = Scene(obs)
    cam = SimDepthCamera(scene, SMALL, CameraMount(position=(0, 0, 0)))
    pose = cam.camera_pose(Pose(np.array([0, 0, 1.5]), quat_from_euler(0, 0, 0.1)))
    vis = cam.visible_primitives(pose)
    assert len(vis) < len(scene.obstacles)  # behind and far ones dropped
    full = cam.renderer.render(scene, pose)
    culled = cam.renderer.render(vis, pose)
    np.testing.assert_array_equal(full, culled)
