"""Warp depth renderer against analytic cases, and the inflated collision image."""
import math
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_from_euler
from tools.worlds.clearance import clearance
from tools.worlds.generators import ClutterParams, clutter_sample
from tools.worlds.render import DepthRenderer
from tools.worlds.scene import Box, Cylinder, Scene, Sphere, Wall

CAM = CameraModel(width=120, height=68)  # same FOV as the D455 setting, fewer pixels: fast tests
R = 0.25
TOL = 2e-6  # normalized depth (1e-5 m at d_max = 5 m); float32 kernel


@pytest.fixture(scope="module")
def renderer():
    return DepthRenderer(CAM, device="cpu")


def level_camera(p=(0.0, 0.0, 1.5), yaw=0.0, pitch=0.0) -> Pose:
    """W_T_C of a camera on a body at p with the given yaw/pitch (optical axis along body x)."""
    return CameraMount((0, 0, 0), 0.0).camera_pose(Pose(np.array(p, float), quat_from_euler(0.0, pitch, yaw)))


def world_rays(pose: Pose) -> np.ndarray:
    """(H*W, 3) unit ray directions in W, and the z_C component of each unit ray."""
    rays = CAM.pixel_rays().reshape(-1, 3)
    n = np.linalg.norm(rays, axis=1)
    return (rays / n[:, None]) @ pose.rot.T, 1.0 / n


def test_wall_at_known_distance_every_pixel(renderer):
    d = 2.0
    scene = Scene((Wall([d + 0.1, -20], [d + 0.1, 20], -10.0, 10.0, 0.2),))
    pose = level_camera()
    depth, coll = renderer.render_pair(scene, pose, R)
    assert depth.dtype == np.float32 and depth.shape == CAM.shape
    # A plane facing the camera is at the same depth along z_C for every pixel.
    assert np.abs(depth - d / CAM.d_max).max() < TOL
    # Inflation: a wall at d gives collision depth d - r (on axis and everywhere on the plane).
    assert np.abs(coll - (d - R) / CAM.d_max).max() < TOL
    assert np.array_equal(renderer.render(scene, pose), depth)
    assert np.array_equal(renderer.render(scene, pose, inflate=R), coll)


def test_nothing_in_range_is_one(renderer):
    scene = Scene((Wall([6.0, -20], [6.0, 20], -10.0, 10.0, 0.2),))
    depth, coll = renderer.render_pair(scene, level_camera(), R)
    assert np.all(depth == 1.0)
    assert np.all(coll == 1.0)  # inflated face at 5.65 m > d_max
    empty = renderer.render_pair(Scene(), level_camera(), R)
    assert np.all(empty[0] == 1.0) and np.all(empty[1] == 1.0)


def _sphere_depth(pose, c, rad):
    dirs, zc = world_rays(pose)
    oc = pose.p - np.asarray(c)
    b = dirs @ oc
    disc = b * b - (oc @ oc - rad * rad)
    t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    return np.minimum(t * zc / CAM.d_max, 1.0).reshape(CAM.shape)


def test_sphere_matches_analytic(renderer):
    pose = level_camera(yaw=0.2, pitch=-0.1)
    c, rad = np.array([3.0, 0.5, 1.8]), 0.6
    depth, coll = renderer.render_pair(Scene((Sphere(c, rad),)), pose, R)
    want, want_c = _sphere_depth(pose, c, rad), _sphere_depth(pose, c, rad + R)
    assert (want < 1).mean() > 0.05  # the sphere is in view
    assert np.abs(depth - want).max() < TOL
    assert np.abs(coll - want_c).max() < TOL


def _pillar_depth(pose, x, y, rad):
    """Tall vertical cylinder: a circle in the xy plane."""
    dirs, zc = world_rays(pose)
    o = pose.p[:2] - [x, y]
    dd = dirs[:, :2]
    a = (dd * dd).sum(1)
    b = dd @ o
    disc = b * b - a * (o @ o - rad * rad)
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / np.maximum(a, 1e-12), np.inf)
    return np.minimum(t * zc / CAM.d_max, 1.0).reshape(CAM.shape)


