"""Depth preprocessing: device frame (metres, holes = 0) -> model camera image (normalized, [0, 1]).

Steps (about 0.55 ms per 480x270 frame on one core back to back, 0.9-1 ms one frame per 33 ms):

1. **Check** the frame: 2-D, no NaN, non-negative, shape equal to its intrinsics (+Inf, "no
   return within range" in ROS REP 117, reads as beyond d_max). Bad frames raise ValueError; the
   daemon counts and skips them (a NaN never reaches the encoder).
2. **Resample** to the model camera if the device intrinsics differ. Both cameras share the optical
   centre and axes, so the z-depth of a ray is the same in both; only pixel coordinates move. A
   precomputed nearest-neighbour ``cv2.remap`` (no blending across depth edges); model pixels
   outside the device image become holes.
3. **Stereo holes** (``stereo_baseline_m`` > 0, :mod:`.stereo_holes`): occlusion shadows beside
   near objects read the background they hide, the image border's band the surface it continues.
   Then the **near-field guard** (``min_range_m`` > 0, :mod:`.near_field`): a large no-return
   region that the surfaces around it say lies inside the camera's minimum range (or a blind
   frame right after a near one) reads that range, not free.
4. **Fill holes** the IP-Basic way (Ku et al., "In Defense of Classical Image Processing", 2018),
   which the paper uses: invert depth (near = large) so that dilation spreads the *nearer* surface
   into holes (conservative for collision avoidance), diamond dilation, closing, fill of small
   holes with a 7x7 dilation, fill of large holes with a 31x31 dilation, 5x5 median to remove
   outliers, then invert back. Pixels still empty have no return within range.
   The inverted depth is a uint16 *nearness code* in whole millimetres (a D455's unit):
   65535 - mm, 0 for a hole (:func:`nearness_codes`: a saturating int16 conversion and a
   threshold). OpenCV's 16-bit morphology and median are the float chain's order statistics on
   fewer bytes, in place; the output is the float chain's within the 0.5 mm of the rounding
   (bit for bit up to float rounding on whole-millimetre frames such as recordings;
   ``tests/test_filling_mm.py`` keeps the float chain as its reference). Paced at the camera's
   rate the cost follows the number of native calls more than the bytes (each finds its code
   and data cold after 33 ms), so there are few: 11 per frame.
   A *hole* is a pixel without a measurement (0, or at most ``min_depth_m`` in whole
   millimetres). A pixel that measured
   a depth *beyond* d_max is not a hole: it says "free up to d_max" and is kept as d_max, so the
   large-hole fill never grows a silhouette into open space behind it (the training images show
   open space as 1 and never saw such halos). A device that reports 0 for the sky or for ranges it
   cannot measure gets those pixels filled conservatively, as IP-Basic does.
5. **Clip and normalize**: depth / d_max clipped to [0, 1] (whole millimetres over d_max in whole
   millimetres, correctly rounded); beyond d_max and still-empty holes are 1. Depths at most
   ``min_depth_m`` (the stereo minimum range) count as holes. Without filling (``fill=False``)
   the float path of before: no rounding.

**Large no-return regions** (``large_hole`` rule; a D455 writes 0 both for a small stereo failure
and for a wide region it cannot range: sky, a far end of a corridor, textureless walls). Before
the filling, each 8-connected region of holes of at least ``large_hole_px`` pixels is treated by
the rule:

* ``fill`` (this class's default, IP-Basic as the paper): no special case; the 31x31 dilation spreads the
  nearest surface into it, what it cannot reach reads free.
* ``free``: the region reads "beyond range" (free up to d_max), like a measured far return, and is
  never filled over. Trusts that a wide region without a return is open space.
* ``near``: the region reads the nearest depth measured on its border (unknown = as close as
  what surrounds it); a region with no measured border (a blind frame) reads ``min_depth_m``.
  Conservative: a wide unknown region is an obstacle.
* ``open``: a region that touches a measured far return (a depth beyond d_max: the range's end)
  is open space seen past it; its pixels farther than ``open_spread_px`` from any measurement
  read "beyond range" (no pixel count: reaching that far from every measurement is what makes
  it large), the ring nearer to a surface is filled by IP-Basic. Regions that touch no far
  return are filled as by ``fill``. See :func:`.stereo_holes.open_space_holes`.

Small holes (fewer pixels) are always filled as above. The daemon's rule is the mission's
``perception:`` (``colpred_daemon.config.perception``): ``fill`` without the stereo step by
default, what the benchmarks were flown with. ``open`` with the stereo step won on the 3 m/s
d455 tuning worlds (docs/benchmarks.md "Stereo holes and the open rule") and becomes the default
once the d455 benchmark cells are re-flown with it; at 1.5 m/s ``free`` had passed closer to the
obstacles and ``near`` crept into timeouts ("Hole rule: closed-loop comparison").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import CameraModel
from ..sources.base import DepthFrame, Intrinsics
from .near_field import NearFieldGuard
from .stereo_holes import STEREO_SIDES, fill_stereo_shadows, open_space_holes

_DIAMOND_5 = np.array(
    [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]],
    np.uint8)
_FULL_5 = np.ones((5, 5), np.uint8)
_FULL_7 = np.ones((7, 7), np.uint8)
_FULL_31 = np.ones((31, 31), np.uint8)
_FULL_3 = np.ones((3, 3), np.uint8)
HOLE_RULES = ("fill", "free", "near", "open")


def check_depth(depth: np.ndarray, intr: Intrinsics | None = None) -> np.ndarray:
    """Validate a device depth image; returns it as contiguous float32 or raises ValueError.

    +Inf is a valid pixel, "no return within the sensor's range" (ROS REP 117, 32FC1 images): it
    reads as beyond d_max, free, like any measured far return. NaN (REP 117: an invalid
    measurement), -Inf (too close to measure) and negative depths reject the frame."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth frame must be 2-D, got shape {d.shape}")
    if intr is not None and d.shape != (intr.height, intr.width):
        raise ValueError(f"depth frame shape {d.shape} does not match its intrinsics "
                         f"{intr.height}x{intr.width}")
    d = np.ascontiguousarray(d, dtype=np.float32)
    # One reduction, no temporaries (a NaN propagates into it, +Inf passes); the masks only to
    # say which.
    if d.size and not d.min() >= 0.0:
        if np.isnan(d).any():
            raise ValueError("depth frame contains NaN values")
        if np.isneginf(d).any():
            raise ValueError("depth frame contains -Inf values (too close to measure)")
        raise ValueError("depth frame contains negative depths")
    return d


