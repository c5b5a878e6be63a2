"""Depth preprocessing: IP-Basic hole filling, clipping/normalization, resampling, bad frames."""
from __future__ import annotations

import time

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, CameraMount, Pose
from colpred_daemon.perception.filling import DepthPreprocessor, check_depth, fill_holes
from colpred_daemon.sources.base import Intrinsics
from colpred_daemon.sources.mock import Cylinder, render_depth

CAM = CameraModel()


def _scene(cam=CAM):
    return render_depth(cam, CameraMount().camera_pose(Pose.identity()),
                        [Cylinder(3.0, 0.5, 0.4), Cylinder(2.0, -1.0, 0.3)], ground_z=-1.0)


def test_small_holes_filled_with_nearby_depth_and_no_return_is_one():
    d = _scene()
    rng = np.random.default_rng(0)
    holed = d.copy()
    holed[rng.random(d.shape) < 0.1] = 0.0
    out = DepthPreprocessor(CAM).process_array(holed)
    assert out.dtype == np.float32 and out.shape == CAM.shape
    assert out.min() >= 0.0 and out.max() <= 1.0
    valid = d > 0
    err = np.abs(out[valid] - d[valid] / CAM.d_max)
    assert np.median(err) < 0.005 and np.percentile(err, 95) < 0.03
    # far from any surface: still "no return" (only a band next to surfaces gets filled)
    import cv2
    far = cv2.distanceTransform((d == 0).astype(np.uint8), cv2.DIST_L2, 5) > 30
    assert far.sum() > 1000 and (out[far] == 1.0).all()


def test_filling_never_makes_obstacles_farther():
    d = _scene()
    holed = d.copy()
    holed[100:120, 150:200] = 0.0  # a large hole in front of surfaces
    out = DepthPreprocessor(CAM).process_array(holed)
    truth = np.where(d > 0, d / CAM.d_max, 1.0)
    # dilation of inverted depth spreads the nearer surface: conservative for avoidance
    assert (out <= truth + 0.02).mean() > 0.99


def test_clipping_beyond_dmax_and_min_depth():
    d = np.full(CAM.shape, 9.0, np.float32)  # beyond 5 m
    d[:, :10] = 0.05  # under the stereo minimum range: a hole
    d[:, 10:20] = 2.5
    out = DepthPreprocessor(CAM).process_array(d)
    assert np.allclose(out[:, 40:], 1.0)
    assert np.allclose(out[:, 12:18], 0.5)
    assert (out[:, :5] >= 0.49).all()  # hole filled from the 2.5 m neighbour, not 0.05 m


def test_resampling_other_intrinsics_keeps_z_depth():
    # a device with a wider FOV and another resolution, looking at a fronto-parallel wall at 3 m
    dev = CameraModel(640, 360, 0.9, 0.55, 5.0)
    wall = np.full(dev.shape, 3.0, np.float32)
    out = DepthPreprocessor(CAM).process_array(wall, Intrinsics.from_camera(dev))
    assert out.shape == CAM.shape and np.allclose(out, 0.6, atol=1e-6)
    # a cylinder renders to the same normalized image through either camera (up to pixels)
    a = DepthPreprocessor(CAM).process_array(_scene(dev), Intrinsics.from_camera(dev))
    b = DepthPreprocessor(CAM).process_array(_scene(CAM))
    assert np.mean(np.abs(a - b) < 0.02) > 0.97


def test_plus_inf_is_no_return_beyond_range_minus_inf_is_rejected():
    # ROS REP 117 (32FC1): +Inf = no return within range (free), -Inf = too close to measure
    d = _scene()
    far = np.zeros(d.shape, bool)
    far[:, :40] = True  # a band of sky at the left edge
    d[far] = np.inf
    out = DepthPreprocessor(CAM).process_array(d)
    assert np.all(out[:, :30] == 1.0)  # read free (not filled over from the scene beside it)
    ref = d.copy()
    ref[far] = 2.0 * CAM.d_max  # a measured far return: the same image
    assert np.array_equal(out, DepthPreprocessor(CAM).process_array(ref))
    d[5, 5] = -np.inf
    with pytest.raises(ValueError, match="-Inf"):
        DepthPreprocessor(CAM).process_array(d)


