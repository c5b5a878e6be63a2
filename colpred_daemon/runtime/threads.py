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