def test_off_axis_pillar_matches_analytic(renderer):
    pose = level_camera()
    x, y, rad = 2.5, 1.0, 0.3  # left of the optical axis (y left in ENU)
    scene = Scene((Cylinder([x, y, 1.5], rad, 50.0, "z"),))
    depth, coll = renderer.render_pair(scene, pose, R)
    want = _pillar_depth(pose, x, y, rad)
    assert 0.02 < (want < 1).mean() < 0.5
    assert np.abs(depth - want).max() < TOL
    assert np.abs(coll - _pillar_depth(pose, x, y, rad + R)).max() < TOL
    cols = np.nonzero((depth < 1).any(axis=0))[0]
    assert cols.max() < CAM.width / 2  # appears in the left half of the image


def test_camera_inside_obstacle_is_zero(renderer):
    depth, coll = renderer.render_pair(Scene((Box([0, 0, 1.5], [1, 1, 1]),)), level_camera(), R)
    assert np.all(depth == 0.0) and np.all(coll == 0.0)
    # Within r of an obstacle, but outside it: collision 0, raw depth positive.
    depth, coll = renderer.render_pair(Scene((Sphere([0.4, 0, 1.5], 0.2),)), level_camera(), R)
    assert np.all(coll == 0.0) and depth.min() > 0.0


def _first_within(scene, pose, ray, rad) -> float:
    """First depth z (normalized) where the ray gets within rad: 5 mm scan, then 0.05 mm refine."""
    zs = np.linspace(0.0, CAM.d_max, 1001)
    cl = clearance(scene, pose.transform(zs[:, None] * ray))
    hit = np.nonzero(cl <= rad)[0]
    if not hit.size:
        return 1.0
    if hit[0] == 0:
        return 0.0
    fine = np.linspace(zs[hit[0] - 1], zs[hit[0]], 101)
    cl = clearance(scene, pose.transform(fine[:, None] * ray))
    return fine[np.nonzero(cl <= rad)[0][0]] / CAM.d_max


def test_collision_image_matches_brute_force_on_clutter(renderer):
    """Random clutter scenes: first depth where a ray gets within r, by marching + exact clearance."""
    rng = np.random.default_rng(5)
    rays = CAM.pixel_rays().reshape(-1, 3)
    for s in range(3):
        scene, pose = clutter_sample(np.random.default_rng(s), ClutterParams(), R)
        depth, coll = renderer.render_pair(scene, pose, R)
        assert np.all(coll <= depth + 1e-7)
        for i in rng.integers(0, rays.shape[0], 40):
            for img, rad in ((coll, R), (depth, 0.0)):
                ref = _first_within(scene, pose, rays[i], rad)
                assert abs(img.reshape(-1)[i] - ref) < 2e-5, (s, i, rad)


def test_tilted_box_face_depth(renderer):
    """A box face tilted about the vertical: depth on the centre row follows the plane."""
    yaw = 0.4
    q = quat_from_euler(0, 0, yaw)
    c = np.array([3.0, 0.0, 1.5])
    scene = Scene((Box(c, [0.1, 10.0, 10.0], q),))
    pose = level_camera()
    depth = renderer.render(scene, pose)
    n = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # face normal; face plane n.x = n.c - 0.1
    dirs, zc = world_rays(pose)
    t = ((n @ c - 0.1) - n @ pose.p) / (dirs @ n)
    want = np.minimum(t * zc / CAM.d_max, 1.0).reshape(CAM.shape)
    assert np.abs(depth - want).max() < TOL


def test_rejects_negative_inflation(renderer):
    with pytest.raises(ValueError):
        renderer.render_pair(Scene(), level_camera(), -0.1)
