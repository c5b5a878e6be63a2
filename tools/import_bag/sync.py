"""Odometry as a time-sorted track, looked up at depth stamps (linear position and velocity, slerp
attitude) only between two samples at most ``max_gap`` seconds apart: never extrapolated."""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from colpred_daemon.geometry import PoseSample
from colpred_daemon.runtime.pose_history import slerp

DEFAULT_MAX_GAP_S = 0.1


@dataclass
class PoseTrack:
    samples: list[PoseSample] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.samples = sorted(self.samples, key=lambda s: s.stamp)
        self._t = [s.stamp for s in self.samples]

    def __len__(self) -> int:
        return len(self.samples)

    def at(self, t: float, max_gap: float = DEFAULT_MAX_GAP_S) -> PoseSample | None:
        """Interpolated sample at ``t``, or None outside the track or across a gap > max_gap."""
        i = bisect.bisect_left(self._t, t)
        if i < len(self._t) and self._t[i] == t:
            return self.samples[i]
        if i == 0 or i == len(self._t):
            return None
        a, b = self.samples[i - 1], self.samples[i]
        if b.stamp - a.stamp > max_gap:
            return None
        s = (t - a.stamp) / (b.stamp - a.stamp)
        return PoseSample(t, a.p + s * (b.p - a.p), slerp(a.q, b.q, s), a.v + s * (b.v - a.v))


def finite_difference_velocity(samples: list[PoseSample]) -> list[PoseSample]:
    """World velocities from positions (central differences) where the bag has none."""
    if len(samples) < 2:
        return samples
    t = np.array([s.stamp for s in samples])
    p = np.array([s.p for s in samples])
    v = np.gradient(p, t, axis=0)
    return [PoseSample(s.stamp, s.p, s.q, vi) for s, vi in zip(samples, v)]
