"""The flight profile per reference speed and camera: what a mission for that flight sets.

From ``FAST_PROFILE_SPEED`` on, the NMPC's fast profile (``config/nmpc_fast.yaml``: tuned at
3 m/s, docs/benchmarks.md "The fast profile"); with a simulated stereo camera (a StereoShadow
part of the sensing preset), the D455 preprocessing with that camera's baseline (stereo holes,
the ``open`` rule for no-return regions). Below it, the defaults (``config/nmpc.yaml``,
IP-Basic alone): what the 1.5 m/s benchmark rows were flown with. ``make demo`` and
``python -m tools.sim sweep --flight-profile`` fly it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
FAST_PROFILE_SPEED = 2.5  # m/s: config/nmpc_fast.yaml's range
FAST_NMPC = ROOT / "config" / "nmpc_fast.yaml"


def flight_settings(speed: float, sensing: Any) -> dict[str, object]:
    """EpisodeSpec fields of a mission flown at ``speed`` with the camera of ``sensing`` (a
    tools.sim.sensing preset); empty below FAST_PROFILE_SPEED."""
    from .sensing import StereoShadow

    if speed < FAST_PROFILE_SPEED:
        return {}
    fields: dict[str, object] = {"nmpc_file": str(FAST_NMPC)}
    stereo = [part for part in sensing.camera if isinstance(part, StereoShadow)]
    if stereo:
        fields.update(hole_rule="open", stereo_baseline_m=stereo[0].baseline_m)
    return fields
