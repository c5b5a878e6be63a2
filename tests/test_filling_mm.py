"""The millimetre hole filling against the float32 IP-Basic it replaced (kept here as the
reference): within 0.5 mm (the rounding to whole millimetres) plus float rounding, on the
shipped sample's frames and on synthetic frames with holes at the edges, large holes, frames
without holes, blind frames, depths near the minimum range and beyond d_max, every hole rule
and the stereo step. One rule moved by the rounding: a hole is a depth of at most min_depth_m
in whole millimetres (under min_depth_m + 0.5 mm), tested on its own."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception import filling as F
from colpred_daemon.perception.filling import DepthPreprocessor, fill_holes

CAM = CameraModel()
SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "flight_sample.mcap"
# 0.5 mm of rounding, in normalized units, plus a few float32 ulps of the normalization
TOL = 0.5e-3 / CAM.d_max + 4e-7


def reference_fill(depth_m: np.ndarray, max_depth_m: float, min_depth_m: float = 0.1) -> np.ndarray:
    """The float32 IP-Basic of main 08eac09 (``fill_holes``), verbatim: metres, 0 = empty."""
    big = np.float32(max_depth_m + 0.1)
    inv = np.minimum(depth_m, np.float32(max_depth_m))
    np.subtract(big, inv, out=inv)
    np.copyto(inv, np.float32(0.0), where=depth_m <= min_depth_m)
    inv = cv2.dilate(inv, F._DIAMOND_5)
    inv = cv2.morphologyEx(inv, cv2.MORPH_CLOSE, F._FULL_5)
    np.copyto(inv, cv2.dilate(inv, F._FULL_7), where=inv < 0.05)
    empty = inv < 0.05
    if empty.any():
        np.copyto(inv, cv2.dilate(inv, F._FULL_31), where=empty)
    inv = cv2.medianBlur(inv, 5)
    empty = inv < 0.05
    out = np.subtract(big, inv, out=inv)
    np.copyto(out, np.float32(0.0), where=empty)
    return out


def reference_normalized(d: np.ndarray, max_depth_m: float) -> np.ndarray:
    """main's DepthPreprocessor.process_array after the filling."""
    out = d * np.float32(1.0 / max_depth_m)
    np.copyto(out, np.float32(1.0), where=d <= 0.0)
    return np.clip(out, 0.0, 1.0, out=out)


def reference_process(pre: DepthPreprocessor, depth_m: np.ndarray) -> np.ndarray:
    d = F.check_depth(depth_m, pre._model_intr)
    if pre.stereo_baseline_m > 0:
        d = F.fill_stereo_shadows(d, pre.camera.fx, pre.stereo_baseline_m, pre.stereo_side,
                                  pre.min_depth_m)
    d = F.treat_large_holes(d, pre.large_hole, pre.large_hole_px, pre.camera.d_max,
                            pre.min_depth_m, pre.open_spread_px)
    return reference_normalized(reference_fill(d, pre.camera.d_max, pre.min_depth_m),
                                pre.camera.d_max)


def _assert_same(pre: DepthPreprocessor, d: np.ndarray) -> float:
    ours = pre.process_array(d)
    ref = reference_process(pre, d)
    assert ours.dtype == np.float32 and ours.shape == ref.shape
    assert (ours[ref == 1.0] == 1.0).all()  # free / no return stays exactly 1 (and a depth
    # within 0.5 mm under d_max rounds to it: the tolerance below covers that)
    diff = float(np.abs(ours.astype(np.float64) - ref).max())
    assert diff <= TOL, f"{diff * CAM.d_max * 1e3:.3f} mm"
    return diff


