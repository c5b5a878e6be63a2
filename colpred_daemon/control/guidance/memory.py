"""A short memory of where the vehicle has been and which headings it found blocked.

Lives in the odometry frame, on coarse cells (``cell_m``, 1 m): odometry drift of a few tens of
centimetres moves the vehicle to a neighbouring cell at most, and everything decays with
``half_life_s``, so an old, drifted memory fades instead of walling the vehicle in.
"""
from __future__ import annotations

import math

import numpy as np

HEADING_BINS = 16  # 22.5 deg each


def heading_bin(yaw: float) -> int:
    return int(round((yaw % (2 * math.pi)) / (2 * math.pi) * HEADING_BINS)) % HEADING_BINS


class Memory:
    def __init__(self, cell_m: float, half_life_s: float) -> None:
        self.cell_m = float(cell_m)
        self.rate = math.log(2.0) / float(half_life_s)
        self._visits: dict[tuple[int, int], tuple[float, float]] = {}  # cell -> (seconds, stamp)
        self._blocked: dict[tuple[int, int, int], tuple[float, float]] = {}  # (cell, bin) -> (w, t)

    def cell(self, p: np.ndarray) -> tuple[int, int]:
        return (int(math.floor(p[0] / self.cell_m)), int(math.floor(p[1] / self.cell_m)))

    def _decayed(self, entry: tuple[float, float] | None, t: float) -> float:
        if entry is None:
            return 0.0
        v, t0 = entry
        return v * math.exp(-self.rate * max(t - t0, 0.0))

    def visit(self, p: np.ndarray, t: float, dt: float) -> None:
        c = self.cell(p)
        self._visits[c] = (self._decayed(self._visits.get(c), t) + dt, t)

    def visits(self, p: np.ndarray, t: float) -> float:
        """Decayed seconds spent in the cell of p (W point)."""
        return self._decayed(self._visits.get(self.cell(p)), t)

    def mark_blocked(self, p: np.ndarray, yaw: float, t: float, weight: float = 1.0) -> None:
        key = (*self.cell(p), heading_bin(yaw))
        self._blocked[key] = (min(1.0, self._decayed(self._blocked.get(key), t) + weight), t)

    def blocked(self, p: np.ndarray, yaw: float, t: float) -> float:
        """0..1: how surely the heading was found blocked from p's cell (decayed)."""
        return self._decayed(self._blocked.get((*self.cell(p), heading_bin(yaw))), t)

    def forget_old(self, t: float, floor: float = 0.01) -> None:
        """Drop entries decayed below ``floor`` (keeps the memory small on long flights)."""
        for d in (self._visits, self._blocked):
            for k in [k for k, e in d.items() if self._decayed(e, t) < floor]:
                del d[k]

    def __len__(self) -> int:
        return len(self._visits) + len(self._blocked)
