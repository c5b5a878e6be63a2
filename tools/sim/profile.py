"""The flight profile per reference speed and camera: what a mission for that flight sets.

The NMPC settings come in speed bands (:data:`BANDS`), each from its ``from_speed`` up to the
next band's: below ``FAST_PROFILE_SPEED`` the defaults (``config/nmpc.yaml``, IP-Basic alone:
what the 1.5 m/s benchmark rows were flown with); from it the fast profile
(``config/nmpc_fast.yaml``: tuned at 3 m/s, docs/benchmarks.md "The fast profile"); from 4 m/s
the 4 m/s profile (``config/nmpc_fast4.yaml``: tuned at 4 m/s, "The 4 m/s profile"). From
``FAST_PROFILE_SPEED`` on, a simulated stereo camera (a StereoShadow part of the sensing preset)
gets the D455 preprocessing with that camera's baseline (stereo holes, the ``open`` rule for
no-return regions). ``make demo`` and ``python -m tools.sim sweep --flight-profile`` fly it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class SpeedBand:
    """An NMPC file for references from ``from_speed`` (m/s) up to the next band's."""

    from_speed: float
    nmpc_file: Path


FAST_PROFILE_SPEED = 2.5  # m/s: where the defaults end
FAST_NMPC = ROOT / "config" / "nmpc_fast.yaml"
FAST4_NMPC = ROOT / "config" / "nmpc_fast4.yaml"
BANDS = (SpeedBand(FAST_PROFILE_SPEED, FAST_NMPC), SpeedBand(4.0, FAST4_NMPC))


def nmpc_file_for(speed: float) -> Path | None:
    """The NMPC file of the band holding ``speed``; None below the first band (the defaults)."""
    held = [band for band in BANDS if speed >= band.from_speed]
    return max(held, key=lambda band: band.from_speed).nmpc_file if held else None


def flight_settings(speed: float, sensing: Any) -> dict[str, object]:
    """EpisodeSpec fields of a mission flown at ``speed`` with the camera of ``sensing`` (a
    tools.sim.sensing preset); empty below FAST_PROFILE_SPEED."""
    from .sensing import StereoShadow

    nmpc_file = nmpc_file_for(speed)
    if nmpc_file is None:
        return {}
    fields: dict[str, object] = {"nmpc_file": str(nmpc_file)}
    stereo = [part for part in sensing.camera if isinstance(part, StereoShadow)]
    if stereo:
        fields.update(hole_rule="open", stereo_baseline_m=stereo[0].baseline_m)
    return fields
