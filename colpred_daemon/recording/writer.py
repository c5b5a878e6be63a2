"""The flight recorder: an MCAP file written by a background thread.

The daemon's tasks hand plain values to :class:`Recorder` methods, which only enqueue them; JSON
and base64 encoding, compression and disk I/O happen on the recorder thread. The queue is bounded:
if the disk cannot keep up, messages are dropped and counted (``dropped``), never the control loop
delayed.

Crash safety: every ``flush_interval_s`` (1 s) the recorder thread closes the chunk in progress,
writes it and ``fsync``s the file, so ``kill -9`` or a power cut loses at most about the last
second; :class:`~colpred_daemon.recording.reader.RecordingReader` reads such an unfinished file
up to its last complete chunk. A recording that never received data (a failed start) is removed
on close instead of being left as an empty file.

Time: MCAP log/publish times and the messages' ``timestamp`` fields are Unix epoch nanoseconds
(Foxglove shows the flight's date); the daemon's own stamps are monotonic seconds, and the offset
between the two is in the ``clock`` metadata (``epoch_offset_ns``), which the reader subtracts
again so that replay and analysis see the stamps the pipeline used.
"""
from __future__ import annotations

import base64
import json
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from . import schemas as S


class Recorder:
    def __init__(self, path: str | Path, metadata: dict[str, dict[str, Any]] | None = None,
                 max_queue: int = 512, flush_interval_s: float = 1.0,
                 epoch_offset_ns: int | None = None, stamp_clock: str = "monotonic",
                 lossless: bool = False) -> None:
        """``epoch_offset_ns``: Unix epoch ns minus the stamps' clock in ns (default: that of
        ``time.monotonic``, the daemon's WallClock, taken now; a simulated clock passes its
        own). ``stamp_clock`` names the stamps' clock in the metadata. ``lossless``: a full
        queue makes the producer wait instead of dropping; only for runs on simulated time
        (a ``--fast`` dry-run), where waiting costs no control period."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_interval_s = flush_interval_s
        self.epoch_offset_ns = (time.time_ns() - time.monotonic_ns() if epoch_offset_ns is None
                                else int(epoch_offset_ns))
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, compression=CompressionType.ZSTD,
                                  chunk_size=4 << 20)
            self._writer.start(profile="", library="colpred-daemon")
            self._channels: dict[str, int] = {}
            schema_ids: dict[str, int] = {}
            for topic, sname in S.TOPIC_SCHEMA.items():
                if sname not in schema_ids:
                    schema_ids[sname] = self._writer.register_schema(
                        sname, "jsonschema", S.schema_bytes(sname))
                self._channels[topic] = self._writer.register_channel(topic, "json",
                                                                      schema_ids[sname])
            meta = {"clock": {"stamp_clock": stamp_clock,
                              "epoch_offset_ns": str(self.epoch_offset_ns)}, **(metadata or {})}
            for name, data in meta.items():
                self._writer.add_metadata(name, {k: metadata_value(v) for k, v in data.items()})
            self._sync()  # header, schemas and metadata on disk before the first message
        except BaseException:
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise
        self._q: queue.Queue[tuple[str, float, Any] | None] = queue.Queue(maxsize=max_queue)
        self.lossless = lossless
        self.dropped = 0
        self.written = 0
        self.data_written = 0  # messages other than events: a run that got to fly
        self.removed = False  # closed with no data: the file was deleted
        self._seq: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="colpred-recorder", daemon=True)
        self._thread.start()
        self._closed = False

    def epoch_ns(self, stamp: float) -> int:
        """A stamp on the daemon's clock (s) -> Unix epoch nanoseconds."""
        return max(0, int(round(stamp * 1e9)) + self.epoch_offset_ns)

    def _time_msg(self, stamp: float) -> dict[str, int]:
        ns = self.epoch_ns(stamp)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    # -- producer side (event loop); all non-blocking ----------------------------------------
    def _put(self, topic: str, stamp: float, payload: Any) -> None:
        if self._closed:
            return
        try:
            if self.lossless:
                self._q.put((topic, stamp, payload))
            else:
                self._q.put_nowait((topic, stamp, payload))
        except queue.Full:
            self.dropped += 1

    def depth(self, depth_m: np.ndarray, stamp: float, seq: int, intrinsics: Any) -> None:
        # The array is handed over as is (frames are never mutated); mm conversion on the thread.
        self._put(S.TOPIC_DEPTH, stamp, ("depth", depth_m, seq, intrinsics))

    def pose(self, stamp: float, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> None:
        self._put(S.TOPIC_POSE, stamp, {
            "timestamp": self._time_msg(stamp), "frame_id": "world_enu",
            "pose": {"position": dict(zip("xyz", map(float, p))),
                     "orientation": {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]),
                                     "z": float(q[3])}},
            "velocity": [float(x) for x in v]})

    def latent(self, stamp: float, frame_seq: int, z: np.ndarray, fill_ms: float,
               encode_ms: float) -> None:
        self._put(S.TOPIC_LATENT, stamp, {
            "timestamp": self._time_msg(stamp), "frame_seq": int(frame_seq),
            "z": [float(x) for x in np.asarray(z).ravel()], "fill_ms": fill_ms,
            "encode_ms": encode_ms})

    def setpoint(self, stamp: float, forward: float, right: float, down: float, yaw_rate: float,
                 motion: bool, reason: str) -> None:
        self._put(S.TOPIC_SETPOINT, stamp, {
            "timestamp": self._time_msg(stamp), "forward": forward, "right": right, "down": down,
            "yaw_rate": yaw_rate, "motion": motion, "reason": reason})

    def status(self, stamp: float, **fields: Any) -> None:
        self._put(S.TOPIC_STATUS, stamp, {"timestamp": self._time_msg(stamp), **fields})

    def event(self, stamp: float, kind: str, detail: str = "") -> None:
        self._put(S.TOPIC_EVENT, stamp, {"timestamp": self._time_msg(stamp), "kind": kind,
                                         "detail": detail})

    # -- writer thread --------------------------------------------------------------------------
    def _encode(self, topic: str, stamp: float, payload: Any) -> bytes:
        if isinstance(payload, tuple) and payload and payload[0] == "depth":
            _, depth_m, seq, intr = payload
            mm = to_mm(depth_m)
            h, w = mm.shape
            head = json.dumps({
                "timestamp": self._time_msg(stamp), "frame_id": "camera_optical", "width": w,
                "height": h, "encoding": "16UC1", "step": 2 * w, "seq": int(seq),
                "intrinsics": intr.to_dict()}).encode()
            # The image goes last, base64 in short chunks spliced in by hand: one big
            # b64encode/json.dumps would hold the GIL for a millisecond and delay the control loop.
            return head[:-1] + S.DATA_KEY + chunked_b64encode(mm.tobytes()) + b'"}'
        return json.dumps(payload).encode()

    def _run(self) -> None:
        from ..runtime.clock import lower_thread_priority

        lower_thread_priority(10)  # the recorder must never compete with the control loop
        last_intr = None
        next_sync = time.monotonic() + self.flush_interval_s
        while True:
            try:
                item = self._q.get(timeout=max(0.0, next_sync - time.monotonic()))
            except queue.Empty:
                item = ()
            if item is None:
                return
            if item:
                topic, stamp, payload = item
                if topic == S.TOPIC_DEPTH and payload[3] != last_intr:
                    last_intr = payload[3]
                    self._write(S.TOPIC_CAMERA_INFO, stamp, json.dumps(_calibration(
                        self._time_msg(stamp), last_intr, payload[1].shape)).encode())
                self._write(topic, stamp, self._encode(topic, stamp, payload))
            if time.monotonic() >= next_sync:
                self._sync()
                next_sync = time.monotonic() + self.flush_interval_s

    def _sync(self) -> None:
        """Close the chunk in progress and put it on disk (survives kill -9 and power loss)."""
        self._writer.flush()
        os.fsync(self._file.fileno())

    def _write(self, topic: str, stamp: float, data: bytes) -> None:
        seq = self._seq.get(topic, 0) + 1
        self._seq[topic] = seq
        t_ns = self.epoch_ns(stamp)
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data,
                                 publish_time=t_ns, sequence=seq)
        self.written += 1
        if topic != S.TOPIC_EVENT:
            self.data_written += 1

    def close(self) -> None:
        """Flush everything queued, write the summary and close the file (idempotent). A
        recording that never received data (the run failed before its first frame or pose)
        is deleted: nothing is left that no one can use."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join()
        if self.data_written == 0:
            self._file.close()
            self.path.unlink(missing_ok=True)
            self.removed = True
            return
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()


def metadata_value(v: Any) -> str:
    """MCAP metadata values are strings: strings as they are, anything else as JSON."""
    return v if isinstance(v, str) else json.dumps(v, default=str)


def chunked_b64encode(raw: bytes, chunk: int = 3 * 8192) -> bytes:
    """base64 of ``raw`` in GIL-friendly pieces (chunk is a multiple of 3: no padding inside)."""
    return b"".join(base64.b64encode(raw[i:i + chunk]) for i in range(0, len(raw), chunk))


def to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> 16UC1 millimetres (NaN/inf/negative -> 0 = no data)."""
    d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d / S.DEPTH_UNIT_M), 0, 65535).astype("<u2")


def _calibration(timestamp: dict[str, int], intr: Any, shape: tuple[int, int]) -> dict:
    k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    return {"timestamp": timestamp, "frame_id": "camera_optical", "width": shape[1],
            "height": shape[0], "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": k,
            "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            "P": [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]}