def no_return_as_far(depth_m: np.ndarray, max_depth_m: float) -> np.ndarray:
    """+Inf pixels (no return within range) as a far return (2 d_max), the checked frame itself
    when it has none (one reduction; the conversions below would read Inf as a hole)."""
    if depth_m.size and depth_m.max() == np.inf:
        return np.minimum(depth_m, np.float32(2.0 * max_depth_m))
    return depth_m


# The filling works on uint16 *nearness* codes, IP-Basic's inverted depth in whole millimetres
# (a D455's unit): 65535 - mm for a measured pixel (nearer = larger), 0 for a hole.
MM_PER_M = 1000.0
_MAX_MM = 32766  # the int16 conversion holds -(mm + 1) down to -32768


def nearness_codes(depth_m: np.ndarray, min_depth_m: float = 0.1) -> np.ndarray:
    """A metric depth image (float32, checked) as nearness codes: 65535 - round(mm), 0 for a
    hole (a depth of at most ``min_depth_m`` in whole millimetres); from 32.767 m on, 32768."""
    # -(mm + 1) as int16 (saturating), whose uint16 bits are 65535 - mm; then holes to 0
    s = cv2.addWeighted(depth_m, -MM_PER_M, depth_m, 0.0, -1.0, dtype=cv2.CV_16S)
    hole_max_mm = round(min_depth_m * MM_PER_M)
    cv2.threshold(s, -(hole_max_mm + 2), 0, cv2.THRESH_TOZERO_INV, dst=s)
    return s.view(np.uint16)


