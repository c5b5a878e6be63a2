"""The near-field guard: a no-return region inside the camera's minimum range is not open space."""
import numpy as np
import pytest

from colpred_daemon.config.loader import ConfigError
from colpred_daemon.config.mission import mission_from_mapping
from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.perception.near_field import NearFieldGuard

CAM = CameraModel()
MIN_RANGE = 0.4
GUARDED = MIN_RANGE / CAM.d_max  # what a guarded pixel reads, normalized


def guarded_pre(**kw) -> DepthPreprocessor:
    return DepthPreprocessor(CAM, min_range_m=MIN_RANGE, **kw)


def wall_with_blind_patch(border_m: float) -> np.ndarray:
    """A surface at ``border_m`` with a 120x160 px region of no return in the middle."""
    d = np.full(CAM.shape, border_m, np.float32)
    d[75:195, 160:320] = 0.0
    return d


@pytest.mark.parametrize("rule", ["fill", "open"])
def test_a_blind_patch_in_a_near_surface_reads_the_minimum_range(rule):
    d = wall_with_blind_patch(0.42)  # the surface continues into the minimum range
    unguarded = DepthPreprocessor(CAM, large_hole=rule).process_array(d)
    assert unguarded[135, 240] == 1.0  # the gap: nothing to spread from reads free
    pre = guarded_pre(large_hole=rule)
    out = pre.process_array(d)
    assert out[135, 240] == pytest.approx(GUARDED, abs=1e-3)
    assert out[75:195, 160:320].max() <= 0.42 / CAM.d_max + 1e-3  # no pixel of it reads free
    assert pre.near_guard.guarded_frames == 1


def test_regions_bordered_by_farther_surfaces_or_open_space_are_left_to_the_rule():
    # 0.5 / 0.8 m: open space seen past a nearby pillar's or wall's edge, bordered by its
    # silhouette at its own depth; 5.5 m: a far return (beyond d_max)
    for border_m, rule in ((0.5, "fill"), (0.8, "fill"), (3.0, "fill"), (5.5, "open")):
        d = wall_with_blind_patch(border_m)
        pre = guarded_pre(large_hole=rule)
        assert np.array_equal(pre.process_array(d), DepthPreprocessor(CAM, large_hole=rule).process_array(d))
        assert pre.near_guard.guarded_frames == 0


def test_a_near_region_touching_a_far_return_is_open_space():
    d = wall_with_blind_patch(0.42)
    d[75:195, 320:330] = 5.5  # the patch's right side borders a measured far return
    pre = guarded_pre(large_hole="open")
    pre.process_array(d)
    assert pre.near_guard.guarded_frames == 0


def test_small_holes_are_filled_as_before():
    d = np.full(CAM.shape, 0.5, np.float32)
    d[100:120, 200:220] = 0.0  # 400 px < large_hole_px
    assert np.array_equal(guarded_pre().process_array(d), DepthPreprocessor(CAM).process_array(d))


def test_a_blind_frame_after_a_near_one_reads_the_minimum_range_until_the_camera_measures_again():
    blind = np.zeros(CAM.shape, np.float32)
    near = np.full(CAM.shape, 3.0, np.float32)
    near[:, 100:380] = 0.5  # a wall half a metre ahead over most of the view
    far = np.full(CAM.shape, 3.0, np.float32)
    pillar = far.copy()
    pillar[:, 0:80] = 0.5  # a pillar at the image's edge (17 % of it), passed at speed
    pre = guarded_pre()
    assert pre.process_array(blind).min() == 1.0  # stream start: nothing known, as before
    pre.process_array(pillar)
    assert pre.process_array(blind).min() == 1.0  # it can have left the view: open space past the range
    sliver = blind.copy()
    sliver[:, 0:2] = 0.5  # its last sliver as it leaves: a blind frame's border says little
    assert pre.process_array(sliver)[135, 240] == 1.0
    pre.process_array(near)
    for _ in range(3):  # a run of blind frames stays guarded
        out = pre.process_array(blind)
        assert np.allclose(out, GUARDED, atol=1e-3)
    pre.process_array(far)
    assert pre.process_array(blind).min() == 1.0  # after a frame with nothing near
    pre.process_array(near)
    pre.forget()  # a new stream (an episode, a camera restart) remembers nothing
    assert pre.process_array(blind).min() == 1.0
    assert pre.near_guard.guarded_frames == 3


def test_a_gap_in_the_stream_forgets_the_frame_before_in_every_engine():
    # the daemon and the simulator's direct engine both go through process_stamped: a blind
    # frame within max_gap_s of a near one is guarded, one after a longer gap is not
    blind = np.zeros(CAM.shape, np.float32)
    near = np.full(CAM.shape, 3.0, np.float32)
    near[:, 100:380] = 0.5
    pre = guarded_pre()
    pre.process_stamped(near, 1.0, 0.2)
    assert np.allclose(pre.process_stamped(blind, 1.1, 0.2), GUARDED, atol=1e-3)
    pre.process_stamped(near, 1.2, 0.2)
    assert pre.process_stamped(blind, 1.5, 0.2).min() == 1.0  # 0.3 s later: forgotten
    with pytest.raises(ValueError):  # a rejected frame is not taken: its stamp counts for nothing
        pre.process_stamped(np.zeros((3, 3), np.float32), 1.6, 0.2)
    pre.process_stamped(near, 1.7, 0.2)
    assert np.allclose(pre.process_stamped(blind, 1.85, 0.2), GUARDED, atol=1e-3)


def test_guard_off_by_default_and_for_a_camera_without_a_minimum_range():
    assert DepthPreprocessor(CAM).near_guard is None
    d = wall_with_blind_patch(0.42)
    assert np.array_equal(DepthPreprocessor(CAM, min_range_m=0.0).process_array(d),
                          DepthPreprocessor(CAM).process_array(d))


def test_guard_settings_are_validated_against_the_key():
    cfg = mission_from_mapping({"perception": {"min_range_m": 0.6, "near_band_m": 0.3}})
    pre = cfg.perception.preprocessor(CAM)
    assert (pre.near_guard.min_range_m, pre.near_guard.near_m) == (0.6, pytest.approx(0.9))
    with pytest.raises(ConfigError, match=r"m\.yaml: perception\.near_band_m: must be in"):
        mission_from_mapping({"perception": {"min_range_m": 0.4, "near_band_m": 0}}, "m.yaml")
    with pytest.raises(ConfigError, match=r"perception\.min_range_m: must be above"):
        mission_from_mapping({"perception": {"min_range_m": 0.05}}, "m.yaml")
    with pytest.raises(ConfigError, match=r"perception\.min_range_m: must be in"):
        mission_from_mapping({"perception": {"min_range_m": -1}}, "m.yaml")
    with pytest.raises(ValueError, match="min_range_m"):
        NearFieldGuard(min_range_m=0.05, d_max=5.0)


def test_simulated_camera_gives_the_daemon_its_minimum_range():
    from tools.sim.__main__ import build_base_spec, parse_args

    assert build_base_spec(parse_args([])).preprocessor().near_guard is None  # ideal: ranges to 0
    pre = build_base_spec(parse_args(["--sensing", "d455"])).preprocessor()
    assert pre.near_guard.min_range_m == 0.4 and pre.near_guard.near_m == pytest.approx(0.6)
    harsh = build_base_spec(parse_args(["--sensing", "harsh"])).preprocessor()
    assert harsh.near_guard.min_range_m == 0.6
    off = build_base_spec(parse_args(["--sensing", "d455", "--near-band", "0"])).preprocessor()
    assert off.near_guard is None
