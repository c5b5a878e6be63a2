"""Stereo holes filled from the camera's geometry (perception/stereo_holes.py) and rule ``open``."""
from __future__ import annotations

import numpy as np
import pytest

from colpred_daemon.config.loader import ConfigError
from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.perception.stereo_holes import fill_stereo_shadows, hole_runs, open_space_holes

CAM = CameraModel()  # 480x270, fx 240 px, d_max 5 m
B = 0.095  # D455 baseline


def _pillar_frame(z_bg: float = 4.0, z_obj: float = 1.0, cols=(200, 260)) -> np.ndarray:
    d = np.full(CAM.shape, z_bg, np.float32)
    d[:, cols[0]:cols[1]] = z_obj
    return d


def _shadow_px(z_obj: float, z_bg: float) -> int:
    return int(CAM.fx * B * (1.0 / z_obj - 1.0 / z_bg))  # 17 px for 1 m before 4 m


def test_hole_runs_pairs_starts_and_ends_per_row():
    m = np.zeros((2, 8), bool)
    m[0, 1:3] = m[0, 5] = m[1, 0] = m[1, 7] = True
    rows, first, end = hole_runs(m)
    assert rows.tolist() == [0, 0, 1, 1]
    assert first.tolist() == [1, 5, 0, 7] and end.tolist() == [3, 6, 1, 8]


def test_shadow_left_of_a_near_object_reads_the_background_and_the_edge_is_kept():
    truth = _pillar_frame()
    w = _shadow_px(1.0, 4.0)
    d = truth.copy()
    d[:, 200 - w:200] = 0.0  # what the right-hand imager cannot see
    out = fill_stereo_shadows(d, CAM.fx, B, "right")
    assert np.array_equal(out, truth)  # the background again; the object's left edge unchanged
    # IP-Basic alone spreads the near object over most of the shadow (its 31x31 reach: 15 px)
    ipb = DepthPreprocessor(CAM).process_array(d) * CAM.d_max
    assert (ipb[135, 200 - w:200] < 1.5).sum() >= w - 5
    ours = DepthPreprocessor(CAM, stereo_baseline_m=B).process_array(d) * CAM.d_max
    assert np.allclose(ours[:, 200 - w:198], 4.0, atol=1e-3)  # up to the diamond's 2 px
    assert np.allclose(ours[:, 202:258], 1.0, atol=1e-3)


def test_runs_that_are_not_shadows_stay_holes():
    truth = _pillar_frame()
    w = _shadow_px(1.0, 4.0)
    wide = truth.copy()
    wide[:, 200 - w - 10:200] = 0.0  # wider than any shadow of this pair
    assert (fill_stereo_shadows(wide, CAM.fx, B)[:, 200 - w - 10:200] == 0.0).all()
    wrong_side = truth.copy()
    wrong_side[:, 260:270] = 0.0  # right of the object: the near side is on the left
    assert (fill_stereo_shadows(wrong_side, CAM.fx, B)[:, 260:270] == 0.0).all()
    mirrored = fill_stereo_shadows(wrong_side, CAM.fx, B, "left")  # a left-hand second imager
    assert np.allclose(mirrored[:, 260:270], 4.0)


def test_border_band_reads_the_surface_it_continues():
    d = np.full(CAM.shape, 1.0, np.float32)  # a wall at 1 m
    band = int(CAM.fx * B / 1.0)  # 22 columns the second imager does not see
    d[:, :band] = 0.0
    out = fill_stereo_shadows(d, CAM.fx, B)
    assert np.allclose(out, 1.0)
    d[:, :band + 10] = 0.0  # wider than the band: not this camera's border, left as holes
    assert (fill_stereo_shadows(d, CAM.fx, B)[:, :band + 10] == 0.0).all()


def _open_space_frame() -> np.ndarray:
    """A pillar at 2 m (cols 220-260) seen against open space (no return), walls measured at
    5.5 m (beyond d_max) at both image sides, a 1 px edge hole around the pillar."""
    d = np.zeros(CAM.shape, np.float32)
    d[:, :100] = 5.5
    d[:, 380:] = 5.5
    d[:, 220:260] = 2.0
    d[:, 219] = d[:, 260] = 0.0
    return d


def test_open_space_keeps_gaps_open_and_the_pillar_its_width():
    d = _open_space_frame()
    fill = DepthPreprocessor(CAM).process_array(d) * CAM.d_max
    ours = DepthPreprocessor(CAM, large_hole="open", open_spread_px=3).process_array(d) * CAM.d_max
    row = 135
    near_fill = np.flatnonzero(fill[row] < 2.1)
    near_open = np.flatnonzero(ours[row] < 2.1)
    # IP-Basic grows the pillar about 18 px into open space on each side; rule open 3 + 2 px
    assert near_fill.min() <= 220 - 15 and near_fill.max() >= 259 + 15
    assert 220 - 6 <= near_open.min() <= 220 and 259 <= near_open.max() <= 259 + 6
    assert (ours[row, 120:200] == CAM.d_max).all()  # the gap beside the pillar reads free
    assert (ours[row, 230:250] == 2.0).all()


def test_open_space_leaves_regions_without_a_far_border():
    d = np.full(CAM.shape, 1.5, np.float32)  # a near wall with a big patch it cannot match
    d[80:200, 100:300] = 0.0
    assert open_space_holes(d, CAM.d_max, 3.0) is d
    out = DepthPreprocessor(CAM, large_hole="open").process_array(d) * CAM.d_max
    filled = DepthPreprocessor(CAM).process_array(d) * CAM.d_max
    assert np.array_equal(out, filled)  # IP-Basic as before: the patch is not read as open


def test_frames_without_holes_are_unchanged_by_the_stereo_steps():
    rng = np.random.default_rng(0)
    d = (rng.random(CAM.shape) * 8 + 0.5).astype(np.float32)
    a = DepthPreprocessor(CAM).process_array(d)
    b = DepthPreprocessor(CAM, large_hole="open", stereo_baseline_m=B).process_array(d)
    assert np.array_equal(a, b)


def test_mission_perception_section_is_validated():
    cfg = mission_from_mapping({"perception": {"large_hole": "open", "stereo_baseline_m": B}})
    pre = cfg.perception.preprocessor(CAM)
    assert pre.large_hole == "open" and pre.stereo_baseline_m == B
    with pytest.raises(ConfigError, match=r"m\.yaml: perception\.stereo_baseline_m: must be"):
        mission_from_mapping({"perception": {"stereo_baseline_m": -0.1}}, "m.yaml")
    with pytest.raises(ConfigError, match=r"perception\.stereo_side: expected one of"):
        mission_from_mapping({"perception": {"stereo_side": "up"}}, "m.yaml")
    with pytest.raises(ConfigError, match=r"perception\.open_spread_px: must be"):
        mission_from_mapping({"perception": {"open_spread_px": 40}}, "m.yaml")


def test_simulator_preprocesses_as_the_daemon_unless_told_otherwise():
    from colpred_daemon.config.perception import PerceptionConfig
    from tools.sim.__main__ import build_base_spec, parse_args

    cfg, pre = PerceptionConfig(), build_base_spec(parse_args([])).preprocessor()
    assert (pre.large_hole, pre.open_spread_px, pre.stereo_baseline_m) == (
        cfg.large_hole, cfg.open_spread_px, cfg.stereo_baseline_m)
    pre = build_base_spec(parse_args(["--hole-rule", "open", "--stereo-baseline", "0.095",
                                      "--open-spread", "1"])).preprocessor()
    assert (pre.large_hole, pre.open_spread_px, pre.stereo_baseline_m) == ("open", 1.0, 0.095)
