"""Run statistics for the summary (dry-run, bench, `ctl status`): bounded sample buffers."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

MAX_SAMPLES = 200_000  # ~30 min at 100 Hz; older samples fall off


class SampleRing:
    """The newest ``capacity`` float samples in one preallocated float64 array.

    A ``deque`` of Python floats costs ~32 bytes per sample and grows the heap for the first 30
    minutes of a flight (tens of MB, seen by the soak as RSS growth); this costs 8 bytes per
    sample, all of it touched at construction, so the daemon's memory is flat from the start.
    """

    def __init__(self, capacity: int = MAX_SAMPLES) -> None:
        self._a = np.full(capacity, np.nan)  # np.full writes every page: resident now, not later
        self._n = 0  # samples ever appended

    def append(self, x: float) -> None:
        self._a[self._n % self._a.size] = x
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, self._a.size)

    def values(self) -> np.ndarray:
        """The kept samples, oldest first (a copy)."""
        cap = self._a.size
        if self._n <= cap:
            return self._a[:self._n].copy()
        i = self._n % cap
        return np.concatenate((self._a[i:], self._a[:i]))

    def tail(self, n: int) -> np.ndarray:
        """The newest ``n`` samples, oldest first, without copying the whole buffer."""
        n = min(n, len(self))
        cap = self._a.size
        end = self._n % cap if self._n > cap else self._n
        if n <= end:
            return self._a[end - n:end].copy()
        return np.concatenate((self._a[cap - (n - end):], self._a[:end]))

    def __getitem__(self, k: int) -> float:
        n = len(self)
        if not -n <= k < n:
            raise IndexError("sample index out of range")
        k = k % n
        start = self._n - n
        return float(self._a[(start + k) % self._a.size])

    def __iter__(self) -> Iterator[float]:
        return iter(self.values().tolist())


def _buf() -> SampleRing:
    return SampleRing(MAX_SAMPLES)


def pct(x: Any) -> dict[str, float | None]:
    a = x.values() if isinstance(x, SampleRing) else np.asarray(list(x), float)
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None, "mean": None}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max()), "mean": float(a.mean())}


@dataclass
class RunStats:
    nominal_period: float = 0.01
    period_ms: SampleRing = field(default_factory=_buf)  # wake-to-wake period
    jitter_ms: SampleRing = field(default_factory=_buf)  # |period - nominal|
    late_ms: SampleRing = field(default_factory=_buf)  # wake time - scheduled time
    solve_ms: SampleRing = field(default_factory=_buf)  # NMPC step seen from the loop (hops too)
    solve_cpu_ms: SampleRing = field(default_factory=_buf)  # its CPU time in its thread
    latent_solve_ms: SampleRing = field(default_factory=_buf)  # the solves on a latent's arrival
    prepare_ms: SampleRing = field(default_factory=_buf)  # split-RTI preparation after a command
    prepare_cpu_ms: SampleRing = field(default_factory=_buf)  # ... its CPU time in its thread
    frame_latency_ms: SampleRing = field(default_factory=_buf)  # capture -> first setpoint using it
    capture_to_slot_ms: SampleRing = field(default_factory=_buf)  # capture -> depth slot
    perception_start_ms: SampleRing = field(default_factory=_buf)  # capture -> filling starts
    latent_ready_ms: SampleRing = field(default_factory=_buf)  # capture -> latent in its slot
    latent_to_setpoint_ms: SampleRing = field(default_factory=_buf)  # latent in slot -> setpoint
    fill_ms: SampleRing = field(default_factory=_buf)
    encode_ms: SampleRing = field(default_factory=_buf)
    plan_ms: SampleRing = field(default_factory=_buf)  # guidance plan (its own thread), wall
    plan_wait_ms: SampleRing = field(default_factory=_buf)  # request -> plan published
    field_ms: SampleRing = field(default_factory=_buf)  # guidance field rays (planner lane), wall
    ticks: int = 0
    overruns: int = 0
    frames: int = 0
    frames_rejected: int = 0
    latents: int = 0
    latents_without_pose: int = 0
    latent_solves: int = 0  # solves on a latent's arrival, between grid ticks
    poses: int = 0
    poses_rejected: int = 0
    setpoints_sent: int = 0
    motion_setpoints: int = 0
    zero_reasons: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    first_tick: float | None = None
    last_tick: float | None = None

    def tick(self, t: float, scheduled: float, prev: float | None) -> None:
        self.ticks += 1
        if self.first_tick is None:
            self.first_tick = t
        self.last_tick = t
        self.late_ms.append((t - scheduled) * 1e3)
        if prev is not None:
            p = (t - prev) * 1e3
            self.period_ms.append(p)
            self.jitter_ms.append(abs(p - self.nominal_period * 1e3))

    def zero(self, reason: str) -> None:
        self.zero_reasons[reason] = self.zero_reasons.get(reason, 0) + 1

    def summary(self) -> dict[str, Any]:
        dur = (self.last_tick - self.first_tick) if self.first_tick is not None and \
            self.last_tick is not None else 0.0
        return {
            "duration_s": dur,
            "ticks": self.ticks,
            "loop_rate_hz": (self.ticks - 1) / dur if dur > 0 else None,
            "overruns": self.overruns,
            "period_ms": pct(self.period_ms),
            "jitter_ms": pct(self.jitter_ms),
            "late_ms": pct(self.late_ms),
            "solve_ms": pct(self.solve_ms),
            "solve_cpu_ms": pct(self.solve_cpu_ms),
            "latent_solve_ms": pct(self.latent_solve_ms),
            "prepare_ms": pct(self.prepare_ms),
            "prepare_cpu_ms": pct(self.prepare_cpu_ms),
            "frame_to_setpoint_ms": pct(self.frame_latency_ms),
            "capture_to_slot_ms": pct(self.capture_to_slot_ms),
            "perception_start_ms": pct(self.perception_start_ms),
            "latent_ready_ms": pct(self.latent_ready_ms),
            "latent_to_setpoint_ms": pct(self.latent_to_setpoint_ms),
            "fill_ms": pct(self.fill_ms),
            "encode_ms": pct(self.encode_ms),
            "plan_ms": pct(self.plan_ms),
            "plan_wait_ms": pct(self.plan_wait_ms),
            "field_ms": pct(self.field_ms),
            "frames": self.frames, "frames_rejected": self.frames_rejected,
            "latents": self.latents, "latents_without_pose": self.latents_without_pose,
            "latent_solves": self.latent_solves,
            "poses": self.poses, "poses_rejected": self.poses_rejected,
            "setpoints_sent": self.setpoints_sent, "motion_setpoints": self.motion_setpoints,
            "zero_setpoint_reasons": dict(self.zero_reasons),
            "events": list(self.events),
        }
