"""Thread pools of the numeric libraries, capped for a small shared CPU.

OpenBLAS and OpenCV split even tiny calls (the mock camera's (130k x 3) @ (3 x 3) ray rotation,
IP-Basic's dilations) over one thread per core and spin-wait for each other. With the other core
busy, every such call waits for a time slice there: measured 100-190 ms instead of 9-24 ms for
one mock frame (docs/benchmarks.md "reliability"), which left depth stale. The daemon already
parallelizes by pipeline stage (capture, perception, control), so each library call gets
``compute_threads`` (1 by default) threads.
"""
from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger("colpred.runtime")


def limit_compute_threads(n: int) -> dict[str, Any]:
    """Cap BLAS (through threadpoolctl, for every BLAS library loaded) and OpenCV to ``n``
    threads per call, process-wide. Returns what was set (for the log)."""
    done: dict[str, Any] = {}
    try:
        from threadpoolctl import threadpool_limits

        import numpy  # noqa: F401  (loads the BLAS library to be limited)

        threadpool_limits(limits=n, user_api="blas")
        done["blas"] = n
    except ImportError:
        log.warning("event=blas_threads_unlimited detail=\"threadpoolctl not installed\"")
    try:
        import cv2

        cv2.setNumThreads(n)
        done["opencv"] = n
    except ImportError:
        pass
    return done


def promote_library_threads() -> int:
    """Real-time daemon: raise the threads that libraries started (MAVSDK's receive and timer
    threads) from SCHED_OTHER to one level below the event loop. Returns how many.

    Under systemd every thread starts SCHED_OTHER (reset-on-fork, see runtime.clock
    .process_policy); MAVSDK receives telemetry and sends our setpoints on its own threads, so
    on a loaded CPU they waited behind ordinary processes: telemetry gaps over
    ``link_timeout_s`` left offboard (seen in the soak). Our own workers set their priority
    when they start (runtime.clock); only SCHED_OTHER threads at nice 0 are touched, so a
    background worker that could not go real-time (niced) stays below."""
    import os

    from .clock import _set_thread_realtime_tid, process_policy

    pol, prio = process_policy()
    if pol not in (os.SCHED_FIFO, os.SCHED_RR):
        return 0
    n = 0
    me = os.getpid()
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{me}/task")]
    except OSError:
        return 0
    for tid in tids:
        try:
            if os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) != \
                    os.SCHED_OTHER or os.getpriority(os.PRIO_PROCESS, tid) != 0:
                continue
        except OSError:  # the thread ended meanwhile
            continue
        n += _set_thread_realtime_tid(tid, pol, max(1, prio - 1))
    return n
