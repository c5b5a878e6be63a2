"""Reading ROS 1 / ROS 2 bags with rosbags (pure Python): topics, depth frames, camera info,
odometry and static transforms, as the project's types (metres, ENU/FLU poses, Intrinsics).

rosbags names every message type the ROS 2 way (``sensor_msgs/msg/Image``) for both bag versions;
ROS 1 and ROS 2 differ only in a few field names (CameraInfo ``K`` vs ``k``), handled here.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from colpred_daemon.geometry import Pose, quat_normalize
from colpred_daemon.geometry import PoseSample
from colpred_daemon.sources.base import Intrinsics

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
TF = "tf2_msgs/msg/TFMessage"
ODOMETRY_TYPES = (ODOMETRY, POSE_STAMPED)
# Depth encodings: metres per count (None: float metres).
DEPTH_ENCODINGS = {"16UC1": 0.001, "mono16": 0.001, "32FC1": None}


class BagError(ValueError):
    """Unusable bag or topic choice (one-line message, exit code 2)."""


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str
    count: int


def header_stamp(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


class Bag:
    """An open bag (context manager). ``path``: a ROS 1 ``.bag``, a ROS 2 ``.db3`` / ``.mcap``
    storage file, or a ROS 2 bag directory (with metadata.yaml)."""

    def __init__(self, path: str | Path) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag")
        is1 = self.path.suffix == ".bag"
        if not is1 and not self.path.is_dir() and self.path.suffix not in (".db3", ".mcap"):
            raise BagError(f"{self.path}: not a bag (expected .bag, .db3, .mcap or a ROS 2 bag "
                           "directory)")
        store = get_typestore(Stores.ROS1_NOETIC if is1 else Stores.ROS2_HUMBLE)
        self.ros_version = 1 if is1 else 2
        self._stack = contextlib.ExitStack()
        try:
            self._reader = self._stack.enter_context(
                AnyReader([self.path], default_typestore=store))
        except Exception as e:  # rosbags raises its own and OS/sqlite/mcap errors for bad files
            self._stack.close()
            raise BagError(f"{self.path}: truncated or unreadable bag ({_why(e)})") from None
        self.topics = {name: Topic(name, info.msgtype or "", info.msgcount)
                       for name, info in self._reader.topics.items()}
        self.start_s = self._reader.start_time * 1e-9 if self.topics else 0.0

    def __enter__(self) -> "Bag":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()

    def of_type(self, *msgtypes: str) -> list[Topic]:
        return sorted((t for t in self.topics.values() if t.msgtype in msgtypes),
                      key=lambda t: t.name)

    def messages(self, topics: list[str]) -> Iterator[tuple[str, float, Any]]:
        """(topic, bag time s, message) in bag-time order; a damaged bag is a BagError."""
        conns = [c for c in self._reader.connections if c.topic in topics]
        if not conns:
            return
        try:
            for conn, t_ns, raw in self._reader.messages(connections=conns):
                yield conn.topic, t_ns * 1e-9, self._reader.deserialize(raw, conn.msgtype)
        except BagError:
            raise
        except Exception as e:
            raise BagError(f"{self.path}: truncated or corrupt bag ({_why(e)})") from None

    def first(self, topic: str) -> Any | None:
        for _, _, msg in self.messages([topic]):
            return msg
        return None


def _why(e: Exception) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def image_encoding(msg: Any) -> str:
    return str(msg.encoding)


def depth_metres(msg: Any, scale: float | None = None) -> tuple[float, np.ndarray]:
    """(header stamp s, float32 (H, W) metres, 0 = no data, +Inf = no return within range) of a
    depth ``sensor_msgs/Image``."""
    enc = image_encoding(msg)
    if enc not in DEPTH_ENCODINGS:
        raise BagError(f"depth encoding {enc!r} is not supported (16UC1 mm or 32FC1 m)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = 4 if enc == "32FC1" else 2
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * itemsize or data.size < h * step:
        raise BagError(f"depth image {w}x{h} step {step} has {data.size} bytes")
    dt = np.dtype(np.float32 if enc == "32FC1" else np.uint16).newbyteorder(
        ">" if msg.is_bigendian else "<")
    img = data[: h * step].reshape(h, step)[:, : w * itemsize].copy().view(dt).reshape(h, w)
    unit = DEPTH_ENCODINGS[enc] if scale is None else scale
    out = img.astype(np.float32) * np.float32(1.0 if unit is None else unit)
    # REP 117 (32FC1): NaN = invalid, -Inf = too close: no data (0); +Inf = no return within
    # range: kept, the recorder writes it as beyond range (free), not as a hole to fill
    out[np.isnan(out) | (out < 0)] = 0.0
    return header_stamp(msg.header), out


def intrinsics(msg: Any) -> tuple[Intrinsics, bool]:
    """(Intrinsics in pixel-edge coordinates, has non-zero distortion) of a CameraInfo."""
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, float)
    d = np.asarray(getattr(msg, "d", None) if hasattr(msg, "d") else msg.D, float)
    if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        raise BagError(f"camera_info has no valid K matrix ({k.tolist()})")
    # ROS pixel coordinates put pixel centres at integers; ours at +0.5.
    intr = Intrinsics(int(msg.width), int(msg.height), float(k[0]), float(k[4]),
                      float(k[2]) + 0.5, float(k[5]) + 0.5)
    return intr, bool(d.size and np.any(np.abs(d) > 1e-9))


def _pose_of(p: Any, o: Any) -> Pose:
    q = np.array([o.w, o.x, o.y, o.z], float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n < 0.5:
        raise BagError(f"odometry orientation is not a quaternion ({q.tolist()})")
    return Pose(np.array([p.x, p.y, p.z], float), quat_normalize(q))


def odometry_sample(msgtype: str, msg: Any) -> tuple[PoseSample, str]:
    """(W_T_O sample with world velocity, child frame id) of an Odometry or PoseStamped.

    Odometry's twist is in the child frame (REP 105): rotated into the world here. A PoseStamped
    has no velocity (zero here; filled from a TwistStamped or by differences by the caller)."""
    if msgtype == ODOMETRY:
        pose = _pose_of(msg.pose.pose.position, msg.pose.pose.orientation)
        lin = msg.twist.twist.linear
        v = pose.rot @ np.array([lin.x, lin.y, lin.z], float)
        return PoseSample(header_stamp(msg.header), pose.p, pose.q, v), str(msg.child_frame_id)
    pose = _pose_of(msg.pose.position, msg.pose.orientation)
    return PoseSample(header_stamp(msg.header), pose.p, pose.q, np.zeros(3)), ""


def twist_linear(msg: Any) -> tuple[float, np.ndarray]:
    lin = msg.twist.linear
    return header_stamp(msg.header), np.array([lin.x, lin.y, lin.z], float)


def static_transforms(bag: Bag) -> dict[tuple[str, str], Pose]:
    """parent_T_child of every transform on /tf_static."""
    out: dict[tuple[str, str], Pose] = {}
    names = [t.name for t in bag.of_type(TF) if t.name.endswith("tf_static")]
    for _, _, msg in bag.messages(names):
        for tr in msg.transforms:
            tt, rr = tr.transform.translation, tr.transform.rotation
            out[(str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/"))] = \
                _pose_of(tt, rr)
    return out


def chain(transforms: dict[tuple[str, str], Pose], parent: str, child: str) -> Pose | None:
    """parent_T_child through the static transform tree (either direction), or None."""
    parent, child = parent.lstrip("/"), child.lstrip("/")
    edges: dict[str, list[tuple[str, Pose]]] = {}
    for (a, b), pose in transforms.items():
        edges.setdefault(a, []).append((b, pose))
        edges.setdefault(b, []).append((a, pose.inverse()))
    seen = {parent: Pose.identity()}
    todo = [parent]
    while todo:
        a = todo.pop()
        for b, pose in edges.get(a, []):
            if b not in seen:
                seen[b] = seen[a].compose(pose)
                todo.append(b)
    return seen.get(child)
