"""Progress monitoring: a stall is no progress toward the goal for a while."""
from __future__ import annotations

import math

import numpy as np


class StallDetector:
    """Stall when the best distance to the goal has not improved by ``progress_m`` within
    ``window_s``, and the vehicle is within ``travel_m`` of where that window began (flying along
    a wall to the opening in it is no stall: the distance to the goal hardly changes on the way,
    and a stall there blocked the way it was led and sent it back; inf: off). After a stall the
    window restarts; :meth:`escaped` tells when the distance beat the best one of before the
    stall by ``progress_m`` (the escape worked)."""

    def __init__(self, window_s: float, progress_m: float, travel_m: float = math.inf) -> None:
        self.window_s = float(window_s)
        self.progress_m = float(progress_m)
        self.travel_m = float(travel_m)
        self.reset(math.inf, 0.0)

    def reset(self, distance: float, t: float) -> None:
        self.best = distance  # the anchor: the distance when progress was last made
        self.best_t = t
        self.best_p: np.ndarray | None = None  # where the window began (xy), once known
        self.closest = distance  # the closest the vehicle has been
        self.stalled_at_best: float | None = None

    def restart(self, distance: float, t: float, p: np.ndarray | None = None) -> None:
        """A new window from here (after exploring), keeping the record of the last stall."""
        self.best, self.best_t = distance, t
        self.best_p = None if p is None else np.array(p[:2], float)
        self.closest = min(self.closest, distance)

    def update(self, distance: float, t: float, p: np.ndarray | None = None) -> bool:
        """True once per stall (``p``: the vehicle's position, for ``travel_m``)."""
        self.closest = min(self.closest, distance)
        xy = None if p is None else np.array(p[:2], float)
        if self.best_p is None:
            self.best_p = xy
        travelled = (xy is not None and self.best_p is not None
                     and float(np.hypot(*(xy - self.best_p))) > self.travel_m)
        if distance < self.best - self.progress_m or not math.isfinite(self.best) or travelled:
            self.best, self.best_t, self.best_p = distance, t, xy
            return False
        if t - self.best_t >= self.window_s:
            self.stalled_at_best = self.closest
            self.best_t = t  # a new window: the next stall is another window away
            self.best, self.best_p = distance, xy
            return True
        return False

    def escaped(self, distance: float) -> bool:
        """True once, when the distance beats the closest one before the stall by progress_m."""
        if self.stalled_at_best is not None and distance < self.stalled_at_best - self.progress_m:
            self.stalled_at_best = None
            return True
        return False
