"""The flight recorder: an MCAP file written off the control loop.

The daemon's tasks hand plain values to a recorder's methods, which only enqueue them; encoding,
compression and disk I/O happen elsewhere: on a thread here (:class:`Recorder`), or in a child
process (``recording/process.py``: :class:`~colpred_daemon.recording.process.RecorderProcess`,
the daemon's choice on wall time, so that none of it competes for the GIL). Both write through
:class:`McapSink`. Depth frames are written as ROS 2 ``sensor_msgs/msg/Image`` in CDR
(``recording/cdr_image.py``: the raw 16UC1 bytes behind a small header); ``depth_format="json"``
writes the earlier ``foxglove.RawImage`` JSON with a base64 image, which every reader still
reads. The queue is bounded: if the disk cannot keep up, messages are dropped and counted
(``dropped``), never the control loop delayed.

Crash safety: every ``flush_interval_s`` (1 s) the writer closes the chunk in progress, writes it
and ``fsync``s the file, so ``kill -9`` or a power cut loses at most about the last second;
:class:`~colpred_daemon.recording.reader.RecordingReader` reads such an unfinished file up to its
last complete chunk. A recording that never received data (a failed start) is removed on close
instead of being left as an empty file.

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

from . import cdr_image
from . import schemas as S


DEPTH_FORMATS = ("cdr", "json")


def default_epoch_offset_ns() -> int:
    """Unix epoch ns minus ``time.monotonic`` ns (the daemon's WallClock), taken now."""
    return time.time_ns() - time.monotonic_ns()


class McapSink:
    """The MCAP file itself: header, schemas, channels and metadata on open (synced to disk),
    then messages encoded and added one by one, ``sync`` to close the chunk in progress and
    ``fsync``, ``finish`` for the summary. Single-threaded: whoever owns it calls it."""

    def __init__(self, path: str | Path, metadata: dict[str, dict[str, Any]] | None = None,
                 epoch_offset_ns: int | None = None, stamp_clock: str = "monotonic",
                 depth_format: str = "cdr") -> None:
        if depth_format not in DEPTH_FORMATS:
            raise ValueError(f"depth_format must be 'cdr' or 'json', got {depth_format!r}")
        self.depth_format = depth_format
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.epoch_offset_ns = (default_epoch_offset_ns() if epoch_offset_ns is None
                                else int(epoch_offset_ns))
        self.written = 0
        self.data_written = 0  # messages other than events: a run that got to fly
        self._seq: dict[str, int] = {}
        self._last_intr: Any = None
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, compression=CompressionType.ZSTD,
                                  chunk_size=4 << 20)
            self._writer.start(profile="", library="colpred-daemon")
            self._channels: dict[str, int] = {}
            schema_ids: dict[str, int] = {}
            for topic, sname in S.TOPIC_SCHEMA.items():
                if topic == S.TOPIC_DEPTH and depth_format == "cdr":
                    sid = self._writer.register_schema(cdr_image.SCHEMA_NAME,
                                                       cdr_image.SCHEMA_ENCODING,
                                                       cdr_image.MSGDEF)
                    self._channels[topic] = self._writer.register_channel(
                        topic, cdr_image.MESSAGE_ENCODING, sid)
                    continue
                if sname not in schema_ids:
                    schema_ids[sname] = self._writer.register_schema(
                        sname, "jsonschema", S.schema_bytes(sname))
                self._channels[topic] = self._writer.register_channel(topic, "json",
                                                                      schema_ids[sname])
            meta = {"clock": {"stamp_clock": stamp_clock,
                              "epoch_offset_ns": str(self.epoch_offset_ns)}, **(metadata or {})}
            for name, data in meta.items():
                self._writer.add_metadata(name, {k: metadata_value(v) for k, v in data.items()})
            self.sync()  # header, schemas and metadata on disk before the first message
        except BaseException:
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise

    def epoch_ns(self, stamp: float) -> int:
        """A stamp on the daemon's clock (s) -> Unix epoch nanoseconds."""
        return max(0, int(round(stamp * 1e9)) + self.epoch_offset_ns)

    def time_msg(self, stamp: float) -> dict[str, int]:
        ns = self.epoch_ns(stamp)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    def encode(self, topic: str, stamp: float, payload: Any
               ) -> list[tuple[str, float, bytes, int | None]]:
        """One queued item -> the messages to write: (topic, stamp, data, MCAP sequence or None
        to count). A depth frame with new intrinsics is preceded by a ``/camera/info``."""
        out: list[tuple[str, float, bytes, int | None]] = []
        if topic == S.TOPIC_DEPTH:
            _, depth_m, seq, intr = payload
            if intr != self._last_intr:
                self._last_intr = intr
                out.append((S.TOPIC_CAMERA_INFO, stamp, json.dumps(_calibration(
                    self.time_msg(stamp), intr, depth_m.shape)).encode(), None))
            # A depth frame's MCAP sequence is the camera's frame number (the CDR image has no
            # field for it); other topics count their messages.
            out.append((topic, stamp, self._encode_depth(stamp, depth_m, seq, intr), int(seq)))
        else:
            out.append((topic, stamp, json.dumps(payload).encode(), None))
        return out

    def _encode_depth(self, stamp: float, depth_m: np.ndarray, seq: int, intr: Any) -> bytes:
        mm = to_mm(depth_m)
        if self.depth_format == "cdr":
            ns = self.epoch_ns(stamp)
            return cdr_image.encode(mm, ns // 1_000_000_000, ns % 1_000_000_000)
        h, w = mm.shape
        head = json.dumps({
            "timestamp": self.time_msg(stamp), "frame_id": "camera_optical", "width": w,
            "height": h, "encoding": "16UC1", "step": 2 * w, "seq": int(seq),
            "intrinsics": intr.to_dict()}).encode()
        # The image goes last, base64 in short chunks spliced in by hand: one big
        # b64encode/json.dumps would hold the GIL for a millisecond and delay the control loop.
        return head[:-1] + S.DATA_KEY + chunked_b64encode(mm.tobytes()) + b'"}'

    def write(self, topic: str, stamp: float, data: bytes, sequence: int | None = None) -> None:
        seq = self._seq.get(topic, 0) + 1
        self._seq[topic] = seq
        if sequence is not None:
            seq = sequence & 0xFFFFFFFF  # MCAP sequence is uint32
        t_ns = self.epoch_ns(stamp)
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data,
                                 publish_time=t_ns, sequence=seq)
        self.written += 1
        if topic != S.TOPIC_EVENT:
            self.data_written += 1

    def sync(self) -> None:
        """Close the chunk in progress and put it on disk (survives kill -9 and power loss)."""
        self._writer.flush()
        os.fsync(self._file.fileno())

    def finish(self) -> bool:
        """Summary, fsync, close. A recording that never received data is deleted instead:
        returns True when it was (nothing is left that no one can use)."""
        if self.data_written == 0:
            self._file.close()
            self.path.unlink(missing_ok=True)
            return True
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        return False

    def abandon(self) -> None:
        """Close the file as it is (what is synced stays readable): a writer giving up."""
        try:
            self._file.close()
        except OSError:
            pass


