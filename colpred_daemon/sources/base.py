"""What the daemon consumes: depth frames and body poses, as async iterators driven by a Clock.

Depth frames are the *device* image in metres (0 = no data, like a RealSense z16 frame scaled by
its depth unit; a depth beyond the model's d_max = free up to d_max) with the device intrinsics; turning them into the model camera's normalized image
(hole filling, clipping, resampling) is preprocessing, see :mod:`colpred_daemon.perception.filling`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import AsyncIterator, Protocol, runtime_checkable

import numpy as np

from ..geometry import CameraModel, PoseSample
from ..timebase import Clock

__all__ = ["BEYOND_RANGE_FACTOR", "DepthFrame", "DepthSource", "Intrinsics", "PoseSample", "PoseSource", "SourceError"]


# What a simulated or mock device reports where its world has nothing within d_max but is not
# blind there (an open view onto far, textured surroundings): a measured depth of this many d_max.
# A real D455 measures well past the model's 5 m; 0 would instead mean "no measurement".
BEYOND_RANGE_FACTOR = 2.0


class SourceError(ValueError):
    """A source cannot start (device missing, unreadable file): one-line message."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth image (pixels); principal point in pixel-edge coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_camera(cam: CameraModel) -> "Intrinsics":
        return Intrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)

    def matches(self, other: "Intrinsics", tol: float = 1e-3) -> bool:
        return (
            self.width == other.width
            and self.height == other.height
            and all(abs(a - b) <= tol for a, b in zip(
                (self.fx, self.fy, self.cx, self.cy), (other.fx, other.fy, other.cx, other.cy)))
        )

    def to_dict(self) -> dict[str, float]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}

    @staticmethod
    def from_dict(d: dict) -> "Intrinsics":
        return Intrinsics(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                          float(d["cx"]), float(d["cy"]))


@dataclass(frozen=True)
class DepthFrame:
    """A device depth image: float32 (H, W) metres along z, 0 (or NaN) = no return/invalid."""

    depth_m: np.ndarray
    stamp: float  # capture time on the daemon's clock (s)
    seq: int
    intrinsics: Intrinsics


@runtime_checkable
class DepthSource(Protocol):
    def frames(self, clock: Clock) -> AsyncIterator[DepthFrame]: ...


@runtime_checkable
class PoseSource(Protocol):
    def poses(self, clock: Clock) -> AsyncIterator[PoseSample]: ...
