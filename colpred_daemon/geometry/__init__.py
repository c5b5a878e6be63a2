"""Frames, units, the camera model and the paper's point normalization (the single owner)."""
from .camera import CameraModel, CameraMount, denormalize_points, normalize_points
from .frames import (
    QUAT_IDENTITY,
    Pose,
    PoseSample,
    check_unit_quaternion,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_conj,
    quat_from_axis_angle,
    quat_from_euler,
    quat_mul,
    quat_normalize,
    quat_to_euler,
    quat_to_rot,
    rot_to_quat,
)

__all__ = [
    "CameraModel", "CameraMount", "Pose", "PoseSample", "QUAT_IDENTITY", "check_unit_quaternion",
    "denormalize_points", "enu_to_ned", "flu_to_frd", "frd_to_flu", "ned_to_enu",
    "normalize_points", "quat_conj", "quat_from_axis_angle", "quat_from_euler", "quat_mul",
    "quat_normalize", "quat_to_euler", "quat_to_rot", "rot_to_quat",
]