class RecorderTopics:
    """What the daemon calls on a recorder, one method per topic: each builds its message and
    queues it with the recorder's own non-blocking ``_put``; shared by :class:`Recorder` (a
    writer thread) and ``process.RecorderProcess`` (a writer process)."""

    def _put(self, topic: str, stamp: float, payload: Any) -> None:
        raise NotImplementedError

    def _time_msg(self, stamp: float) -> dict[str, int]:
        raise NotImplementedError

    def depth(self, depth_m: np.ndarray, stamp: float, seq: int, intrinsics: Any) -> None:
        # The array is handed over as is (frames are never mutated); converted by the writer.
        self._put(S.TOPIC_DEPTH, stamp, ("depth", depth_m, seq, intrinsics))

    def pose(self, stamp: float, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> None:
        self._put(S.TOPIC_POSE, stamp, pose_msg(self._time_msg(stamp), p, q, v))

    def latent(self, stamp: float, frame_seq: int, z: np.ndarray, fill_ms: float,
               encode_ms: float) -> None:
        self._put(S.TOPIC_LATENT, stamp, latent_msg(self._time_msg(stamp), frame_seq, z, fill_ms,
                                                    encode_ms))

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


class Recorder(RecorderTopics):
    """A recording written by a thread of this process (see the module docstring)."""

    def __init__(self, path: str | Path, metadata: dict[str, dict[str, Any]] | None = None,
                 max_queue: int = 512, flush_interval_s: float = 1.0,
                 epoch_offset_ns: int | None = None, stamp_clock: str = "monotonic",
                 lossless: bool = False, depth_format: str = "cdr") -> None:
        """``epoch_offset_ns``: Unix epoch ns minus the stamps' clock in ns (default: that of
        ``time.monotonic``, the daemon's WallClock, taken now; a simulated clock passes its
        own). ``stamp_clock`` names the stamps' clock in the metadata. ``lossless``: a full
        queue makes the producer wait instead of dropping; only for runs on simulated time
        (a ``--fast`` dry-run), where waiting costs no control period. ``depth_format``: "cdr"
        (default) or "json" (the format before; kept so that old-format files can be written
        for tests and tools that want plain JSON)."""
        self._sink = McapSink(path, metadata, epoch_offset_ns, stamp_clock, depth_format)
        self.path = self._sink.path
        self.depth_format = depth_format
        self.flush_interval_s = flush_interval_s
        self.epoch_offset_ns = self._sink.epoch_offset_ns
        self._q: queue.Queue[tuple[str, float, Any] | None] = queue.Queue(maxsize=max_queue)
        self.lossless = lossless
        self.dropped = 0
        self.removed = False  # closed with no data: the file was deleted
        self._thread = threading.Thread(target=self._run, name="colpred-recorder", daemon=True)
        self._thread.start()
        self._closed = False

    @property
    def written(self) -> int:
        return self._sink.written

    @property
    def data_written(self) -> int:
        return self._sink.data_written

    def epoch_ns(self, stamp: float) -> int:
        """A stamp on the daemon's clock (s) -> Unix epoch nanoseconds."""
        return self._sink.epoch_ns(stamp)

    def _time_msg(self, stamp: float) -> dict[str, int]:
        return self._sink.time_msg(stamp)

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

    # -- writer thread --------------------------------------------------------------------------
    def _run(self) -> None:
        from ..runtime.clock import lower_thread_priority

        lower_thread_priority(10)  # the recorder must never compete with the control loop
        next_sync = time.monotonic() + self.flush_interval_s
        while True:
            try:
                item = self._q.get(timeout=max(0.0, next_sync - time.monotonic()))
            except queue.Empty:
                item = ()
            if item is None:
                return
            if item:
                for topic, stamp, data, seq in self._sink.encode(*item):
                    self._write(topic, stamp, data, seq)
            if time.monotonic() >= next_sync:
                self._sink.sync()
                next_sync = time.monotonic() + self.flush_interval_s

    def _write(self, topic: str, stamp: float, data: bytes, sequence: int | None = None) -> None:
        self._sink.write(topic, stamp, data, sequence)

    def close(self) -> None:
        """Flush everything queued, write the summary and close the file (idempotent). A
        recording that never received data (the run failed before its first frame or pose)
        is deleted: nothing is left that no one can use."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join()
        self.removed = self._sink.finish()


def pose_msg(timestamp: dict[str, int], p: np.ndarray, q: np.ndarray, v: np.ndarray) -> dict:
    return {"timestamp": timestamp, "frame_id": "world_enu",
            "pose": {"position": dict(zip("xyz", map(float, p))),
                     "orientation": {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]),
                                     "z": float(q[3])}},
            "velocity": [float(x) for x in v]}


def latent_msg(timestamp: dict[str, int], frame_seq: int, z: np.ndarray, fill_ms: float,
               encode_ms: float) -> dict:
    return {"timestamp": timestamp, "frame_seq": int(frame_seq),
            "z": [float(x) for x in np.asarray(z).ravel()], "fill_ms": fill_ms,
            "encode_ms": encode_ms}


def metadata_value(v: Any) -> str:
    """MCAP metadata values are strings: strings as they are, anything else as JSON."""
    return v if isinstance(v, str) else json.dumps(v, default=str)


def chunked_b64encode(raw: bytes, chunk: int = 3 * 8192) -> bytes:
    """base64 of ``raw`` in GIL-friendly pieces (chunk is a multiple of 3: no padding inside)."""
    return b"".join(base64.b64encode(raw[i:i + chunk]) for i in range(0, len(raw), chunk))


BEYOND_RANGE_MM = 65535  # +Inf (REP 117: no return within range) -> the farthest code, free


def to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> 16UC1 millimetres (NaN / -Inf / negative -> 0 = no data; +Inf, "no return
    within range", and anything beyond 65.5 m -> 65535, read back as 65.5 m: beyond any d_max).

    In place in one float32 buffer: the obvious chain (nan_to_num, divide, rint, clip, astype)
    allocated four temporaries per frame and cost 1.2 ms CPU per 480x270 frame in the pipeline
    against 0.4 ms alone."""
    d = np.asarray(depth_m, np.float32)
    buf = np.divide(d, np.float32(S.DEPTH_UNIT_M), dtype=np.float32)
    np.nan_to_num(buf, copy=False, nan=0.0, posinf=float(BEYOND_RANGE_MM), neginf=0.0)
    np.rint(buf, out=buf)
    np.clip(buf, 0, 65535, out=buf)
    return buf.astype("<u2")


def _calibration(timestamp: dict[str, int], intr: Any, shape: tuple[int, int]) -> dict:
    k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    return {"timestamp": timestamp, "frame_id": "camera_optical", "width": shape[1],
            "height": shape[0], "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": k,
            "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            "P": [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]}
