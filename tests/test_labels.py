"""The labeller g(I, a) (paper Sec. III) and the point samplers."""
import math
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel, denormalize_points, normalize_points
from tools.dataset.labels import label_points, sample_frustum_points, sample_training_points

CAM = CameraModel()
SAFE = 0.1


def _img(value: float) -> np.ndarray:
    return np.full((1,) + CAM.shape, value, dtype=np.float32)


def _label(img, pts_m) -> np.ndarray:
    a = normalize_points(CAM, np.asarray(pts_m, dtype=float))[None].astype(np.float32)
    return label_points(img, a, CAM, SAFE)[0]


def test_cases_in_front_behind_outside_beyond_safe():
    img = _img(2.0 / CAM.d_max)  # inflated surface at 2 m everywhere
    tan_h = math.tan(CAM.alpha_h)
    pts = [
        [0.0, 0.0, 1.0],  # in front of the surface -> 0
        [0.3, -0.2, 1.9],  # in front, off axis -> 0
        [0.0, 0.0, 2.0],  # on the surface -> 1
        [0.0, 0.0, 3.0],  # behind -> 1
        [1.2 * tan_h * 1.0, 0.0, 1.0],  # outside the FOV (right) -> 1
        [0.0, 0.0, -1.0],  # behind the camera -> 1
        [0.0, 0.0, 5.5],  # beyond d_max -> 1
        [0.05, 0.0, 0.0],  # in the safe ball (and outside the FOV) -> 0
        [0.0, 0.0, -0.09],  # in the safe ball, behind the camera -> 0
        [0.0, 0.0, 0.11],  # just outside the safe ball, in front -> 0
        [0.0, 0.0, -0.11],  # just outside the safe ball, behind -> 1
    ]
    assert _label(img, pts).tolist() == [0, 0, 1, 1, 1, 1, 1, 0, 0, 0, 1]


def test_no_return_means_free_up_to_d_max():
    img = _img(1.0)
    assert _label(img, [[0.0, 0.0, 4.9], [0.0, 0.0, 5.0], [0.0, 0.0, 5.01]]).tolist() == [0, 1, 1]


def test_safe_ball_overrides_a_blocked_image():
    img = _img(0.0)  # camera inside the inflated obstacle
    assert _label(img, [[0.0, 0.0, 0.05], [0.0, 0.0, 0.2]]).tolist() == [0, 1]


def test_pixel_lookup_matches_camera_projection():
    rng = np.random.default_rng(0)
    img = rng.uniform(0.05, 1.0, size=(2,) + CAM.shape).astype(np.float32)
    a = sample_frustum_points(rng, 2, 5000, CAM)
    got = label_points(img, a, CAM, 0.0)
    p = denormalize_points(CAM, a)
    row, col = CAM.project(p)
    want = (a[..., 2] >= img[np.arange(2)[:, None], row, col]).astype(np.uint8)
    assert (got == want).mean() > 0.999  # float ties at pixel borders only


def test_left_right_orientation():
    img = _img(1.0)
    img[0, :, : CAM.width // 2] = 0.2  # obstacle at 1 m in the left half of the image
    # x_C is to the right: a point with x < 0 looks into the left half.
    assert _label(img, [[-0.5, 0.0, 2.0], [0.5, 0.0, 2.0]]).tolist() == [1, 0]


def test_torch_matches_numpy():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 1, size=(3,) + CAM.shape).astype(np.float32)
    a = sample_training_points(rng, 3, 4000, CAM, SAFE)
    want = label_points(img, a, CAM, SAFE)
    got = label_points(torch.from_numpy(img), torch.from_numpy(a), CAM, SAFE)
    assert got.dtype == torch.uint8 and np.array_equal(got.numpy(), want)


def test_bad_shapes_rejected():
    with pytest.raises(ValueError):
        label_points(np.zeros((1, 10, 10), np.float32), np.zeros((1, 5, 3), np.float32), CAM, SAFE)
    with pytest.raises(ValueError):
        label_points(_img(1.0), np.zeros((2, 5, 3), np.float32), CAM, SAFE)


def test_training_sampler_volume_and_safe_ball():
    rng = np.random.default_rng(2)
    a = sample_training_points(rng, 4, 20000, CAM, SAFE, safe_fraction=0.05)
    assert a.shape == (4, 20000, 3) and a.dtype == np.float32
    p = denormalize_points(CAM, a)
    r = np.linalg.norm(p, axis=-1)
    assert r.max() <= 1.2 * CAM.d_max + 1e-5
    n_safe = 1000
    assert np.all(r[:, -n_safe:] < SAFE + 1e-6)
    main = a[:, :-n_safe]
    in_fov = (main[..., 2] > 0) & (main[..., 2] <= 1) & (np.abs(main[..., 0]) <= main[..., 2]) & (np.abs(main[..., 1]) <= main[..., 2])
    assert 0.3 < in_fov.mean() < 0.9  # a volume larger than F, mostly covering it
    # Uniform in the radius (spherical coordinates): the median radius is half the maximum.
    assert abs(np.median(r[:, :-n_safe]) - 0.6 * CAM.d_max) < 0.05
    again = sample_training_points(np.random.default_rng(2), 4, 20000, CAM, SAFE, safe_fraction=0.05)
    assert np.array_equal(a, again)


def test_training_sampler_torch_generator():
    torch = pytest.importorskip("torch")
    g = torch.Generator().manual_seed(3)
    a = sample_training_points(g, 2, 1000, CAM, SAFE)
    b = sample_training_points(torch.Generator().manual_seed(3), 2, 1000, CAM, SAFE)
    assert a.shape == (2, 1000, 3) and a.dtype == torch.float32 and torch.equal(a, b)


def test_frustum_sampler_uniform_in_fov():
    a = sample_frustum_points(np.random.default_rng(4), 2, 50000, CAM)
    assert a.shape == (2, 50000, 3)
    assert np.all((a[..., 2] > 0) & (a[..., 2] <= 1) & (np.abs(a[..., 0]) <= a[..., 2]) & (np.abs(a[..., 1]) <= a[..., 2]))
    assert abs(a[..., 2].mean() - 0.75) < 0.01  # density 3 z^2 on (0, 1]: volume-uniform pyramid
