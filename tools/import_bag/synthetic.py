"""Small realsense-ros-like bags written with rosbags' writers, for tests and the import benchmark.

A camera flies along +x at 1 m/s, 1 m up, towards a wall at x = 6 m past a vertical pillar; depth
is ray-cast exactly (numpy), so the frames are meaningful for labelling and evaluation. Topics and
types are those of realsense-ros with a T265: ``/camera/depth/image_rect_raw`` (16UC1 mm or 32FC1
m), ``/camera/depth/camera_info``, ``/camera/color/image_raw`` (rgb8, a distractor of the same
type), ``/camera/odom/sample`` (nav_msgs/Odometry, child ``camera_pose_frame``) and
``/tf_static`` (``camera_pose_frame -> camera_depth_optical_frame``); or mavros
``/mavros/local_position/pose`` + ``velocity_local`` with ``base_link -> camera_depth_optical_frame``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colpred_daemon.geometry import CameraMount, Pose, quat_from_euler

WALL_X = 6.0
PILLAR = (3.5, 0.4, 0.3)  # x, y, radius (m)
MOUNT = CameraMount((0.05, 0.0, 0.0), 0.0)  # depth camera in the T265 pose frame


@dataclass
class BagSpec:
    frames: int = 5
    width: int = 212
    height: int = 120
    fps: float = 15.0
    odom_hz: float = 60.0
    encoding: str = "16UC1"
    odometry: bool = True
    mavros: bool = False  # odometry as mavros local_position/pose + velocity_local, body base_link
    tf_static: bool = True
    extra_depth: bool = False  # a second depth topic (aligned_depth_to_color)
    color: bool = True
    speed: float = 1.0
    fov_h_deg: float = 87.0
    extra: dict = field(default_factory=dict)


def _rays(spec: BagSpec) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    fx = (spec.width / 2) / math.tan(math.radians(spec.fov_h_deg / 2))
    fy = fx
    cx, cy = spec.width / 2 - 0.5, spec.height / 2 - 0.5  # ROS convention (pixel centres integer)
    u = (np.arange(spec.width) - cx) / fx
    v = (np.arange(spec.height) - cy) / fy
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], -1), (fx, fy, cx, cy)


def body_pose(spec: BagSpec, t: float) -> Pose:
    return Pose(np.array([spec.speed * t, 0.0, 1.0]), quat_from_euler(0.0, 0.0, 0.0))


def render(spec: BagSpec, t: float) -> np.ndarray:
    """Depth along z_C (m) seen from the camera at time t (inf = nothing)."""
    rays, _ = _rays(spec)
    cam = body_pose(spec, t).compose(MOUNT.pose)
    d = rays @ cam.rot.T  # world directions, scaled so that t is the z_C depth
    o = cam.p
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(d[..., 0] > 1e-9, (WALL_X - o[0]) / d[..., 0], np.inf)
        px, py, r = PILLAR
        dx, dy = d[..., 0], d[..., 1]
        ox, oy = o[0] - px, o[1] - py
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - r * r
        disc = b * b - a * c
        t_cyl = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
        t_cyl = np.where(t_cyl > 0, t_cyl, np.inf)
    return np.minimum(t_wall, t_cyl)


def write_bag(path: str | Path, spec: BagSpec, ros: int, storage: str = "sqlite3") -> Path:
    """Write the bag (ROS 1 ``.bag`` file, or ROS 2 directory with ``storage`` sqlite3 or mcap);
    returns the path to hand to the importer (the .bag, or the ROS 2 .db3 / .mcap file)."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # not in the default stores
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                       "tf2_msgs/msg/TFMessage"))
    T = ts.types
    t_base = 1_700_000_000.0
    _, (fx, fy, cx, cy) = _rays(spec)

    def stamp(t: float):
        ns = int(round((t_base + t) * 1e9))
        return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(t: float, frame: str):
        if ros == 1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp(t), frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=frame)

    def image(t: float, depth: np.ndarray | None, enc: str, frame: str):
        if enc == "16UC1":
            raw = np.clip(np.rint(np.nan_to_num(depth, posinf=0.0) * 1000), 0, 65535).astype("<u2")
        elif enc == "32FC1":
            raw = depth.astype("<f4")  # REP 117: +Inf where nothing is hit within range
        else:  # rgb8 / anything else: three bytes per pixel
            raw = np.zeros((spec.height, spec.width, 3), np.uint8)
        step = raw.nbytes // spec.height
        return T["sensor_msgs/msg/Image"](
            header=header(t, frame), height=spec.height, width=spec.width, encoding=enc,
            is_bigendian=0, step=step, data=np.frombuffer(raw.tobytes(), np.uint8))

    def info(t: float):
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                     do_rectify=False)
        k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float)
        r = np.eye(3).ravel()
        p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], float)
        d = np.zeros(5)
        names = ("D", "K", "R", "P") if ros == 1 else ("d", "k", "r", "p")
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(t, "camera_depth_optical_frame"), height=spec.height, width=spec.width,
            distortion_model="plumb_bob", **dict(zip(names, (d, k, r, p))), binning_x=0,
            binning_y=0, roi=roi)

    def vec3(v):
        return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q):
        return T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]),
                                                 w=float(q[0]))

    def odom(t: float):
        pose = body_pose(spec, t)
        pt = T["geometry_msgs/msg/Point"](x=pose.p[0], y=pose.p[1], z=pose.p[2])
        pwc = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=pt, orientation=quat(pose.q)),
            covariance=np.zeros(36))
        twc = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec3([spec.speed, 0, 0]),
                                               angular=vec3([0, 0, 0])),
            covariance=np.zeros(36))
        return T["nav_msgs/msg/Odometry"](header=header(t, "camera_odom_frame"),
                                          child_frame_id="camera_pose_frame", pose=pwc, twist=twc)

    body_frame = "base_link" if spec.mavros else "camera_pose_frame"

    def mavros_pose(t: float):
        pose = body_pose(spec, t)
        pt = T["geometry_msgs/msg/Point"](x=pose.p[0], y=pose.p[1], z=pose.p[2])
        return T["geometry_msgs/msg/PoseStamped"](
            header=header(t, "map"),
            pose=T["geometry_msgs/msg/Pose"](position=pt, orientation=quat(pose.q)))

    def mavros_velocity(t: float):
        return T["geometry_msgs/msg/TwistStamped"](
            header=header(t, "map"),
            twist=T["geometry_msgs/msg/Twist"](linear=vec3([spec.speed, 0, 0]), angular=vec3([0, 0, 0])))

    def tf():
        m = MOUNT.pose
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=header(0.0, body_frame), child_frame_id="camera_depth_optical_frame",
            transform=T["geometry_msgs/msg/Transform"](translation=vec3(m.p), rotation=quat(m.q)))
        return T["tf2_msgs/msg/TFMessage"](transforms=[tr])

    events: list[tuple[float, str, str, object]] = []
    for i in range(spec.frames):
        t = i / spec.fps
        depth = render(spec, t)
        events.append((t, "/camera/depth/image_rect_raw", "sensor_msgs/msg/Image",
                       image(t, depth, spec.encoding, "camera_depth_optical_frame")))
        events.append((t, "/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", info(t)))
        if spec.extra_depth:
            events.append((t, "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image",
                           image(t, depth, spec.encoding, "camera_color_optical_frame")))
        if spec.color:
            events.append((t, "/camera/color/image_raw", "sensor_msgs/msg/Image",
                           image(t, None, "rgb8", "camera_color_optical_frame")))
    if spec.odometry:
        n = int(spec.frames / spec.fps * spec.odom_hz) + 2
        for j in range(-1, n):
            t = j / spec.odom_hz
            if spec.mavros:
                events.append((t, "/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped",
                               mavros_pose(t)))
                events.append((t, "/mavros/local_position/velocity_local",
                               "geometry_msgs/msg/TwistStamped", mavros_velocity(t)))
            else:
                events.append((t, "/camera/odom/sample", "nav_msgs/msg/Odometry", odom(t)))
    if spec.tf_static:
        events.append((-0.05, "/tf_static", "tf2_msgs/msg/TFMessage", tf()))
    events.sort(key=lambda e: e[0])
    if ros == 1:
        from rosbags.rosbag1 import Writer

        out = path if path.suffix == ".bag" else path.with_suffix(".bag")
        with Writer(out) as w:
            conns = {}
            for t, topic, typ, msg in events:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(conns[topic], int(round((t_base + t) * 1e9)), ts.serialize_ros1(msg, typ))
        return out
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for t, topic, typ, msg in events:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], int(round((t_base + t) * 1e9)), ts.serialize_cdr(msg, typ))
    return next(path.glob("*.mcap" if storage == "mcap" else "*.db3"))
