"""Progress monitoring: a stall is no progress toward the goal for a while."""
from __future__ import annotations

import math


class StallDetector:
    """Stall when the best distance to the goal has not improved by ``progress_m`` within
    ``window_s``. After a stall the window restarts; :meth:`escaped` tells when the distance beat
    the best one of before the stall by ``progress_m`` (the escape worked)."""

    def __init__(self, window_s: float, progress_m: float) -> None:
        self.window_s = float(window_s)
        self.progress_m = float(progress_m)
        self.reset(math.inf, 0.0)

    def reset(self, distance: float, t: float) -> None:
        self.best = distance  # the anchor: the distance when progress was last made
        self.best_t = t
        self.closest = distance  # the closest the vehicle has been
        self.stalled_at_best: float | None = None

    def restart(self, distance: float, t: float) -> None:
        """A new window from here (after exploring), keeping the record of the last stall."""
        self.best, self.best_t = distance, t
        self.closest = min(self.closest, distance)

    def update(self, distance: float, t: float) -> bool:
        """True once per stall."""
        self.closest = min(self.closest, distance)
        if distance < self.best - self.progress_m or not math.isfinite(self.best):
            self.best, self.best_t = distance, t
            return False
        if t - self.best_t >= self.window_s:
            self.stalled_at_best = self.closest
            self.best_t = t  # a new window: the next stall is another window away
            self.best = distance
            return True
        return False

    def escaped(self, distance: float) -> bool:
        """True once, when the distance beats the closest one before the stall by progress_m."""
        if self.stalled_at_best is not None and distance < self.stalled_at_best - self.progress_m:
            self.stalled_at_best = None
            return True
        return False
