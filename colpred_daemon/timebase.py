"""The clock protocol every part of the daemon reads time through (no dependencies).

It sits below sources, vehicle and runtime so that all of them can take a clock; the
implementations (``WallClock``, ``SimClock``) are the runtime's (``colpred_daemon.runtime.clock``).
"""
from __future__ import annotations

from typing import Any, Callable, Protocol, TypeVar, runtime_checkable

T = TypeVar("T")


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""

    async def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (immediately, after one loop turn, if already past)."""

    async def sleep(self, dt: float) -> None: ...

    async def sleep_until_or(self, t: float, wake: Any) -> bool:
        """Sleep until ``t`` or until the future ``wake`` completes; True if ``wake`` did."""

    async def tick_until(self, t: float) -> None:
        """``sleep_until`` for the control tick: as precise as the clock can wake (the other
        sleepers may wake up to a millisecond late, never blocking the loop)."""

    async def run_blocking(self, fn: Callable[..., T], *args: Any, lane: str = "control") -> T:
        """Run CPU-bound ``fn(*args)`` without stalling the time base's other tasks.

        ``lane`` = "control" (solver work: the loop's priority), "background" (decoding,
        preprocessing, encoding: lower CPU priority so it never delays the control loop),
        "planner" (the guidance layer's path planning: its own thread at background priority,
        so a plan never occupies a worker that perception needs) or "loop" (short
        latency-critical work, the NMPC step: run on the caller's thread, where a thread hop
        would cost more than the work blocks the loop)."""
