"""Holes a stereo depth camera leaves for known geometric reasons, filled before IP-Basic.

A stereo pair measures a pixel of its reference imager only if the second imager sees the same
point. Two kinds of holes follow from the geometry alone, and their true content is known:

* **Occlusion shadows.** With the second imager ``baseline_m`` to the ``side`` of the reference one
  (a D455: depth on the left imager, the right one 95 mm to its right), the background just beside
  a nearer surface, on the side away from the second imager, is hidden from it. In an image row,
  a shadow is a run of holes between a farther measured pixel (outer side) and a nearer one, at
  most ``fx b (1/z_near - 1/z_far)`` pixels wide. What it hides is the background: the run is
  filled with the outer (farther) pixel's depth. IP-Basic alone would spread the *nearer*
  surface over it, so every near object grew by up to the baseline on that side.
* **The border band.** The outer image border loses ``fx b / z`` columns (the second imager's view
  ends there). A run of holes from that border, no wider than that for the first measured depth
  z, is the same surface continuing: filled with that depth (what IP-Basic would do, made exact).

Anything else (wider runs, runs whose outer side is not farther) is left as a hole for the hole
rule and IP-Basic. Numpy on float32, a few vectorised passes over the frame (< 1 ms at 480x270).

**Open space** (``open_space_holes``): a large no-return region (nothing within the sensor's
range) that borders a measured far return (a depth beyond ``d_max``) is open space seen past the
range's end (the far end of a corridor, the forest beyond the trunks). IP-Basic's 31x31 dilation
spread the nearest surface up to 18 px into it, closing the gaps between pillars seen against it.
Its pixels farther than ``spread_px`` from any measurement read as a far return; the ring within
``spread_px`` of a surface is filled by IP-Basic as before (edge holes, the silhouette's border).
Large regions with no far border (a surface inside the minimum range, a textureless near wall)
are not touched.
"""
from __future__ import annotations

import cv2
import numpy as np

STEREO_SIDES = ("right", "left")


def hole_runs(holes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal runs of True in a (H, W) mask: row, first column, end column (exclusive)."""
    h, w = holes.shape
    padded = np.zeros((h, w + 2), bool)
    padded[:, 1:-1] = holes
    # Each row starts and ends outside a run, so its changes alternate: start, end, start, ...
    change = np.flatnonzero(padded[:, 1:] != padded[:, :-1])
    rows, cols = np.divmod(change, w + 1)
    return rows[0::2], cols[0::2], cols[1::2]


def fill_stereo_shadows(depth_m: np.ndarray, fx: float, baseline_m: float, side: str = "right",
                        min_depth_m: float = 0.1, slack_px: float = 2.0) -> np.ndarray:
    """``depth_m`` (metres, holes <= ``min_depth_m``) with its occlusion shadows and border band
    filled (see the module docstring); returns a new array, holes elsewhere unchanged."""
    if side not in STEREO_SIDES:
        raise ValueError(f"stereo side must be right or left, got {side!r}")
    if baseline_m <= 0:
        return depth_m
    # Work as if the second imager were on the right: shadows then lie left of near objects.
    d = depth_m if side == "right" else depth_m[:, ::-1]
    h, w = d.shape
    rows, first, end = hole_runs(d <= min_depth_m)
    if rows.size == 0:
        return depth_m
    width = (end - first).astype(np.float32)
    has_l, has_r = first > 0, end < w
    zl = np.where(has_l, d[rows, np.maximum(first - 1, 0)], np.float32(np.inf))
    zr = np.where(has_r, d[rows, np.minimum(end, w - 1)], np.float32(0.0))
    fb = np.float32(fx * baseline_m)
    with np.errstate(divide="ignore"):
        inv_r = np.where(has_r, 1.0 / np.maximum(zr, np.float32(1e-6)), 0.0)
        inv_l = np.where(has_l, 1.0 / zl, 0.0)
    shadow = has_l & has_r & (zl > zr) & (width <= fb * (inv_r - inv_l) + slack_px)
    band = ~has_l & has_r & (width <= fb * inv_r + slack_px)
    pick = shadow | band
    if not pick.any():
        return depth_m
    value = np.where(shadow, zl, zr)[pick].astype(np.float32)  # shadow: the background; band: the surface
    start = rows[pick] * w + first[pick]
    length = (end - first)[pick]
    offsets = np.arange(int(length.sum())) - np.repeat(np.cumsum(length) - length, length)
    out = np.array(d, dtype=np.float32, copy=True)
    out.reshape(-1)[np.repeat(start, length) + offsets] = np.repeat(value, length)
    return out if side == "right" else np.ascontiguousarray(out[:, ::-1])


def open_space_holes(depth_m: np.ndarray, d_max: float, spread_px: float,
                     min_depth_m: float = 0.1) -> np.ndarray:
    """``depth_m`` with the open-space regions (see the module docstring) read as a far return
    beyond ``spread_px`` of any measurement; returns a new array, or the input if none. A region
    qualifies by reaching farther than ``spread_px`` from every measurement (no pixel count)."""
    holes = (depth_m <= min_depth_m).view(np.uint8)
    k = 2 * int(spread_px) + 1
    # Farther than spread_px from any measurement: the whole k x k box around it is holes.
    deep = cv2.erode(holes, np.ones((k, k), np.uint8), borderType=cv2.BORDER_REPLICATE) if k > 1 else holes
    if not deep.any():
        return depth_m
    seeds = cv2.dilate((depth_m > d_max).view(np.uint8), _FULL_3).view(bool) & holes.view(bool)
    if not seeds.any():
        return depth_m
    # 8-connected regions number at most a quarter of the pixels: 16-bit labels while they fit
    ltype = cv2.CV_16U if holes.size // 4 < 65535 else cv2.CV_32S
    n, labels = cv2.connectedComponents(holes, connectivity=8, ltype=ltype)
    touching = np.zeros(n, bool)
    touching[labels[seeds]] = True  # hole regions touching a far return (8-neighbourhood)
    touching[0] = False
    region = np.take(touching, labels)
    region &= deep.view(bool)
    out = depth_m.copy()
    np.copyto(out, np.float32(2.0 * d_max), where=region)  # a far return: free up to d_max
    return out


_FULL_3 = np.ones((3, 3), np.uint8)
