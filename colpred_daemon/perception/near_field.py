"""Near-field guard: a no-return region inside the depth camera's minimum range is not open space.

A stereo camera cannot range a surface nearer than its minimum range (a D455: about 0.4 m at
480x270, an assumption, docs/benchmarks.md "Simulated sensing"). Such a surface reads 0, the
value a region with no return *beyond* the range also reads. With nothing measured to spread
from, IP-Basic and every hole rule but ``near`` read it free: a wall the vehicle closes on
vanishes from the image at the minimum range, and the controller flies on into it (dead_end at
3 m/s with d455 sensing and the detour layer, tuning seeds 1000-1009: 2/10 with 5 collisions
without the guard, 6/10 with none with it; docs/benchmarks.md "Near-field guard").

The guard tells the two apart by what surrounds the region, before the hole rule:

* in a frame that is not blind, a large region of holes (``min_px`` pixels or more) that
  touches no measured far return (a
  depth beyond d_max: open space seen past the range's end is the ``open`` rule's) and whose
  measured border is mostly (``NEAR_BORDER_SHARE``) within ``BORDER_BAND_M`` of the minimum
  range: the surface continues into the minimum range there (a surface is continuous, so the
  pixels next to the part it cannot range lie just beyond that range: at 0.4 m one pixel spans
  1.7 mm, 10-20 mm of depth on a surface seen at 80-85 degrees); the region reads
  ``min_range_m``. Open space seen past the edge of a nearby pillar or wall is bordered by its
  silhouette at its own depth, so the band must be narrow: bordered within 1 m, the dead ends at
  3 m/s timed out more, and within 0.2 m a pillar at 0.46 m against open space past the range
  held a corridor's vehicle until its time ran out (docs/benchmarks.md "Near-field guard");
* a blind frame (under ``BLIND_SHARE`` of its pixels measured) right after a frame in which a
  surface within ``band_m`` of the minimum range (what one frame can close at speed: 0.13 m at
  4 m/s), or a guarded region, covered ``NEAR_SHARE`` of the image: a surface
  that large cannot leave the view in one frame (33 ms: 3.4 degrees of yaw at 1.8 rad/s), so it
  is inside the minimum range now; every large region not touching a far return reads
  ``min_range_m``. A guarded blind frame counts as near, so a run of blind frames stays guarded
  until the camera measures something again. A sliver of a pillar does not count, neither as the
  frame before nor as a blind frame's border: passing one at 3 m/s and then facing open space
  past the range, the corridor's vehicle was held in front of nothing until its time ran out
  (10 of 100 benchmark episodes with a 50-pixel trigger, 4 with the blind frame's sliver as its
  border; docs/benchmarks.md "Near-field guard").

What it does not catch: a near surface whose no-return region merges with open space beyond the
range (it touches a far return, so the ``open`` rule owns it). The vehicle is then within the
minimum range of a surface's edge, about 0.15 m from contact with a 0.25 m radius.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# A region is guarded when at least this share of its measured border lies within BORDER_BAND_M
# of the minimum range: the surface that continues into it is most of what surrounds it.
NEAR_BORDER_SHARE = 0.5
BORDER_BAND_M = 0.05
# Fewer measured pixels than this share of the frame: a blind frame (a wall fills the view).
BLIND_SHARE = 0.02
# A frame "saw a near surface" when this share of its pixels lies within the band (or is guarded).
NEAR_SHARE = 0.25

_FULL_3 = np.ones((3, 3), np.uint8)


@dataclass
class NearFieldGuard:
    """Per camera stream (it remembers whether the last frame saw a near surface)."""

    min_range_m: float  # the camera's minimum range: what a guarded region reads
    d_max: float  # the network camera's range: a measured depth beyond it is a far return
    band_m: float = 0.2  # a surface within this of min_range_m is near (for the blind-frame memory)
    min_px: int = 2000  # a region of holes this large (pixels) is considered
    hole_max_m: float = 0.1  # a pixel at most this deep is a hole (the preprocessor's min_depth_m)
    guarded_frames: int = 0  # frames in which some region was guarded (for status and tests)
    _near_before: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        if not (self.hole_max_m < self.min_range_m and self.band_m > 0):
            raise ValueError(f"min_range_m must be above min_depth_m ({self.hole_max_m} m) and the band "
                             f"positive, got {self.min_range_m} / {self.band_m} m")
        self.near_m = self.min_range_m + self.band_m
        self.border_m = self.min_range_m + min(BORDER_BAND_M, self.band_m)
        # cv2.inRange bounds (inclusive) of a measured pixel nearer than near_m
        self._near_lo = float(np.nextafter(np.float32(self.hole_max_m), np.float32(np.inf)))
        self._near_hi = float(np.nextafter(np.float32(self.near_m), np.float32(0.0)))

    def forget(self) -> None:
        """A new stream (an episode, a camera restart): no near surface remembered."""
        self._near_before = False

    def apply(self, depth_m: np.ndarray) -> np.ndarray:
        """``depth_m`` (metres, holes <= hole_max_m) with guarded regions at ``min_range_m``;
        the input itself when none is guarded."""
        holes = (depth_m <= self.hole_max_m).view(np.uint8)
        n_holes = cv2.countNonZero(holes)
        near_px = cv2.countNonZero(cv2.inRange(depth_m, self._near_lo, self._near_hi))
        blind = holes.size - n_holes < BLIND_SHARE * holes.size
        out = depth_m
        # Nothing near and no blind frame after a near one (most frames): no region can qualify.
        if n_holes >= self.min_px and (self._near_before if blind else near_px > 0):
            guarded = self._guarded_labels(depth_m, holes, blind)
            if guarded is not None:
                out = depth_m.copy()
                np.copyto(out, np.float32(self.min_range_m), where=guarded)
                self.guarded_frames += 1
                near_px += cv2.countNonZero(guarded.view(np.uint8))
        self._near_before = near_px >= NEAR_SHARE * holes.size
        return out

    def _guarded_labels(self, depth_m: np.ndarray, holes: np.ndarray, blind: bool) -> np.ndarray | None:
        """The mask of guarded pixels, None if no region is guarded."""
        # 8-connected regions number at most a quarter of the pixels: 16-bit labels while they fit
        # (OpenCV dilates 16-bit images, not 32-bit integer ones)
        wide = holes.size // 4 >= 65535
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            holes, connectivity=8, ltype=cv2.CV_32S if wide else cv2.CV_16U)
        large = stats[:, cv2.CC_STAT_AREA] >= self.min_px
        large[0] = False  # label 0 is the measured pixels
        if not large.any():
            return None
        # Each measured pixel next to a hole, with the largest label around it: the region it borders.
        neighbour = (cv2.dilate(labels.astype(np.float32), _FULL_3).astype(np.int64) if wide
                     else cv2.dilate(labels, _FULL_3))
        ring = (holes == 0) & (neighbour > 0)
        region = neighbour[ring]
        depth = depth_m[ring]
        border = np.bincount(region, minlength=n)
        near = np.bincount(region, weights=depth < self.border_m, minlength=n)
        far = np.bincount(region, weights=depth > self.d_max, minlength=n)
        closed = large & (far == 0)
        if blind:  # the few pixels left say little (a pillar's last sliver as it leaves the view)
            pick = closed if self._near_before else np.zeros_like(closed)
        else:
            pick = closed & (border > 0) & (near >= NEAR_BORDER_SHARE * border)
        if not pick.any():
            return None
        return np.take(pick, labels)
