"""Precise wake-ups on the asyncio loop without blocking it: one Linux ``timerfd`` per loop.

asyncio's own timers wake 0-1 ms late (the selector's timeout is rounded up to whole
milliseconds). The control loop used to wake ``spin_s`` early and ``time.sleep`` the rest, which
blocks the whole event loop for up to ``spin_s`` per tick: a latent landing, a depth frame or a
pose then waited, and two sleepers spinning at once delayed each other's wake-ups (issue 17).
Here every deadline sits in one heap; a ``timerfd`` (CLOCK_MONOTONIC, the clock of
``time.monotonic``) armed for the earliest one makes the loop's selector return at that instant
(the kernel's high-resolution timer), and the due sleepers are woken then. Nothing blocks and
nothing spins.

Linux only (``timerfd_create`` through ctypes); :func:`available` says whether it works here, and
the wall clock falls back to its spin otherwise.
"""
from __future__ import annotations

import asyncio
import ctypes
import heapq
import itertools
import os
from typing import Any

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = os.O_CLOEXEC
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> Any | None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.timerfd_settime.argtypes = [ctypes.c_int, ctypes.c_int,
                                         ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def available() -> bool:
    """True where a timerfd can be created (Linux)."""
    if _LIBC is None:
        return False
    fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    if fd < 0:
        return False
    os.close(fd)
    return True


class LoopTimers:
    """Deadlines on one event loop, woken through one timerfd (see the module docstring)."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        assert _LIBC is not None
        fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.loop = loop
        self._fd = fd
        self._heap: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._armed: float | None = None
        self._spec = _Itimerspec()
        loop.add_reader(fd, self._on_ready)

    def close(self) -> None:
        if self._fd >= 0:
            try:
                self.loop.remove_reader(self._fd)
            except (RuntimeError, ValueError):  # the loop is closed already
                pass
            os.close(self._fd)
            self._fd = -1

    def _arm(self, t: float | None) -> None:
        """Arm for absolute monotonic time ``t`` (None: disarm)."""
        if t == self._armed:
            return
        sec = 0 if t is None else int(t)
        nsec = 0 if t is None else int((t - sec) * 1e9)
        if t is not None and sec == 0 and nsec == 0:
            nsec = 1  # an all-zero it_value would disarm
        self._spec.it_value.tv_sec, self._spec.it_value.tv_nsec = sec, nsec
        if _LIBC.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(self._spec), None):
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")
        self._armed = t

    def _on_ready(self) -> None:
        try:
            os.read(self._fd, 8)  # expiration count; only clears readability
        except BlockingIOError:
            pass
        self._armed = None
        self._wake_due()

    def _wake_due(self) -> None:
        import time

        now = time.monotonic()
        heap = self._heap
        while heap and (heap[0][2].done() or heap[0][0] <= now):
            _, _, fut = heapq.heappop(heap)
            if not fut.done():
                fut.set_result(None)
        self._arm(heap[0][0] if heap else None)

    def wake_at(self, t: float) -> "asyncio.Future[None]":
        """A future completed at monotonic time ``t`` (cancel it to drop the deadline)."""
        fut: asyncio.Future[None] = self.loop.create_future()
        heapq.heappush(self._heap, (float(t), next(self._order), fut))
        if self._heap[0][2] is fut:
            self._arm(float(t))
        return fut