@pytest.mark.parametrize("bad, match", [
    (np.full(CAM.shape, np.nan, np.float32), "NaN"),
    (np.full((10, 10), 1.0, np.float32), "does not match"),
    (np.full(CAM.shape + (1,), 1.0, np.float32), "2-D"),
    (-np.ones(CAM.shape, np.float32), "negative"),
])
def test_bad_frames_raise_one_line(bad, match):
    with pytest.raises(ValueError, match=match):
        DepthPreprocessor(CAM).process_array(bad)


def test_fill_time_budget():
    d = _scene()
    d[np.random.default_rng(1).random(d.shape) < 0.05] = 0.0
    pre = DepthPreprocessor(CAM)
    for _ in range(5):
        pre.process_array(d)
    ts = []
    for _ in range(30):
        t = time.perf_counter()
        pre.process_array(d)
        ts.append(time.perf_counter() - t)
    # target 3 ms (docs/benchmarks.md); generous here because the test CPU is shared
    assert np.median(ts) < 0.010


def test_beyond_range_is_free_space_not_a_hole():
    # A pillar (columns 200-239 at 3 m) in front of open space. Measured beyond d_max, the open
    # space stays free right next to the pillar; reported as 0 (no data), IP-Basic fills it from
    # the pillar and the silhouette grows by ~15 px on each side.
    d = np.full(CAM.shape, 2.0 * CAM.d_max, np.float32)
    d[:, 200:240] = 3.0
    out = DepthPreprocessor(CAM).process_array(d)
    near_cols = out[:, 185:198]
    assert np.allclose(out[:, :180], 1.0) and np.allclose(out[:, 260:], 1.0)
    assert np.allclose(near_cols, 1.0)  # only the 2-px diamond dilation touches the edge
    assert np.allclose(out[:, 205:235], 0.6, atol=1e-6)
    holes = np.where(d > CAM.d_max, 0.0, d).astype(np.float32)
    grown = DepthPreprocessor(CAM).process_array(holes)
    assert (grown[:, 185:198] < 0.7).all()  # a hole next to a surface is filled from it


def _sky_and_pillar() -> np.ndarray:
    """A pillar at 3 m (columns 200-239), small stereo holes, and a wide no-return region (0) on
    the right, as a D455 shows open sky or a far corridor end."""
    d = np.full(CAM.shape, 2.0 * CAM.d_max, np.float32)
    d[:, 200:240] = 3.0
    d[:, 300:] = 0.0  # 270 x 180 px without a return
    d[50:53, 100:103] = 0.0  # a 9-px stereo hole in measured open space
    d[120:123, 215:218] = 0.0  # a 9-px hole on the pillar
    return d


@pytest.mark.parametrize("rule", ["fill", "free", "near"])
def test_large_hole_rules(rule):
    from colpred_daemon.perception.filling import DepthPreprocessor

    d = _sky_and_pillar()
    out = DepthPreprocessor(CAM, large_hole=rule, large_hole_px=2000).process_array(d)
    # small holes are always repaired from their surroundings
    assert out[121, 216] == pytest.approx(0.6, abs=1e-6) and out[51, 101] == 1.0
    region = out[:, 330:]
    if rule == "fill":  # IP-Basic: the pillar grows ~15 px into it; beyond reach it reads free
        assert (out[:, 300:310] == 1.0).all() and (region == 1.0).all()
    elif rule == "free":  # a wide region without a return is open space
        assert (out[:, 300:] == 1.0).all()
    else:  # near: the nearest measured depth on its border; the border is open space here
        assert (region == 1.0).all()
        d2 = d.copy()
        d2[:, 290:300] = 2.0  # a wall at 2 m on its border
        out2 = DepthPreprocessor(CAM, large_hole="near").process_array(d2)
        assert np.allclose(out2[:, 330:], 0.4, atol=1e-6)
        blind = DepthPreprocessor(CAM, large_hole="near").process_array(np.zeros(CAM.shape, np.float32))
        assert blind.max() <= 0.1 / CAM.d_max + 1e-3  # blind: everything is an obstacle, close


def test_large_hole_rule_is_validated():
    from colpred_daemon.perception.filling import DepthPreprocessor

    with pytest.raises(ValueError, match="large_hole must be one of fill, free, near"):
        DepthPreprocessor(CAM, large_hole="guess")