def ip_basic(codes: np.ndarray) -> np.ndarray:
    """IP-Basic (see the module docstring) on nearness codes, in place until the median (a new
    array); 0 = still empty."""
    cv2.dilate(codes, _DIAMOND_5, dst=codes)
    cv2.morphologyEx(codes, cv2.MORPH_CLOSE, _FULL_5, dst=codes)
    if codes.min() == 0:  # holes left (a read-only reduction; most frames have none)
        holes = codes == 0
        np.copyto(codes, cv2.dilate(codes, _FULL_7), where=holes)
        holes = codes == 0
        if holes.any():
            np.copyto(codes, cv2.dilate(codes, _FULL_31), where=holes)
    return cv2.medianBlur(codes, 5)


def max_mm(max_depth_m: float) -> int:
    """d_max in whole millimetres; ValueError if the codes cannot hold it."""
    mm = round(max_depth_m * MM_PER_M)
    if not 1 <= mm <= _MAX_MM:
        raise ValueError(f"d_max must be in [0.5 mm, {_MAX_MM / MM_PER_M} m] for the "
                         f"millimetre hole filling, got {max_depth_m} m")
    return mm


def _millimetres(codes: np.ndarray, top_mm: int) -> np.ndarray:
    """Filled codes -> uint16 mm, at most ``top_mm``; an empty code reads ``top_mm`` too."""
    mm = cv2.max(codes, 65535 - top_mm)
    return cv2.bitwise_not(mm, dst=mm)  # 65535 - code


def normalized(codes: np.ndarray, max_depth_m: float) -> np.ndarray:
    """Filled codes -> depth / d_max in [0, 1] (float32); beyond d_max and empty read 1."""
    top = max_mm(max_depth_m)
    # a division (correctly rounded), not a product with 1 / d_max: 2 m reads 0.4f, as in float
    return cv2.divide(_millimetres(codes, top), float(top), dtype=cv2.CV_32F)


def fill_holes(depth_m: np.ndarray, max_depth_m: float, min_depth_m: float = 0.1) -> np.ndarray:
    """IP-Basic-style hole filling of a metric depth image (0 = hole, > max_depth_m = free up to
    max_depth_m). Returns metres (whole millimetres, at most max_depth_m), 0 = empty (a hole too
    far from any measurement)."""
    c = ip_basic(nearness_codes(np.asarray(depth_m, np.float32), min_depth_m))
    out = cv2.divide(_millimetres(c, max_mm(max_depth_m)), MM_PER_M, dtype=cv2.CV_32F)
    np.copyto(out, np.float32(0.0), where=c == 0)
    return out


def treat_large_holes(depth_m: np.ndarray, rule: str, min_px: int, max_depth_m: float,
                      min_depth_m: float = 0.1, spread_px: float = 3.0) -> np.ndarray:
    """Apply a large-hole ``rule`` (see the module docstring) to a metric depth image (0 = hole):
    regions of holes with at least ``min_px`` pixels get the rule's depth; others stay 0."""
    if rule == "fill":
        return depth_m
    if rule == "open":
        return open_space_holes(depth_m, max_depth_m, spread_px, min_depth_m)
    holes = (depth_m <= min_depth_m).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(holes, connectivity=8)
    big = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_px]
    if not big:
        return depth_m
    out = depth_m.copy()
    if rule == "free":
        out[np.isin(labels, big)] = np.float32(2.0 * max_depth_m)  # a far return: free up to d_max
        return out
    for i in big:  # near: the nearest measured depth on the region's border
        x, y, w, h = (int(v) for v in stats[i, :4])
        y0, y1, x0, x1 = max(y - 1, 0), y + h + 1, max(x - 1, 0), x + w + 1  # box + 1 px ring
        region = (labels[y0:y1, x0:x1] == i).astype(np.uint8)
        ring = (cv2.dilate(region, _FULL_3) > 0) & (region == 0)
        border = depth_m[y0:y1, x0:x1][ring]
        border = border[border > min_depth_m]
        value = float(min(border.min(), max_depth_m)) if border.size else min_depth_m
        out[y0:y1, x0:x1][region > 0] = np.float32(max(value, min_depth_m + 1e-3))
    return out


