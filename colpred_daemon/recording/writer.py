"""The flight recorder: an MCAP file written by a background thread.

The daemon's tasks hand plain values to :class:`Recorder` methods, which only enqueue them; JSON
and base64 encoding, compression and disk I/O happen on the recorder thread. The queue is bounded:
if the disk cannot keep up, messages are dropped and counted (``dropped``), never the control loop
delayed.
"""
from __future__ import annotations

import base64
import json
import queue
import threading
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from . import schemas as S


class Recorder:
    def __init__(self, path: str | Path, metadata: dict[str, dict[str, str]] | None = None,
                 max_queue: int = 512) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        self._writer.start(profile="", library="colpred-daemon")
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for topic, sname in S.TOPIC_SCHEMA.items():
            if sname not in schema_ids:
                schema_ids[sname] = self._writer.register_schema(
                    sname, "jsonschema", S.schema_bytes(sname))
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_ids[sname])
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        self._q: queue.Queue[tuple[str, float, Any] | None] = queue.Queue(maxsize=max_queue)
        self.dropped = 0
        self.written = 0
        self._seq: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="colpred-recorder", daemon=True)
        self._thread.start()
        self._closed = False

    # -- producer side (event loop); all non-blocking ----------------------------------------
    def _put(self, topic: str, stamp: float, payload: Any) -> None:
        if self._closed:
            return
        try:
            self._q.put_nowait((topic, stamp, payload))
        except queue.Full:
            self.dropped += 1

    def depth(self, depth_m: np.ndarray, stamp: float, seq: int, intrinsics: Any) -> None:
        # The array is handed over as is (frames are never mutated); mm conversion on the thread.
        self._put(S.TOPIC_DEPTH, stamp, ("depth", depth_m, seq, intrinsics))

    def pose(self, stamp: float, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> None:
        self._put(S.TOPIC_POSE, stamp, {
            "timestamp": S.time_msg(stamp), "frame_id": "world_enu",
            "pose": {"position": dict(zip("xyz", map(float, p))),
                     "orientation": {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]),
                                     "z": float(q[3])}},
            "velocity": [float(x) for x in v]})

    def latent(self, stamp: float, frame_seq: int, z: np.ndarray, fill_ms: float,
               encode_ms: float) -> None:
        self._put(S.TOPIC_LATENT, stamp, {
            "timestamp": S.time_msg(stamp), "frame_seq": int(frame_seq),
            "z": [float(x) for x in np.asarray(z).ravel()], "fill_ms": fill_ms,
            "encode_ms": encode_ms})

    def setpoint(self, stamp: float, forward: float, right: float, down: float, yaw_rate: float,
                 motion: bool, reason: str) -> None:
        self._put(S.TOPIC_SETPOINT, stamp, {
            "timestamp": S.time_msg(stamp), "forward": forward, "right": right, "down": down,
            "yaw_rate": yaw_rate, "motion": motion, "reason": reason})

    def status(self, stamp: float, **fields: Any) -> None:
        self._put(S.TOPIC_STATUS, stamp, {"timestamp": S.time_msg(stamp), **fields})

    def event(self, stamp: float, kind: str, detail: str = "") -> None:
        self._put(S.TOPIC_EVENT, stamp, {"timestamp": S.time_msg(stamp), "kind": kind,
                                         "detail": detail})

    # -- writer thread --------------------------------------------------------------------------
    def _encode(self, topic: str, stamp: float, payload: Any) -> bytes:
        if isinstance(payload, tuple) and payload and payload[0] == "depth":
            _, depth_m, seq, intr = payload
            mm = to_mm(depth_m)
            h, w = mm.shape
            head = json.dumps({
                "timestamp": S.time_msg(stamp), "frame_id": "camera_optical", "width": w,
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
        while True:
            item = self._q.get()
            if item is None:
                return
            topic, stamp, payload = item
            if topic == S.TOPIC_DEPTH and payload[3] != last_intr:
                last_intr = payload[3]
                self._write(S.TOPIC_CAMERA_INFO, stamp, json.dumps(_calibration(stamp, last_intr,
                            payload[1].shape)).encode())
            self._write(topic, stamp, self._encode(topic, stamp, payload))

    def _write(self, topic: str, stamp: float, data: bytes) -> None:
        seq = self._seq.get(topic, 0) + 1
        self._seq[topic] = seq
        t_ns = max(0, int(round(stamp * 1e9)))
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data,
                                 publish_time=t_ns, sequence=seq)
        self.written += 1

    def close(self) -> None:
        """Flush everything queued, write the summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join()
        self._writer.finish()
        self._file.close()


def chunked_b64encode(raw: bytes, chunk: int = 3 * 8192) -> bytes:
    """base64 of ``raw`` in GIL-friendly pieces (chunk is a multiple of 3: no padding inside)."""
    return b"".join(base64.b64encode(raw[i:i + chunk]) for i in range(0, len(raw), chunk))


def to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> 16UC1 millimetres (NaN/inf/negative -> 0 = no data)."""
    d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d / S.DEPTH_UNIT_M), 0, 65535).astype("<u2")


def _calibration(stamp: float, intr: Any, shape: tuple[int, int]) -> dict:
    k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    return {"timestamp": S.time_msg(stamp), "frame_id": "camera_optical", "width": shape[1],
            "height": shape[0], "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": k,
            "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            "P": [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]}
