"""The perception section of a mission: how a device depth frame is prepared for the encoder.

Keys (all optional; docs/architecture.md "Stereo holes" and "Hole rule"). The defaults are
IP-Basic alone (rule ``fill``, no stereo step): what every published benchmark row was flown
with. The candidate that won on the 3 m/s d455 tuning worlds (docs/benchmarks.md "Stereo holes
and the open rule") is, for a D455::

    perception:
      large_hole: open          # rule for large no-return regions: fill | free | near | open
      large_hole_px: 2000       # fill / free / near: a region of holes this large (pixels) is "large"
      open_spread_px: 3         # rule open: how far a surface still grows into open space (px)
      stereo_baseline_m: 0.095  # the depth camera's stereo baseline (D455); 0 = no shadow fill
      stereo_side: right        # where its second imager sits (D455: right of the depth imager)
      min_range_m: 0.4          # the camera's minimum range (an assumption for a D455 at 480x270);
                                # > 0: the near-field guard (perception/near_field.py) reads a
                                # no-return region inside it as that depth, not as free space
      near_band_m: 0.2          # a surface within this of min_range_m is near (blind-frame memory)

It becomes the default once the benchmark cells with d455 sensing are re-flown with it.

``DepthPreprocessor(camera)`` with no arguments is IP-Basic alone (rule fill, no stereo step);
the daemon and the simulator build theirs from this section.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

from ..geometry import CameraModel


@dataclass(frozen=True)
class PerceptionConfig:
    large_hole: Literal["fill", "free", "near", "open"] = "fill"
    large_hole_px: int = 2000
    open_spread_px: float = 3.0
    stereo_baseline_m: float = 0.0
    stereo_side: Literal["right", "left"] = "right"
    min_range_m: float = 0.0
    near_band_m: float = 0.2

    def validate(self) -> None:
        self.preprocessor(CameraModel())  # DepthPreprocessor names the field in its ValueError

    def preprocessor(self, camera: CameraModel):  # -> DepthPreprocessor
        from ..perception.filling import DepthPreprocessor

        return DepthPreprocessor(camera, **asdict(self))