def _frames(seed: int) -> list[np.ndarray]:
    """Synthetic frames: continuous depths (not whole mm), holes everywhere it matters."""
    rng = np.random.default_rng(seed)
    h, w = CAM.shape
    yy, xx = np.mgrid[0:h, 0:w]
    base = (1.0 + 3.5 * xx / w + 0.4 * np.sin(yy / 9.0)).astype(np.float32)  # 1-4.9 m slope
    base[:, 300:340] = 0.7  # a near pillar
    base[:, 400:] = 2.0 * CAM.d_max  # a far return: free up to d_max
    frames = []
    d = base.copy()
    d[rng.random(d.shape) < 0.05] = 0.0  # stereo speckle
    frames.append(d)
    d = base.copy()
    d[:, :7] = 0.0  # the border band
    d[:5, :] = 0.0
    d[-3:, 100:200] = 0.0
    d[:, -2:] = 0.0
    frames.append(d)
    d = base.copy()
    d[60:180, 120:260] = 0.0  # a large hole in front of surfaces: the 31x31 step
    d[100:200, 330:470] = 0.0  # one across a pillar and the far return
    frames.append(d)
    d = base.copy()
    d[rng.random(d.shape) < 0.6] = 0.0  # mostly holes
    frames.append(d)
    d = base.copy()  # at the minimum range: 0.1 m is a hole, 0.1006 m is not
    d[10:20, 10:20] = np.float32(0.1)
    d[30:40, 30:40] = np.float32(0.1006)
    d[50:60, 50:60] = 0.05
    d[70:80, 70:80] = CAM.d_max  # exactly d_max, and a hair under and over it
    d[90:100, 90:100] = np.nextafter(np.float32(CAM.d_max), np.float32(0.0))
    d[110:120, 110:120] = np.nextafter(np.float32(CAM.d_max), np.float32(99.0))
    d[130:140, 130:140] = 40.0  # beyond the int16 millimetres: still far
    frames.append(d)
    frames.append(base.copy())  # no holes at all
    frames.append(np.zeros(CAM.shape, np.float32))  # blind
    frames.append(np.full(CAM.shape, 2.0 * CAM.d_max, np.float32))  # open space only
    d = rng.uniform(0.0, 8.0, CAM.shape).astype(np.float32)  # noise: the median's worst case
    d[d < 0.5] = 0.0
    frames.append(d)
    return frames


@pytest.mark.parametrize("kwargs", [
    {}, {"large_hole": "free", "large_hole_px": 500}, {"large_hole": "near", "large_hole_px": 500},
    {"large_hole": "open"}, {"large_hole": "open", "stereo_baseline_m": 0.095},
    {"stereo_baseline_m": 0.095, "stereo_side": "left"}])
def test_matches_the_float_implementation_on_synthetic_frames(kwargs):
    pre = DepthPreprocessor(CAM, **kwargs)
    worst = max(_assert_same(pre, d) for d in _frames(0))
    assert worst > 0.0  # the frames are not whole millimetres: the rounding shows


def test_matches_the_float_implementation_on_the_sample():
    from colpred_daemon.recording import RecordingReader, decode_depth
    from colpred_daemon.recording import schemas as S

    pre = DepthPreprocessor(CAM)
    n = 0
    with RecordingReader(SAMPLE) as rec:
        for m in rec.messages([S.TOPIC_DEPTH]):
            _assert_same(pre, decode_depth(m.data))
            n += 1
    assert n == 301


def test_fill_holes_metres_api():
    d = _frames(1)[2]
    ours, ref = fill_holes(d, CAM.d_max), reference_fill(d, CAM.d_max)
    assert ((ours == 0.0) == (ref == 0.0)).all()  # the same pixels stay empty
    assert np.abs(ours - ref).max() <= 0.5e-3 + 1e-6
    assert (ours == np.round(ours * 1000) / 1000).mean() > 0.99  # whole millimetres


def test_codes_order_and_the_hole_code():
    d = np.array([[0.0, 0.1, 0.1004, 0.1006, 0.25, 5.0, 40.0]], np.float32)
    # nearer = larger; a hole is 0; up to min_depth_m + 0.5 mm is a hole; from 32.767 m on, 32768
    assert F.nearness_codes(d, 0.1).tolist() == [[0, 0, 0, 65535 - 101, 65535 - 250, 65535 - 5000,
                                                  32768]]
    # normalized: whole millimetres over d_max, correctly rounded, at any width (OpenCV's
    # vector and scalar paths): 2 m reads 0.4f as the float chain gave it; empty reads 1
    mm = np.arange(1, 5038, dtype=np.int64).reshape(1, -1)
    codes = (65535 - mm).astype(np.uint16)
    codes[0, -30:] = 0
    want = np.minimum(mm / 5000.0, 1.0).astype(np.float32)
    want[0, -30:] = 1.0
    for w in (7, 37, 480, 5037):
        assert np.array_equal(F.normalized(codes[:, :w], CAM.d_max), want[:, :w])
    assert F.normalized(np.full((3, 9), 65535 - 2000, np.uint16), CAM.d_max)[0, 0] == np.float32(0.4)


def test_d_max_the_codes_cannot_hold_is_refused():
    with pytest.raises(ValueError, match="d_max must be in"):
        DepthPreprocessor(CameraModel(d_max=40.0))
