"""CPU wake-up latency request (Linux PM QoS, ``/dev/cpu_dma_latency``) held while the daemon runs.

Why: between two 100 Hz ticks an idle core enters a sleep state, and waking it for the timer, a
frame or a worker costs time. On the 2-core test VM (cpuidle driver ``haltpoll``) an idle vCPU
halts: with nothing else running, the control period's jitter p99 was 0.8-1.3 ms and depth ->
setpoint p99 12.5-17 ms; with a 0 us request held, 0.23-0.65 ms and 9.8-9.9 ms, about what a busy
loop on the other core gave (docs/benchmarks.md, "pipeline"). This is the knob real-time Linux
setups use (the ``latency-performance`` tuned profile, cyclictest): the kernel keeps the
request while the file stays open and drops it when it is closed, including when the process
dies. The cost is power: the cores poll instead of sleeping.

Writing the file needs root or a udev rule (``systemd/99-colpred-cpu-latency.rules``); without
it the daemon warns once and runs as before.
"""
from __future__ import annotations

import logging
import os
import struct
from dataclasses import dataclass
from pathlib import Path

DEVICE = Path("/dev/cpu_dma_latency")
log = logging.getLogger("colpred.runtime")


@dataclass
class CpuLatencyRequest:
    """An open PM QoS request; ``close()`` (or the process's end) withdraws it."""

    latency_us: int
    path: Path
    _fd: int | None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "CpuLatencyRequest":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def request_cpu_latency(latency_us: int, path: Path = DEVICE) -> tuple[CpuLatencyRequest, str]:
    """Ask the kernel to keep every core's wake-up latency at most ``latency_us``.

    Returns the request (``held`` False when it could not be made) and, if not held, a one-line
    reason. Never raises: without the request the daemon only wakes a little later.
    """
    if latency_us < 0:
        raise ValueError(f"cpu latency must be >= 0 us, got {latency_us}")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as e:
        return CpuLatencyRequest(latency_us, path, None), f"{path}: {e.strerror or e}"
    try:
        os.write(fd, struct.pack("i", latency_us))  # the binary form: a native int32
    except OSError as e:
        os.close(fd)
        return CpuLatencyRequest(latency_us, path, None), f"{path}: {e.strerror or e}"
    return CpuLatencyRequest(latency_us, path, fd), ""


def hold_cpu_latency(enabled: bool, latency_us: int, path: Path = DEVICE) -> CpuLatencyRequest:
    """The runtime's entry point: the request, or a warning naming why it is not held."""
    if not enabled:
        return CpuLatencyRequest(latency_us, path, None)
    req, why = request_cpu_latency(latency_us, path)
    if req.held:
        log.info("event=cpu_latency_request latency_us=%d", latency_us)
    else:
        log.warning("event=cpu_latency_unavailable reason=%r (cores may sleep between ticks: "
                    "install systemd/99-colpred-cpu-latency.rules or set runtime.cpu_latency_qos "
                    "false)", why)
    return req
