"""colpred_daemon.geometry: frames, quaternions, camera model and the paper's normalization."""
import math
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

from colpred_daemon.geometry import (
    CameraModel, CameraMount, Pose, check_unit_quaternion, denormalize_points, enu_to_ned,
    flu_to_frd, normalize_points, quat_from_axis_angle, quat_from_euler, quat_mul, quat_to_euler,
    quat_to_rot, rot_to_quat,
)

CAM = CameraModel()


def test_quat_rot_round_trip_and_orthonormal():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        r = quat_to_rot(q)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(r), 1.0)
        assert np.allclose(rot_to_quat(r), q, atol=1e-9)


def test_hamilton_product_composes_rotations():
    a = quat_from_axis_angle([0, 0, 1], 0.7)
    b = quat_from_axis_angle([1, 0, 0], -0.4)
    assert np.allclose(quat_to_rot(quat_mul(a, b)), quat_to_rot(a) @ quat_to_rot(b))


def test_yaw_rotates_x_to_y_in_enu():
    r = quat_to_rot(quat_from_euler(0.0, 0.0, math.pi / 2))
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_euler_round_trip():
    for rpy in [(0.1, -0.2, 0.3), (-0.5, 0.4, 3.0), (0.0, 0.0, -2.0)]:
        assert np.allclose(quat_to_euler(quat_from_euler(*rpy)), rpy, atol=1e-9)


def test_pose_compose_inverse_transform():
    a = Pose(np.array([1.0, 2.0, 3.0]), quat_from_euler(0.1, 0.2, 0.3))
    b = Pose(np.array([-0.5, 0.2, 0.1]), quat_from_euler(-0.3, 0.1, 1.0))
    p = np.array([[0.3, -0.2, 0.9], [1.0, 1.0, 1.0]])
    assert np.allclose(a.compose(b).transform(p), a.transform(b.transform(p)))
    assert np.allclose(a.inverse().transform(a.transform(p)), p)
    assert np.allclose(a.inverse_transform(a.transform(p)), p)
    assert np.allclose(Pose.from_array(a.as_array()).as_array(), a.as_array())


def test_level_camera_looks_along_body_x():
    pose = CameraMount((0.1, 0.0, 0.0), 0.0).camera_pose(Pose(np.zeros(3), quat_from_euler(0, 0, 0)))
    r = pose.rot
    assert np.allclose(r @ [0, 0, 1], [1, 0, 0])  # optical z = forward
    assert np.allclose(r @ [1, 0, 0], [0, -1, 0])  # optical x = right = -y_FLU
    assert np.allclose(r @ [0, 1, 0], [0, 0, -1])  # optical y = down
    assert np.allclose(pose.p, [0.1, 0, 0])


def test_mount_pitch_tilts_axis_down():
    pose = CameraMount((0, 0, 0), 0.3).camera_pose(Pose.identity())
    axis = pose.rot @ [0, 0, 1]
    assert axis[2] < 0 and np.isclose(math.atan2(-axis[2], axis[0]), 0.3)


def test_ned_frd_conversions():
    assert np.allclose(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    assert np.allclose(flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


def test_check_unit_quaternion_rejects_bad():
    with pytest.raises(ValueError):
        check_unit_quaternion([1.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        check_unit_quaternion([1.0, 0.0, float("nan"), 0.0])


def test_camera_intrinsics_from_half_fov():
    assert np.isclose(CAM.fx, 240 / math.tan(0.785))
    assert np.isclose(CAM.fy, 135 / math.tan(0.442))
    rays = CAM.pixel_rays()
    assert rays.shape == (270, 480, 3) and np.all(rays[..., 2] == 1.0)
    # Image edges are at the half-FOV.
    assert np.isclose((0 - CAM.cx) / CAM.fx, -math.tan(CAM.alpha_h))


def test_project_and_in_fov():
    row, col = CAM.project(np.array([[0.0, 0.0, 2.0]]))
    assert (row[0], col[0]) == (135, 240)
    inside = np.array([[0.0, 0.0, 1.0], [0.99 * math.tan(CAM.alpha_h) * 3, 0, 3.0]])
    outside = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 5.1], [1.01 * math.tan(CAM.alpha_h), 0, 1.0]])
    assert CAM.in_fov(inside).all() and not CAM.in_fov(outside).any()


def test_normalization_matches_paper_and_backends():
    p = np.array([[1.0, -0.5, 2.0]])
    a = normalize_points(CAM, p)
    want = np.array([1.0 / math.tan(CAM.alpha_h), -0.5 / math.tan(CAM.alpha_v), 2.0]) / CAM.d_max
    assert np.allclose(a[0], want)
    assert np.allclose(denormalize_points(CAM, a), p)
    torch = pytest.importorskip("torch")
    assert np.allclose(normalize_points(CAM, torch.tensor(p)).numpy(), a)
    ca = pytest.importorskip("casadi")
    assert np.allclose(np.array(ca.DM(normalize_points(CAM, ca.DM(p[0])))).ravel(), a[0])


def test_fov_is_unit_pyramid_in_normalized_coordinates():
    corner = np.array([[math.tan(CAM.alpha_h) * 5, math.tan(CAM.alpha_v) * 5, 5.0]])
    assert np.allclose(normalize_points(CAM, corner), [[1.0, 1.0, 1.0]])


def test_camera_rejects_bad_values():
    with pytest.raises(ValueError):
        CameraModel(alpha_h=2.0)
    with pytest.raises(ValueError):
        CameraModel(width=0)
