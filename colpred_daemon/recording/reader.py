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
from . import cdr_image
from . import schemas as S


class RecordingError(ValueError):
    """Unreadable, truncated or foreign recording (one-line message)."""


@dataclass(frozen=True)
class Message:
    topic: str
    stamp: float  # seconds on the recording daemon's clock (log time less the epoch offset)
    data: dict[str, Any]
    log_time_ns: int = 0  # MCAP log time as written (Unix epoch ns since the epoch change)


class RecordingReader:
    """Opens and checks an MCAP flight recording: readable, has depth.

    Depth frames read back as the same dict whichever format wrote them: JSON
    ``foxglove.RawImage`` (base64 image and intrinsics inline, every recording before the CDR
    format, e.g. ``samples/flight_sample.mcap``) or CDR ``sensor_msgs/msg/Image`` (raw bytes,
    ``data_encoding: "raw"``; ``seq`` from the MCAP sequence, ``intrinsics`` from the latest
    ``/camera/info``, which is read along for that even when not asked for).

    A closed recording is read through its summary. An unfinished one (the daemon was killed,
    the power cut) has none: it is read up to its last complete chunk, ``truncated_at`` is the
    last stamp recovered and ``truncation_note`` says so ("truncated at t = ..."), for the caller
    to report. Recordings written
    before log times became epoch nanoseconds (no ``clock`` metadata) read as before.
    """

    def __init__(self, path: str | Path, require_depth: bool = True) -> None:
        self.path = Path(path)
        self.truncated_at: float | None = None  # set for an unfinished recording
        try:
            self._f = open(self.path, "rb")
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot read recording ({e.strerror or e})") from None
        try:
            self._open()
        except BaseException:
            self._f.close()
            raise
        if require_depth and self.counts.get(S.TOPIC_DEPTH, 0) == 0:
            self._f.close()
            raise RecordingError(f"{self.path}: recording has no {S.TOPIC_DEPTH} messages")

    def _open(self) -> None:
        summary = None
        try:
            self._reader = make_reader(self._f)
            self._reader.get_header()
        except Exception as e:  # mcap raises several exception types for broken files
            raise RecordingError(f"{self.path}: not a valid MCAP recording ({e})") from None
        try:
            summary = self._reader.get_summary()
        except Exception:  # no footer: unfinished, recovered below
            summary = None
        if summary is None or summary.statistics is None:
            self._recover()
            return
        self.metadata = self._read_metadata()
        self.epoch_offset_ns = _epoch_offset(self.metadata, self.path)
        self.counts: dict[str, int] = {}
        for cid, n in summary.statistics.channel_message_counts.items():
            ch = summary.channels.get(cid)
            if ch is not None:
                self.counts[ch.topic] = self.counts.get(ch.topic, 0) + n
        self.start = (summary.statistics.message_start_time - self.epoch_offset_ns) * 1e-9
        self.end = (summary.statistics.message_end_time - self.epoch_offset_ns) * 1e-9

    def _read_metadata(self) -> dict[str, dict[str, str]]:
        try:
            return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except Exception:
            return {}

    def _scan(self) -> Iterator[Any]:
        """Records of the file in order up to the first incomplete one (chunks broken up)."""
        from mcap.stream_reader import StreamReader

        self._f.seek(0)
        records = StreamReader(self._f, record_size_limit=1 << 30).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                return
            except Exception:  # EndOfFile, a torn record or chunk: the rest is lost
                return
            yield rec

    def _recover(self) -> None:
        """Index an unfinished file by reading it through: metadata, counts, time span."""
        from mcap.records import Channel, Message as McapMessage, Metadata

        self.metadata = {}
        channels: dict[int, str] = {}
        encodings: dict[int, str] = {}
        self.counts = {}
        first = last = None
        for rec in self._scan():
            if isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
                encodings[rec.id] = rec.message_encoding
            elif isinstance(rec, McapMessage):
                topic = channels.get(rec.channel_id)
                if topic is None:
                    continue
                self.counts[topic] = self.counts.get(topic, 0) + 1
                first = rec.log_time if first is None else min(first, rec.log_time)
                last = rec.log_time if last is None else max(last, rec.log_time)
        self._channels = channels
        self._encodings = encodings
        self.epoch_offset_ns = _epoch_offset(self.metadata, self.path)
        if first is None or last is None:
            raise RecordingError(f"{self.path}: unfinished recording with no complete data "
                                 "(nothing to recover)")
        self.start = (first - self.epoch_offset_ns) * 1e-9
        self.end = self.truncated_at = (last - self.epoch_offset_ns) * 1e-9

    @property
    def truncation_note(self) -> str | None:
        """One line for summaries, or None for a closed recording."""
        if self.truncated_at is None:
            return None
        return (f"{self.path}: unfinished recording, truncated at t = {self.truncated_at:.3f} s "
                f"({self.truncated_at - self.start:.3f} s after its start)")

    def messages(self, topics: list[str] | None = None) -> Iterator[Message]:
        wanted = None if topics is None else set(topics)
        # CDR depth frames carry no intrinsics: the /camera/info before them does.
        read = wanted if wanted is None or S.TOPIC_DEPTH not in wanted else \
            wanted | {S.TOPIC_CAMERA_INFO}
        joiner = _Intrinsics()
        try:
            for topic, encoding, log_time, sequence, data in self._raw(read):
                if topic == S.TOPIC_DEPTH and encoding == cdr_image.MESSAGE_ENCODING:
                    d = cdr_depth(data, sequence, joiner.current)
                else:
                    d = loads(data)
                    if topic == S.TOPIC_CAMERA_INFO:
                        joiner.update(d)
                        if wanted is not None and topic not in wanted:
                            continue
                yield Message(topic, (log_time - self.epoch_offset_ns) * 1e-9, d, log_time)
        except (ValueError, KeyError, OSError) as e:
            raise RecordingError(f"{self.path}: corrupt recording ({e})") from None
        except Exception as e:  # decompression / record errors from mcap
            raise RecordingError(f"{self.path}: corrupt recording ({type(e).__name__}: {e})") \
                from None

    def _raw(self, topics: set[str] | None) -> Iterator[tuple[str, str, int, int, bytes]]:
        """(topic, message encoding, log time, sequence, data) in log-time order (ties in file
        order: a /camera/info precedes the frame written after it at the same time)."""
        if self.truncated_at is not None:
            from mcap.records import Message as McapMessage

            for rec in self._scan():
                if isinstance(rec, McapMessage):
                    topic = self._channels.get(rec.channel_id)
                    if topic is not None and (topics is None or topic in topics):
                        yield (topic, self._encodings.get(rec.channel_id, "json"), rec.log_time,
                               rec.sequence, rec.data)
            return
        for _schema, channel, msg in self._reader.iter_messages(
                topics=None if topics is None else sorted(topics)):
            yield channel.topic, channel.message_encoding, msg.log_time, msg.sequence, msg.data

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "RecordingReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _epoch_offset(metadata: dict[str, dict[str, str]], path: Path) -> int:
    """Unix epoch ns minus the daemon's clock ns; 0 for recordings written before it existed."""
    try:
        return int(metadata.get("clock", {}).get("epoch_offset_ns", 0))
    except (TypeError, ValueError):
        raise RecordingError(f"{path}: clock metadata: epoch_offset_ns is not an integer") \
            from None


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


