"""Image-based collision images (every observed point inflated by the drone radius)."""
import math
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_from_euler
from tools.dataset.image_labels import collision_from_depth

CAM = CameraModel()
R = 0.25


def test_fronto_parallel_wall_is_pulled_in_by_the_radius():
    d = 2.0
    img = np.full(CAM.shape, d / CAM.d_max, np.float32)
    col = collision_from_depth(img, CAM, R) * CAM.d_max
    h, w = CAM.shape
    # Straight ahead the nearest ball is the one of the point on the axis: d - r.
    assert col[h // 2, w // 2] == pytest.approx(d - R, abs=0.01)
    # The balls' envelope of a plane is the plane moved by r along its normal; at the image
    # border the unseen part of the wall is missing, so it is a little farther there.
    # Thinning error: at most tol between two kept balls, 2 tol amid four (tol = 1 cm).
    assert np.abs(col[20:-20, 40:-40] - (d - R)).max() < 0.02
    assert np.all(col >= d - R - 0.01) and np.all(col <= d)


def test_no_return_is_free_and_a_near_point_blocks_everything():
    assert np.all(collision_from_depth(np.ones(CAM.shape, np.float32), CAM, R) == 1.0)
    img = np.ones(CAM.shape, np.float32)
    img[100, 200] = 0.2 / CAM.d_max  # a surface point within the radius of the camera
    assert np.all(collision_from_depth(img, CAM, R) == 0.0)


def test_a_small_object_grows_by_the_radius_and_is_exact_against_dense():
    cam = CameraModel(96, 54, CAM.alpha_h, CAM.alpha_v, CAM.d_max)
    img = np.ones(cam.shape, np.float32)
    img[20:26, 40:46] = 3.0 / cam.d_max
    fast = collision_from_depth(img, cam, R, grid=1)
    dense = collision_from_depth(img, cam, R, tol=1e-7, grid=1)
    grown = fast < 1.0
    # Thinning moves the outline by at most a block: few grazing pixels differ.
    off = np.abs(fast - dense) * cam.d_max > 0.02
    assert off.sum() <= 0.1 * grown.sum()
    assert grown.sum() > 6 * 6 * 4  # the silhouette widens by about r f / z = 2 px per side
    assert fast[22, 42] * cam.d_max == pytest.approx(3.0 - R, abs=0.01)


def test_never_nearer_than_the_exact_collision_image():
    from tools.worlds.render import DepthRenderer
    from tools.worlds.scene import Scene

    scene = Scene.from_dict({"obstacles": [
        {"type": "box", "center": [3.0, 0.5, 1.0], "half_extents": [0.25, 0.25, 1.0]},
        {"type": "sphere", "center": [2.0, -0.6, 1.2], "radius": 0.3},
        {"type": "box", "center": [5.5, 0.0, 1.0], "half_extents": [0.1, 4.0, 2.0]}]})
    pose = CameraMount((0, 0, 0), 0.0).camera_pose(Pose(np.array([0.0, 0.0, 1.0]),
                                                        quat_from_euler(0.0, 0.0, 0.0)))
    depth, exact = DepthRenderer(CAM, device="cpu").render_pair(scene, pose, R)
    img = collision_from_depth(depth, CAM, R)
    # The visible surface is part of the obstacles: its inflation is never nearer than theirs
    # (up to the coarse grid's block minimum, at most 2 px of outline).
    near = (exact - img) * CAM.d_max
    assert np.mean(near > 0.02) < 0.01
    assert np.mean(np.abs(img - exact) * CAM.d_max < 0.05) > 0.8


def test_rejects_a_wrong_shape():
    with pytest.raises(ValueError, match="does not match the camera"):
        collision_from_depth(np.ones((10, 10), np.float32), CAM, R)
