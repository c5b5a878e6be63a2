"""Time bases for the daemon: every task reads time and sleeps through an injected
:class:`~colpred_daemon.timebase.Clock` (the protocol lives a floor lower, so sources and
vehicle links can take a clock without importing the runtime).

* :class:`WallClock` - the drone: ``time.monotonic`` plus the asyncio loop; blocking work (hole
  filling, encoding, NMPC steps) runs in a thread pool so the event loop stays responsive.
* :class:`SimClock` - lockstep simulation and ``--dry-run --fast``: time only moves when the
  simulator calls :meth:`SimClock.advance_to`; sleepers wake in deadline order (ties in the order
  they went to sleep), and blocking work runs inline, i.e. it takes zero simulated time. That makes
  a simulated run deterministic given its inputs.

``run_blocking`` is part of the clock because *where* compute happens is part of the time model:
on wall time it must leave the loop, on simulated time it must not let the loop run ahead.
"""
from __future__ import annotations

import asyncio
import heapq
import itertools
import os
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, TypeVar

from ..timebase import Clock
from . import timerfd

__all__ = ["Clock", "SimClock", "WallClock", "lower_thread_priority"]

T = TypeVar("T")


def process_policy() -> tuple[int, int]:
    """The main thread's scheduling policy (without SCHED_RESET_ON_FORK) and priority.

    Read from the main thread (tid = pid), not the caller: under systemd
    (``CPUSchedulingPolicy=fifo`` + ``CPUSchedulingResetOnFork=yes``) only the main thread is
    real-time; every thread it creates starts SCHED_OTHER (reset-on-fork applies to threads
    too), so a worker asking for its own policy would see SCHED_OTHER."""
    pid = os.getpid()
    try:
        pol = os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        return pol, os.sched_getparam(pid).sched_priority
    except (AttributeError, OSError):
        return 0, 0


def _set_thread_realtime(pol: int, prio: int) -> bool:
    """The calling thread to ``pol``/``prio`` (reset-on-fork kept: children start normal)."""
    return _set_thread_realtime_tid(0, pol, prio)


def _set_thread_realtime_tid(tid: int, pol: int, prio: int) -> bool:
    try:
        flag = getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(tid, pol | flag, os.sched_param(prio))
        return True
    except (AttributeError, OSError):  # no CAP_SYS_NICE / RLIMIT_RTPRIO (systemd: LimitRTPRIO)
        return False


def match_loop_priority() -> None:
    """Give the calling thread (an NMPC-step worker) the event loop's real-time priority.

    Without it the NMPC step of a real-time daemon ran SCHED_OTHER (see process_policy) and
    waited behind any busy process: stale latents and late setpoints under load (issue 15)."""
    pol, prio = process_policy()
    if pol in (os.SCHED_FIFO, os.SCHED_RR):
        _set_thread_realtime(pol, prio)


