"""Depth frames as ROS 2 ``sensor_msgs/msg/Image`` in CDR: the raw 16UC1 bytes behind a small
header, no text encoding.

The JSON ``foxglove.RawImage`` of a 480x270 frame is base64 (4/3 of the bytes) built and parsed
with the GIL held: 0.4-0.5 ms per frame of encoding alone on the 2-core machine, in bursts that
the control loop waits behind (docs/benchmarks.md, "the recorder"). CDR is the ROS 2 wire
format: the header is a few fixed fields, the pixels follow as they are. The schema
(``ros2msg``, the message definition text) is in the file, so Foxglove shows the channel as a
depth image and any ROS 2 tool (rosbags, ros2 bag) decodes it.

The frame's sequence number travels in the MCAP message's own ``sequence`` field (a ROS 2
header has none) and its intrinsics in the ``/camera/info`` message the recorder writes before
the first frame and whenever they change (``RecordingReader`` joins them back).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

SCHEMA_NAME = "sensor_msgs/msg/Image"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
# The message definition with its dependencies, in the MCAP ros2msg layout (80 '=' separators).
_SEP = "=" * 80
MSGDEF = "\n".join([
    "std_msgs/Header header", "uint32 height", "uint32 width", "string encoding",
    "uint8 is_bigendian", "uint32 step", "uint8[] data",
    _SEP, "MSG: std_msgs/Header", "builtin_interfaces/Time stamp", "string frame_id",
    _SEP, "MSG: builtin_interfaces/Time", "int32 sec", "uint32 nanosec", ""]).encode()

_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little-endian


class CdrError(ValueError):
    """A CDR image message that cannot be decoded (one line)."""


@dataclass(frozen=True)
class Image:
    sec: int
    nanosec: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview  # the pixels, a view into the message (no copy)


def _string(s: str) -> bytes:
    """A CDR string (the caller aligns it to 4): length with the NUL, the bytes, the NUL."""
    b = s.encode()
    return struct.pack("<I", len(b) + 1) + b + b"\x00"


def _pad(offset: int, align: int) -> bytes:
    return b"\x00" * (-offset % align)


def encode(mm: np.ndarray, sec: int, nanosec: int, frame_id: str = "camera_optical",
           encoding: str = "16UC1") -> bytes:
    """``mm``: (H, W) little-endian uint16 -> one CDR ``sensor_msgs/msg/Image`` message."""
    if mm.dtype != np.dtype("<u2") or mm.ndim != 2:
        raise ValueError(f"expected a 2-D little-endian uint16 image, got {mm.dtype} {mm.shape}")
    h, w = mm.shape
    # Offsets (for alignment) count from the end of the encapsulation header.
    body = struct.pack("<iI", sec, nanosec) + _string(frame_id)
    body += _pad(len(body), 4) + struct.pack("<II", h, w)
    body += _string(encoding)
    body += struct.pack("<B", 0)  # is_bigendian
    body += _pad(len(body), 4) + struct.pack("<II", 2 * w, 2 * h * w)  # step, data length
    return b"".join((_CDR_LE, body, np.ascontiguousarray(mm).data))


def decode(msg: bytes | memoryview) -> Image:
    """One CDR ``sensor_msgs/msg/Image`` message -> :class:`Image` (the pixels not copied)."""
    buf = memoryview(msg)
    if len(buf) < 4 or bytes(buf[:2]) != b"\x00\x01":
        raise CdrError("depth message is not little-endian CDR")
    pos = 4

    def take(fmt: str) -> tuple:
        nonlocal pos
        size = struct.calcsize(fmt)
        pos += -(pos - 4) % size  # CDR aligns each primitive to its size, from the body's start
        if pos + size > len(buf):
            raise CdrError("depth message ends inside its header")
        v = struct.unpack_from(fmt, buf, pos)
        pos += size
        return v

    def string() -> str:
        nonlocal pos
        (n,) = take("<I")
        if n == 0 or pos + n > len(buf):
            raise CdrError("depth message has a broken string field")
        s = bytes(buf[pos:pos + n - 1]).decode("utf-8", "replace")
        pos += n
        return s

    (sec,) = take("<i")
    (nanosec,) = take("<I")
    frame_id = string()
    (height,) = take("<I")
    (width,) = take("<I")
    encoding = string()
    (is_bigendian,) = take("<B")
    (step,) = take("<I")
    (n,) = take("<I")
    if pos + n != len(buf):
        raise CdrError(f"depth message has {len(buf) - pos} data bytes, its header says {n}")
    return Image(sec, nanosec, frame_id, height, width, encoding, is_bigendian, step,
                 buf[pos:pos + n])
