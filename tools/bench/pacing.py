"""Pacing for the benches: work started on the instants of a fixed-period grid, as the daemon's
control ticks start it (docs/benchmarks.md "Pacing")."""
from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class Grid:
    """``wait()`` sleeps until the next instant of a grid of ``period_s`` (0: returns at once).
    A start that is late by less than a period keeps the grid; a later one restarts it there."""

    period_s: float
    _next: float = field(default_factory=time.perf_counter)

    def wait(self) -> None:
        if self.period_s <= 0:
            return
        self._next = max(self._next + self.period_s, time.perf_counter())
        time.sleep(max(0.0, self._next - time.perf_counter()))