def lower_thread_priority(nice: int) -> None:
    """Make the calling thread a background thread, below the event loop and the NMPC step.

    Normal (SCHED_OTHER) process: raise the thread's nice value by ``nice``. Real-time process
    (systemd ``CPUSchedulingPolicy=fifo``): real-time but ``1 + nice // 2`` priority levels
    below the main thread. Not SCHED_OTHER: a background thread holding the GIL and preempted
    by other processes' threads would stall the real-time loop (priority inversion through the
    GIL); as a lower real-time thread it only yields to the loop and drops the GIL within the
    switch interval. Setting a real-time policy on a new thread needs CAP_SYS_NICE or
    RLIMIT_RTPRIO (the unit's ``LimitRTPRIO``); without either, the thread is niced."""
    import threading

    pol, prio = process_policy()
    if pol in (os.SCHED_FIFO, os.SCHED_RR) and _set_thread_realtime(
            pol, max(1, prio - 1 - nice // 2)):
        return
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        pass


_lower_priority = lower_thread_priority


class WallClock:
    """Monotonic wall time. Blocking work runs on two thread pools: ``control`` (NMPC steps) at
    normal priority and ``background`` (replay decoding, hole filling, encoding) at
    ``background_nice``, so under CPU contention the event loop and the NMPC step win."""

    def __init__(self, workers: int = 2, spin_s: float = 0.0, background_nice: int = 5,
                 precise: bool | None = None) -> None:
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="colpred-ctl",
                                        initializer=match_loop_priority)
        # +1: a camera driver may park one background worker in a blocking frame wait
        self._bg = ThreadPoolExecutor(max_workers=workers + 1, thread_name_prefix="colpred-bg",
                                      initializer=_lower_priority, initargs=(background_nice,))
        # the guidance planner's own thread (one plan at a time), created on its first use
        self._background_nice = background_nice
        self._planner: ThreadPoolExecutor | None = None
        # Wake-ups: a timerfd per event loop (runtime/timerfd.py) wakes every sleeper at its
        # deadline without blocking the loop. Without one (not Linux) asyncio's timer is used,
        # 0-1 ms late (whole-ms selector timeouts), and the control tick (tick_until) wakes
        # spin_s early and sleeps the rest in time.sleep (blocking the loop for that long).
        self._spin_s = spin_s
        self._precise = timerfd.available() if precise is None else precise
        self._timers: timerfd.LoopTimers | None = None

    def now(self) -> float:
        return time.monotonic()

    def _loop_timers(self) -> "timerfd.LoopTimers | None":
        if not self._precise:
            return None
        loop = asyncio.get_running_loop()
        if self._timers is None or self._timers.loop is not loop:
            self._timers = timerfd.LoopTimers(loop)
        return self._timers

    async def sleep_until(self, t: float) -> None:
        timers = self._loop_timers()
        if timers is not None:
            if t <= time.monotonic():
                await asyncio.sleep(0)
                return
            fut = timers.wake_at(t)
            try:
                await fut
            finally:
                fut.cancel()
            return
        dt = t - time.monotonic()
        await asyncio.sleep(dt if dt > 0 else 0)
        while time.monotonic() < t:  # the loop woke early (timer resolution)
            await asyncio.sleep(0)

    async def sleep_until_or(self, t: float, wake: "asyncio.Future[Any]") -> bool:
        """Sleep until ``t``, ending early when ``wake`` completes: True if it did."""
        if wake.done():
            return True
        if t <= time.monotonic():
            return False
        timers = self._loop_timers()
        if timers is None:
            await asyncio.wait((wake,), timeout=t - time.monotonic())
            return wake.done()
        fut = timers.wake_at(t)
        try:
            await asyncio.wait((fut, wake), return_when=asyncio.FIRST_COMPLETED)
        finally:
            fut.cancel()
        return wake.done()

    async def tick_until(self, t: float) -> None:
        """The control tick's wake-up. With a timerfd, :meth:`sleep_until`. Without one, the
        loop's timer to ``spin_s`` before ``t`` and a high-resolution ``time.sleep`` for the rest
        (GIL released, but the loop blocked); only the tick does this: when every sleeper did
        (pose and depth replay, supervisor), one's blocking rest delayed another's tick."""
        if self._precise:
            await self.sleep_until(t)
            return
        dt = t - time.monotonic()
        if dt > self._spin_s:
            await asyncio.sleep(dt - self._spin_s)
        else:
            await asyncio.sleep(0)
        if self._spin_s > 0:
            rest = t - time.monotonic()
            if 0 < rest <= self._spin_s:
                time.sleep(rest)
                # let work that completed meanwhile (e.g. a new latent) land before the tick
                await asyncio.sleep(0)
                await asyncio.sleep(0)
        while time.monotonic() < t:  # the loop woke early (timer resolution)
            await asyncio.sleep(0)

    async def sleep(self, dt: float) -> None:
        await self.sleep_until(time.monotonic() + max(0.0, dt))

    async def run_blocking(self, fn: Callable[..., T], *args: Any, lane: str = "control") -> T:
        if lane == "loop":  # short, latency-critical work: the hop would cost more than it blocks
            return fn(*args)
        loop = asyncio.get_running_loop()
        if lane == "planner":
            if self._planner is None:
                self._planner = ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="colpred-plan",
                    initializer=_lower_priority, initargs=(self._background_nice,))
            return await loop.run_in_executor(self._planner, fn, *args)
        return await loop.run_in_executor(self._bg if lane == "background" else self._pool,
                                          fn, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._bg.shutdown(wait=False, cancel_futures=True)
        if self._planner is not None:
            self._planner.shutdown(wait=False, cancel_futures=True)
        if self._timers is not None:
            self._timers.close()
            self._timers = None


class SimClock:
    """Simulated time, advanced explicitly; see the module docstring.

    Typical lockstep driver (the simulator)::

        clock = SimClock()
        ...start the daemon task...
        while running:
            world.step(dt); camera.publish(...)      # simulator side
            await clock.advance_to(clock.now() + dt) # daemon tasks due by then run, in order
    """

    def __init__(self, start: float = 0.0, settle_turns: int = 64) -> None:
        self._t = float(start)
        self._heap: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._settle_turns = settle_turns

    def now(self) -> float:
        return self._t

    async def sleep_until(self, t: float) -> None:
        if t <= self._t:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._heap, (float(t), next(self._order), fut))
        await fut

    async def sleep_until_or(self, t: float, wake: "asyncio.Future[Any]") -> bool:
        """Sleep until ``t`` on simulated time, ending early when ``wake`` completes (True)."""
        if wake.done():
            return True
        if t <= self._t:
            await asyncio.sleep(0)
            return wake.done()
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._heap, (float(t), next(self._order), fut))
        try:
            await asyncio.wait((fut, wake), return_when=asyncio.FIRST_COMPLETED)
        finally:
            if not fut.done():
                fut.cancel()  # dropped from the heap by _drop_cancelled
        return wake.done()

    async def tick_until(self, t: float) -> None:
        """The control tick's wake-up: on simulated time exactly :meth:`sleep_until`."""
        await self.sleep_until(t)

    async def sleep(self, dt: float) -> None:
        await self.sleep_until(self._t + max(0.0, dt))

    async def run_blocking(self, fn: Callable[..., T], *args: Any, lane: str = "control") -> T:
        await asyncio.sleep(0)  # still a scheduling point, like the executor hop on wall time
        return fn(*args)

    def next_deadline(self) -> float | None:
        self._drop_cancelled()
        return self._heap[0][0] if self._heap else None

    def _drop_cancelled(self) -> None:
        while self._heap and self._heap[0][2].done():
            heapq.heappop(self._heap)

    async def settle(self) -> None:
        """Let every task that can run without time passing run (bounded number of loop turns)."""
        loop = asyncio.get_running_loop()
        for _ in range(self._settle_turns):
            await asyncio.sleep(0)
            ready = getattr(loop, "_ready", None)  # CPython detail; fall back to the full budget
            if ready is not None and len(ready) == 0:
                return

    async def advance_to(self, t: float) -> None:
        """Move time to ``t``, waking each sleeper at its own deadline and letting it run."""
        await self.settle()
        while True:
            self._drop_cancelled()
            if not self._heap or self._heap[0][0] > t:
                break
            deadline, _, fut = heapq.heappop(self._heap)
            self._t = max(self._t, deadline)
            fut.set_result(None)
            # Wake everything due at exactly this instant before letting them run.
            while self._heap and self._heap[0][0] <= self._t:
                _, _, f = heapq.heappop(self._heap)
                if not f.done():
                    f.set_result(None)
            await self.settle()
        self._t = max(self._t, float(t))

    async def advance(self, dt: float) -> None:
        await self.advance_to(self._t + dt)

    async def run_free(self, stop: asyncio.Event | None = None, idle_step: float = 0.01) -> None:
        """Run as fast as possible: jump to the next deadline whenever everything is idle.

        ``--dry-run --fast`` uses this. If nothing sleeps on the clock, time moves by ``idle_step``
        so sources polling real resources still make progress.
        """
        while stop is None or not stop.is_set():
            await self.settle()
            nxt = self.next_deadline()
            await self.advance_to(nxt if nxt is not None else self._t + idle_step)

    def close(self) -> None:
        pass
