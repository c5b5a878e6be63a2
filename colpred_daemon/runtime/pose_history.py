"""Body poses over the last second or so, to look up the pose at a depth frame's capture time.

The NMPC constrains positions relative to the camera pose *at capture time* (the latent describes
that image), so the daemon pairs each latent with the pose interpolated at the frame's stamp:
linear in position and velocity, slerp in attitude. Beyond the newest sample it extrapolates with
the last velocity for at most ``max_extrapolation`` seconds; older than the oldest kept sample, or
further ahead than that, the lookup fails (None) and the frame is not used.
:class:`~colpred_daemon.geometry.PoseSample` lives in geometry (sources and links produce it).
"""
from __future__ import annotations

import bisect
from collections import deque

import numpy as np

from ..geometry import PoseSample, quat_normalize

__all__ = ["PoseHistory", "PoseSample", "slerp"]


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    d = float(np.dot(q0, q1))
    if d < 0.0:  # shortest path
        q1, d = -q1, -d
    if d > 0.9995:
        return quat_normalize(q0 + s * (q1 - q0))
    th = np.arccos(np.clip(d, -1.0, 1.0))
    return (np.sin((1 - s) * th) * q0 + np.sin(s * th) * q1) / np.sin(th)


class PoseHistory:
    """Bounded, time-ordered pose buffer (deque of ``maxlen``; out-of-order samples are dropped)."""

    def __init__(self, maxlen: int = 256, max_extrapolation: float = 0.05) -> None:
        self._buf: deque[PoseSample] = deque(maxlen=maxlen)
        self.max_extrapolation = max_extrapolation
        self.dropped_out_of_order = 0

    def add(self, s: PoseSample) -> bool:
        if self._buf and s.stamp <= self._buf[-1].stamp:
            self.dropped_out_of_order += 1
            return False
        self._buf.append(s)
        return True

    def __len__(self) -> int:
        return len(self._buf)

    def latest(self) -> PoseSample | None:
        return self._buf[-1] if self._buf else None

    def at(self, t: float) -> PoseSample | None:
        buf = self._buf
        if not buf or t < buf[0].stamp:
            return None
        last = buf[-1]
        if t >= last.stamp:
            dt = t - last.stamp
            if dt > self.max_extrapolation:
                return None
            return PoseSample(t, last.p + last.v * dt, last.q.copy(), last.v.copy())
        stamps = [s.stamp for s in buf]
        i = bisect.bisect_right(stamps, t)
        a, b = buf[i - 1], buf[i]
        s = (t - a.stamp) / (b.stamp - a.stamp)
        return PoseSample(t, a.p + s * (b.p - a.p), slerp(a.q, b.q, s), a.v + s * (b.v - a.v))
