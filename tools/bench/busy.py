"""A CPU-bound process pinned to one core (like `stress`): the "busy other core" of the
soak and pipeline benchmarks. An ordinary process (SCHED_OTHER, nice 0), whatever the
caller's real-time class."""
from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from typing import Iterator


def start_busy_loop(cpu: int) -> subprocess.Popen:
    def policy() -> None:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, {cpu})

    return subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=policy)


def stop_busy_loop(proc: subprocess.Popen | None) -> None:
    if proc is not None:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def busy_core(cpu: int | None) -> Iterator[subprocess.Popen | None]:
    """A busy loop on ``cpu`` for the ``with`` block (None: nothing)."""
    proc = start_busy_loop(cpu) if cpu is not None else None
    try:
        yield proc
    finally:
        stop_busy_loop(proc)