def resample_map(src: Intrinsics, dst: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Maps for cv2.remap: for each model pixel, the device pixel seen along the same ray."""
    u = (np.arange(dst.width) + 0.5 - dst.cx) / dst.fx  # x/z of each model column
    v = (np.arange(dst.height) + 0.5 - dst.cy) / dst.fy
    map_x = (u * src.fx + src.cx - 0.5).astype(np.float32)
    map_y = (v * src.fy + src.cy - 0.5).astype(np.float32)
    mx, my = np.meshgrid(map_x, map_y)
    return mx, my


@dataclass
class DepthPreprocessor:
    """Device frames -> normalized model-camera images (see the module docstring)."""

    camera: CameraModel
    min_depth_m: float = 0.1
    fill: bool = True
    large_hole: str = "fill"  # rule for no-return regions, see the module docstring
    large_hole_px: int = 2000  # a region of holes this large (pixels, ~1.5 % of 480x270) is "large"
    open_spread_px: float = 3.0  # rule "open": how far a surface still grows into open space (px)
    # The depth camera's stereo pair (stereo_holes.py): shadows and the border band are filled from
    # this geometry first; 0 = no stereo step. Side: where the second imager sits (D455: right).
    stereo_baseline_m: float = 0.0
    stereo_side: str = "right"
    # The camera's minimum range (m; D455 about 0.4): > 0 turns the near-field guard on
    # (:mod:`.near_field`): a large no-return region bordered by surfaces just beyond it, or a
    # blind frame after one in which a surface within ``near_band_m`` of it filled a quarter of
    # the view, reads this depth instead of free.
    min_range_m: float = 0.0
    near_band_m: float = 0.2

    def __post_init__(self) -> None:
        if self.large_hole not in HOLE_RULES:
            raise ValueError(f"large_hole must be one of {', '.join(HOLE_RULES)}, got {self.large_hole!r}")
        if self.large_hole_px < 1:
            raise ValueError(f"large_hole_px must be >= 1, got {self.large_hole_px}")
        if not 0.0 <= self.open_spread_px <= 31.0:
            raise ValueError(f"open_spread_px must be in [0, 31], got {self.open_spread_px}")
        if not 0.0 <= self.stereo_baseline_m <= 1.0:
            raise ValueError(f"stereo_baseline_m must be in [0, 1] m, got {self.stereo_baseline_m}")
        if self.stereo_side not in STEREO_SIDES:
            raise ValueError(f"stereo_side must be one of {', '.join(STEREO_SIDES)}, got {self.stereo_side!r}")
        max_mm(self.camera.d_max)  # the millimetre codes hold d_max
        if not (0.0 <= self.min_range_m <= 2.0):
            raise ValueError(f"min_range_m must be in [0, 2] m (0 = no near-field guard), got {self.min_range_m}")
        self.near_guard = None
        if self.min_range_m > 0:
            if not self.min_depth_m < self.min_range_m:
                raise ValueError(f"min_range_m must be above min_depth_m ({self.min_depth_m} m), "
                                 f"got {self.min_range_m}")
            if not (math.isfinite(self.near_band_m) and 0.0 < self.near_band_m <= 2.0):
                raise ValueError(f"near_band_m must be in (0, 2] m, got {self.near_band_m}")
            self.near_guard = NearFieldGuard(self.min_range_m, self.camera.d_max, self.near_band_m,
                                             self.large_hole_px, self.min_depth_m)
        self._model_intr = Intrinsics.from_camera(self.camera)
        self._maps: dict[Intrinsics, tuple[np.ndarray, np.ndarray]] = {}
        self._last_stamp: float | None = None  # capture time of the last frame taken (s)

    def resample(self, depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
        if intr.matches(self._model_intr):
            return depth
        maps = self._maps.get(intr)
        if maps is None:
            maps = self._maps[intr] = resample_map(intr, self.camera)
        return cv2.remap(depth, maps[0], maps[1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def forget(self) -> None:
        """A new stream of frames (a new episode, a camera restart): nothing remembered."""
        self._last_stamp = None
        if self.near_guard is not None:
            self.near_guard.forget()

    def _on_model_camera(self, depth_m: np.ndarray, intr: Intrinsics | None) -> np.ndarray:
        intr = intr or self._model_intr
        return self.resample(no_return_as_far(check_depth(depth_m, intr), self.camera.d_max), intr)

    def _as_measured(self, d: np.ndarray) -> np.ndarray:
        """Normalized depth on the model camera, nothing filled: 0 where the device gave no data
        (a hole or no return), clipped to 1 (a new array)."""
        out = np.where(d > self.min_depth_m, d, 0.0).astype(np.float32)
        out *= np.float32(1.0 / self.camera.d_max)
        return np.minimum(out, np.float32(1.0))

    def measured(self, depth_m: np.ndarray, intr: Intrinsics | None = None) -> np.ndarray:
        """The frame on the model camera as measured (see ``_as_measured``)."""
        return self._as_measured(self._on_model_camera(depth_m, intr))

    def process_array(self, depth_m: np.ndarray, intr: Intrinsics | None = None) -> np.ndarray:
        """One frame of the stream (the near-field guard remembers the frame before)."""
        return self._prepared(self._on_model_camera(depth_m, intr))

    def _prepared(self, d: np.ndarray) -> np.ndarray:
        if self.stereo_baseline_m > 0:
            d = fill_stereo_shadows(d, self.camera.fx, self.stereo_baseline_m, self.stereo_side,
                                    self.min_depth_m)
        if self.near_guard is not None:
            d = self.near_guard.apply(d)
        d = treat_large_holes(d, self.large_hole, self.large_hole_px, self.camera.d_max, self.min_depth_m,
                              self.open_spread_px)
        if self.fill:
            return normalized(ip_basic(nearness_codes(d, self.min_depth_m)), self.camera.d_max)
        d = np.where(d > self.min_depth_m, d, 0.0).astype(np.float32)
        out = d * np.float32(1.0 / self.camera.d_max)
        np.copyto(out, np.float32(1.0), where=d <= 0.0)  # no return within range
        np.clip(out, 0.0, 1.0, out=out)
        return out

    def process(self, frame: DepthFrame, max_gap_s: float) -> np.ndarray:
        return self.process_stamped(frame.depth_m, frame.stamp, max_gap_s, frame.intrinsics)

    def process_stamped(self, depth_m: np.ndarray, stamp: float, max_gap_s: float,
                        intr: Intrinsics | None = None) -> np.ndarray:
        """One frame captured at ``stamp`` (s). The near-field guard judges a blind frame by the
        frame before it (a near surface cannot leave the view in one frame); after a gap in the
        stream longer than ``max_gap_s`` (a camera that stopped delivering, a run of rejected
        frames) the last frame taken is not "the frame before" any more, and it is forgotten
        as for a new stream. A rejected frame (ValueError) is not taken."""
        return self.process_stamped_measured(depth_m, stamp, max_gap_s, intr, measured=False)[0]

    def process_stamped_measured(self, depth_m: np.ndarray, stamp: float, max_gap_s: float,
                                 intr: Intrinsics | None = None, measured: bool = True
                                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`process_stamped`, and (``measured``) the frame as measured on the model camera
        (:meth:`measured`, normalized) from the same check and resampling; None when not asked."""
        if self._last_stamp is not None and stamp - self._last_stamp > max_gap_s:
            self.forget()
        d = self._on_model_camera(depth_m, intr)
        raw = self._as_measured(d) if measured else None  # before the steps below touch d
        out = self._prepared(d)
        self._last_stamp = stamp
        return out, raw