class _Intrinsics:
    """The latest ``/camera/info`` (foxglove.CameraCalibration) as an intrinsics dict."""

    def __init__(self) -> None:
        self.current: dict[str, float] | None = None

    def update(self, info: dict[str, Any]) -> None:
        try:
            k = [float(x) for x in info["K"]]
            self.current = {"width": int(info["width"]), "height": int(info["height"]),
                            "fx": k[0], "fy": k[4], "cx": k[2], "cy": k[5]}
        except (KeyError, TypeError, ValueError, IndexError):
            raise RecordingError("camera info without a valid K, width and height") from None


def cdr_depth(data: bytes, sequence: int, intrinsics: dict[str, float] | None) -> dict[str, Any]:
    """A CDR depth message -> the dict a JSON depth message reads as (``data`` the raw pixels,
    ``data_encoding: "raw"``); no ``intrinsics`` key if no camera info came before it."""
    try:
        im = cdr_image.decode(data)
    except cdr_image.CdrError as e:
        raise RecordingError(str(e)) from None
    d: dict[str, Any] = {
        "timestamp": {"sec": im.sec, "nsec": im.nanosec}, "frame_id": im.frame_id,
        "width": im.width, "height": im.height, "encoding": im.encoding, "step": im.step,
        "is_bigendian": im.is_bigendian, "seq": int(sequence), "data": im.data,
        "data_encoding": "raw"}
    if intrinsics is not None:
        d["intrinsics"] = dict(intrinsics)
    return d


def chunked_b64decode(b64: bytes | str, chunk: int = 4 * 8192) -> bytes:
    if isinstance(b64, str):
        b64 = b64.encode("ascii")
    return b"".join(base64.b64decode(b64[i:i + chunk]) for i in range(0, len(b64), chunk))


def decode_depth(data: dict[str, Any]) -> np.ndarray:
    """A depth message (JSON RawImage or CDR Image, 16UC1 mm) -> float32 metres (0 = no data)."""
    if data.get("encoding") != "16UC1":
        raise RecordingError(f"depth encoding {data.get('encoding')!r} is not 16UC1")
    if data.get("data_encoding") == "raw":  # CDR: the pixels as they are
        if data.get("is_bigendian", 0):
            raise RecordingError("depth image is big-endian (not supported)")
        raw = data["data"]
    else:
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
