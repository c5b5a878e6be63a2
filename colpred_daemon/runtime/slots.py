"""Latest-value slots: the only coupling between the daemon's tasks.

A :class:`Slot` holds one value with the time it describes (``stamp``, e.g. the capture time of a
depth frame, not the time it was put) and a sequence number that increases on every put. ``put``
never blocks and never allocates a queue; a reader that is slower than the writer simply sees the
newest value and can tell from ``seq`` how many it missed. Readers may ``await wait_newer(seq)``
to sleep until something newer than what they hold arrives; that wait never delays the writer.
"""
from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Stamped(Generic[T]):
    value: T
    stamp: float
    seq: int


class Slot(Generic[T]):
    def __init__(self, name: str = "") -> None:
        self.name = name
        self._latest: Stamped[T] | None = None
        self._seq = 0
        self._waiters: list[asyncio.Future[None]] = []

    def put(self, value: T, stamp: float) -> Stamped[T]:
        self._seq += 1
        item = Stamped(value, float(stamp), self._seq)
        self._latest = item
        waiters, self._waiters = self._waiters, []
        for w in waiters:
            if not w.done():
                w.set_result(None)
        return item

    def latest(self) -> Stamped[T] | None:
        return self._latest

    @property
    def seq(self) -> int:
        return self._seq

    def clear(self) -> None:
        """Forget the value (e.g. after a source restart) but keep seq monotonic."""
        self._latest = None

    def newer(self, seq: int) -> "asyncio.Future[None]":
        """A future that completes once an item with seq > ``seq`` is put (done already if one
        is there). For waits that end on the first of several events (the control tick)."""
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        if self._seq > seq and self._latest is not None:
            fut.set_result(None)
        else:
            self._waiters.append(fut)
        return fut

    async def wait_newer(self, seq: int) -> Stamped[T]:
        """Return the latest item once its seq is > ``seq``."""
        while self._latest is None or self._latest.seq <= seq:
            fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._waiters.append(fut)
            try:
                await fut
            finally:
                if fut in self._waiters:
                    self._waiters.remove(fut)
        return self._latest
