"""The guidance layer's depth field (guidance ``field: depth``): the frame's horizon profile as
measured, a camera point free in front of its column's surface and a clearance from every one."""
import types

import numpy as np
import pytest

from colpred_daemon.control.guidance import DepthField, GuidanceConfig
from colpred_daemon.control.guidance.field import FrozenDepthField
from colpred_daemon.geometry import CameraModel, CameraMount, Pose, quat_from_euler
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.perception.profile import depth_profile

CAM = CameraModel()
MOUNT = CameraMount()
H = 1.5  # flight height (m)
CLEAR = 0.43
WALL_X = 2.0  # world x of a wall across the view (the camera looks along +x)


def _view() -> Pose:
    return MOUNT.camera_pose(Pose(np.array([0.0, 0.0, H]), quat_from_euler(0.0, 0.0, 0.0)))


def _column(y_world: float, view: Pose) -> int:
    z = WALL_X - view.p[0]
    x_cam = -y_world  # camera x is to the right, world y to the left
    return int(np.floor(x_cam / z * CAM.fx + CAM.cx))


def _wall_frame(opening: tuple[float, float], hole_y: float) -> np.ndarray:
    """A device frame in metres: the wall's depth everywhere, no data (0) through an opening
    (world y from opening[0] to opening[1]; nothing behind it within range) and in a two-column
    stereo hole at world y = hole_y."""
    view = _view()
    frame = np.full(CAM.shape, WALL_X - view.p[0], np.float32)
    a, b = sorted((_column(opening[0], view), _column(opening[1], view)))
    frame[:, a:b + 1] = 0.0
    c = _column(hole_y, view)
    frame[:, c:c + 2] = 0.0
    return frame


def _field(frame: np.ndarray) -> FrozenDepthField:
    measured = DepthPreprocessor(CAM).measured(frame)
    image = types.SimpleNamespace(c0=_view(), profile=depth_profile(measured, CAM, CLEAR))
    return FrozenDepthField(image, CLEAR, CAM.alpha_h)


def test_an_opening_is_free_its_edges_the_wall_behind_it_and_a_stereo_hole_are_not():
    f = _field(_wall_frame(opening=(0.3, 1.8), hole_y=-0.5))
    pts = {
        "in front of the wall": (1.0, -0.5),
        "at the wall, inside the clearance": (WALL_X - 0.2, -0.5),
        "behind the wall": (WALL_X + 0.5, -1.0),
        "through the opening's middle": (WALL_X + 0.3, 1.05),
        "in the opening, beside its edge": (WALL_X + 0.3, 0.4),
        "behind the stereo hole": (WALL_X + 0.3, -0.5),
        "outside the view": (0.5, 2.0),
    }
    free = dict(zip(pts, f.free(np.array([(x, y, H) for x, y in pts.values()]))))
    assert free == {"in front of the wall": True, "at the wall, inside the clearance": False,
                    "behind the wall": False, "through the opening's middle": True,
                    "in the opening, beside its edge": False, "behind the stereo hole": False,
                    "outside the view": False}


def test_the_profile_ignores_what_lies_outside_the_height_band_and_no_data():
    frame = np.zeros(CAM.shape, np.float32)
    frame[:10, :] = 1.0  # a surface 1 m away, but high above the camera's height (top rows)
    frame[CAM.height // 2, 100:110] = 2.0  # one at the camera's height
    prof = depth_profile(DepthPreprocessor(CAM).measured(frame), CAM, CLEAR)
    assert np.allclose(prof.z[100:110], 2.0, atol=1e-3)
    assert prof.far[:100].all() and prof.far[110:].all()


def test_no_image_or_no_profile_says_nothing_is_free():
    ctrl = types.SimpleNamespace(image_pose=None, image_field=lambda: None)
    with pytest.raises(ValueError, match="no image"):
        DepthField(ctrl, CLEAR).free(np.zeros((1, 3)))
    image = types.SimpleNamespace(c0=_view(), profile=None)
    assert not FrozenDepthField(image, CLEAR, CAM.alpha_h).free(np.array([[1.0, 0.0, H]])).any()


def test_the_field_key_is_validated():
    GuidanceConfig(field="depth").validate()
    with pytest.raises(ValueError, match="field must be one of network, depth"):
        GuidanceConfig(field="lidar").validate()


def test_a_profile_is_made_when_first_read_not_when_the_frame_arrives():
    # the daemon's perception task wraps each frame (on the setpoint path); the layer's field
    # task, which reads it, makes it
    measured = DepthPreprocessor(CAM).measured(_wall_frame(opening=(0.3, 1.8), hole_y=-0.5))
    prof = depth_profile(measured, CAM, CLEAR)
    assert "z" not in vars(prof)  # nothing made yet
    z = prof.z
    assert prof.z is z  # made once
    assert z.shape == (CAM.width,) and np.isclose(z.min(), WALL_X - _view().p[0], atol=1e-3)
    with pytest.raises(ValueError, match="not the camera's"):
        depth_profile(measured[:, :-1], CAM, CLEAR)  # a wrong shape is caught at once
