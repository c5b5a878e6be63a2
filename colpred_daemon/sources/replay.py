"""Replay of a flight recording as depth and pose sources, at the recorded pace.

Both sources of one :class:`Replay` share a time anchor: recorded stamp ``s`` is emitted at clock
time ``t0 + (s - s0) / speed`` where ``t0`` is the clock time when the first source started and
``s0`` the recording's first stamp. Stamps handed to the daemon are re-based onto its clock, so
ages and latencies are measured exactly as in flight. Under a :class:`SimClock` run freely
(``--fast``) the same code replays as fast as the pipeline allows.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, AsyncIterator

from ..recording import reader as R
from ..recording import schemas as S
from ..geometry import PoseSample
from ..timebase import Clock
from .base import DepthFrame, Intrinsics


class Replay:
    def __init__(self, path: str | Path, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"replay speed must be > 0, got {speed}")
        self.path = Path(path)
        self.speed = speed
        with R.RecordingReader(self.path) as rec:  # validates: readable, closed, has depth
            self.counts = dict(rec.counts)
            self.s0 = rec.start
            self.duration = rec.end - rec.start
            self.metadata = rec.metadata
            self.truncation_note = rec.truncation_note  # None for a closed recording
        self._t0: float | None = None
        self.finished = {"depth": False, "pose": False}

    def _clock_time(self, clock: Clock, stamp: float) -> float:
        if self._t0 is None:
            self._t0 = clock.now()
        return self._t0 + (stamp - self.s0) / self.speed

    def depth_source(self) -> "ReplayDepthSource":
        return ReplayDepthSource(self)

    def pose_source(self) -> "ReplayPoseSource":
        return ReplayPoseSource(self)


class ReplayDepthSource:
    def __init__(self, replay: Replay) -> None:
        self.replay = replay

    def frames(self, clock: Clock) -> AsyncIterator[DepthFrame]:
        return self._gen(clock)

    async def _gen(self, clock: Clock) -> AsyncIterator[DepthFrame]:
        intr: Intrinsics | None = None
        with R.RecordingReader(self.replay.path) as rec:
            it = rec.messages([S.TOPIC_DEPTH])

            def next_frame() -> tuple[float, dict, Any] | None:
                # JSON + base64 decoding of a frame takes milliseconds: off the event loop.
                msg = next(it, None)
                if msg is None:
                    return None
                return msg.stamp, msg.data, R.decode_depth(msg.data)

            t_prev: float | None = None
            gap = 0.0
            while (item := await clock.run_blocking(next_frame, lane="background")) is not None:
                stamp, d, depth = item
                if "intrinsics" in d:
                    intr = Intrinsics.from_dict(d["intrinsics"])
                if intr is None:
                    raise R.RecordingError(f"{self.replay.path}: depth frame without intrinsics")
                t = self.replay._clock_time(clock, stamp)
                await clock.sleep_until(t)
                yield DepthFrame(depth, t, int(d.get("seq", 0)), intr)
                if t_prev is not None:
                    gap = t - t_prev
                t_prev = t
                # Decode the next frame a little later, not while this one is being filled and
                # encoded: a camera driver delivers frames without such a CPU burst, and the
                # dry-run should measure the pipeline, not the replay (40 % of the frame gap).
                if gap > 0:
                    await clock.sleep_until(t + 0.4 * gap)
        self.replay.finished["depth"] = True


class ReplayPoseSource:
    def __init__(self, replay: Replay) -> None:
        self.replay = replay

    def poses(self, clock: Clock) -> AsyncIterator[PoseSample]:
        return self._gen(clock)

    async def _gen(self, clock: Clock) -> AsyncIterator[PoseSample]:
        with R.RecordingReader(self.replay.path) as rec:
            it = rec.messages([S.TOPIC_POSE])

            def batch(n: int = 64) -> list[PoseSample]:
                # chunk decompression and JSON decoding happen here, off the event loop
                out = []
                for msg in it:
                    out.append(R.decode_pose(msg))
                    if len(out) >= n:
                        break
                return out

            while poses := await clock.run_blocking(batch, lane="background"):
                for s in poses:
                    t = self.replay._clock_time(clock, s.stamp)
                    await clock.sleep_until(t)
                    yield PoseSample(t, s.p, s.q, s.v)
        self.replay.finished["pose"] = True
