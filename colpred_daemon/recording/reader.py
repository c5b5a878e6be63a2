"""Reading flight recordings back: validation on open, decoded messages, depth frames and poses."""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from mcap.reader import make_reader

from ..runtime.pose_history import PoseSample
from . import schemas as S


class RecordingError(ValueError):
    """Unreadable, truncated or foreign recording (one-line message)."""


@dataclass(frozen=True)
class Message:
    topic: str
    stamp: float  # log time, seconds on the recording daemon's clock
    data: dict[str, Any]


class RecordingReader:
    """Opens and checks an MCAP flight recording: readable, closed (has a summary), has depth."""

    def __init__(self, path: str | Path, require_depth: bool = True) -> None:
        self.path = Path(path)
        try:
            self._f = open(self.path, "rb")
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot read recording ({e.strerror or e})") from None
        try:
            self._reader = make_reader(self._f)
            summary = self._reader.get_summary()
        except Exception as e:  # mcap raises several exception types for broken files
            self._f.close()
            raise RecordingError(f"{self.path}: not a valid MCAP recording ({e})") from None
        if summary is None or summary.statistics is None:
            self._f.close()
            raise RecordingError(f"{self.path}: truncated recording (no summary section)")
        self.counts: dict[str, int] = {}
        for cid, n in summary.statistics.channel_message_counts.items():
            ch = summary.channels.get(cid)
            if ch is not None:
                self.counts[ch.topic] = self.counts.get(ch.topic, 0) + n
        self.start = summary.statistics.message_start_time * 1e-9
        self.end = summary.statistics.message_end_time * 1e-9
        if require_depth and self.counts.get(S.TOPIC_DEPTH, 0) == 0:
            self._f.close()
            raise RecordingError(f"{self.path}: recording has no {S.TOPIC_DEPTH} messages")
        try:
            self.metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except Exception:
            self.metadata = {}

    def messages(self, topics: list[str] | None = None) -> Iterator[Message]:
        try:
            for _schema, channel, msg in self._reader.iter_messages(topics=topics):
                yield Message(channel.topic, msg.log_time * 1e-9, loads(msg.data))
        except (ValueError, KeyError, OSError) as e:
            raise RecordingError(f"{self.path}: corrupt recording ({e})") from None
        except Exception as e:  # decompression / record errors from mcap
            raise RecordingError(f"{self.path}: corrupt recording ({type(e).__name__}: {e})") \
                from None

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "RecordingReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def loads(data: bytes) -> dict[str, Any]:
    """JSON message -> dict. Large messages written by our recorder end with the base64 image;
    it is cut off unparsed (bytes) instead of being scanned by json.loads while holding the GIL."""
    if len(data) > 65536 and data.endswith(b'"}'):
        i = data.rfind(S.DATA_KEY)
        if i > 0:
            try:
                head = json.loads(data[:i] + b"}")
            except ValueError:
                head = None
            if isinstance(head, dict):
                head["data"] = data[i + len(S.DATA_KEY):-2]
                return head
    return json.loads(data)


def chunked_b64decode(b64: bytes | str, chunk: int = 4 * 8192) -> bytes:
    if isinstance(b64, str):
        b64 = b64.encode("ascii")
    return b"".join(base64.b64decode(b64[i:i + chunk]) for i in range(0, len(b64), chunk))


def decode_depth(data: dict[str, Any]) -> np.ndarray:
    """RawImage 16UC1 (mm) -> float32 metres (0 = no data)."""
    if data.get("encoding") != "16UC1":
        raise RecordingError(f"depth encoding {data.get('encoding')!r} is not 16UC1")
    try:
        raw = chunked_b64decode(data["data"])
    except (ValueError, TypeError, KeyError) as e:
        raise RecordingError(f"depth image data is not base64 ({e})") from None
    h, w = int(data["height"]), int(data["width"])
    if len(raw) != 2 * h * w:
        raise RecordingError(f"depth image has {len(raw)} bytes, expected {2 * h * w}")
    return np.frombuffer(raw, dtype="<u2").reshape(h, w).astype(np.float32) * S.DEPTH_UNIT_M


def decode_pose(msg: Message) -> PoseSample:
    d = msg.data
    pp, oo = d["pose"]["position"], d["pose"]["orientation"]
    return PoseSample(msg.stamp, np.array([pp["x"], pp["y"], pp["z"]], float),
                      np.array([oo["w"], oo["x"], oo["y"], oo["z"]], float),
                      np.array(d.get("velocity", [0.0, 0.0, 0.0]), float))
