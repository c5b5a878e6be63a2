"""A ROS bag -> the project's MCAP recording (depth frames + intrinsics, body poses), written with
the daemon's own :class:`colpred_daemon.recording.Recorder`, so ``--dry-run`` and the evaluation
take it as it is.

* Depth: realsense-ros ``sensor_msgs/Image``, 16UC1 millimetres or 32FC1 metres (``--depth-scale``
  overrides the unit), stamped with its header time; the intrinsics from the camera_info next to it.
  Frames stay device frames by default (the daemon resamples them to the model camera the same
  way); ``--resample`` writes model-camera frames instead (nearest neighbour along the same rays:
  a crop where the device sees more, holes where it sees less). Either way the report says how
  much of the model image the device covers.
* Poses: nav_msgs/Odometry (T265 ``odom/sample``, VIO) or PoseStamped (mavros
  ``local_position/pose``, with ``velocity_local`` when present, else finite differences). The
  odometry's child frame O is not the body frame B of the mission's camera mount, so each pose is
  written as W_T_B = W_T_O * O_T_C * (B_T_C)^-1: with the mission's mount the daemon then finds the
  bag's true camera pose W_T_C. O_T_C comes from ``--mount`` or the bag's /tf_static.
* Time: recorded stamps are header stamps less the bag's first one (bag start in the metadata);
  depth frames without odometry within ``--max-gap`` on both sides are counted (and dropped with
  ``--drop-unsynced``).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colpred_daemon.geometry import CameraModel, CameraMount, Pose
from colpred_daemon.perception.filling import DepthPreprocessor, resample_map
from colpred_daemon.recording import Recorder
from colpred_daemon.geometry import PoseSample
from colpred_daemon.sources.base import Intrinsics

from . import bag as B
from .sync import DEFAULT_MAX_GAP_S, PoseTrack, finite_difference_velocity

_QUEUE_AHEAD = 256  # messages handed to the recorder but not yet written


@dataclass(frozen=True)
class ImportOptions:
    bag: Path
    out: Path
    camera: CameraModel
    mission_mount: CameraMount
    depth_topic: str | None = None
    info_topic: str | None = None
    odom_topic: str | None = None
    velocity_topic: str | None = None
    mount: CameraMount | None = None  # camera in the odometry child frame; None: /tf_static
    body_frame: str = "base_link"  # child frame of a PoseStamped odometry (it names none)
    depth_scale: float | None = None
    max_gap_s: float = DEFAULT_MAX_GAP_S
    resample: bool = False
    drop_unsynced: bool = False
    require_odometry: bool = False
    progress: bool = True


def _pick(bag: B.Bag, flag: str | None, candidates: list[B.Topic], what: str, flag_name: str,
          msgtypes: tuple[str, ...]) -> B.Topic | None:
    if flag is not None:
        t = bag.topics.get(flag)
        if t is None:
            raise B.BagError(f"{bag.path}: no topic {flag!r} ({flag_name})")
        if t.msgtype not in msgtypes:
            raise B.BagError(f"{bag.path}: {flag} is {t.msgtype}, expected {' or '.join(msgtypes)}")
        return t
    if len(candidates) > 1:
        raise B.BagError(f"{bag.path}: {len(candidates)} candidate {what} topics "
                         f"({', '.join(t.name for t in candidates)}); choose one with {flag_name}")
    return candidates[0] if candidates else None


def choose_depth(bag: B.Bag, flag: str | None) -> B.Topic:
    images = bag.of_type(B.IMAGE)
    if flag is None:
        # Colour and infrared images share the type: a depth topic is one with a depth encoding.
        encs = {t.name: (bag.first(t.name) if t.count else None) for t in images}
        cands = [t for t in images if encs[t.name] is not None
                 and B.image_encoding(encs[t.name]) in B.DEPTH_ENCODINGS]
        if not cands:
            named = [t for t in images if "depth" in t.name and encs[t.name] is not None]
            if named:
                enc = B.image_encoding(encs[named[0].name])
                raise B.BagError(f"{bag.path}: {named[0].name} has encoding {enc!r}, not a depth "
                                 "encoding (16UC1 mm or 32FC1 m)")
            raise B.BagError(f"{bag.path}: no depth topic (sensor_msgs/Image 16UC1 or 32FC1); "
                             f"image topics: {', '.join(t.name for t in images) or 'none'}")
        images = cands
    topic = _pick(bag, flag, images, "depth", "--depth-topic", (B.IMAGE,))
    assert topic is not None
    if topic.count == 0:
        raise B.BagError(f"{bag.path}: {topic.name} has no messages")
    return topic


def choose_info(bag: B.Bag, depth: B.Topic, flag: str | None) -> B.Topic:
    infos = bag.of_type(B.CAMERA_INFO)
    if flag is None:
        sibling = depth.name.rsplit("/", 1)[0] + "/camera_info"
        near = [t for t in infos if t.name == sibling]
        infos = near or infos
    topic = _pick(bag, flag, infos, "camera_info", "--info-topic", (B.CAMERA_INFO,))
    if topic is None or topic.count == 0:
        raise B.BagError(f"{bag.path}: no camera_info for {depth.name} (sensor_msgs/CameraInfo); "
                         "pass --info-topic")
    return topic


def choose_odometry(bag: B.Bag, flag: str | None) -> B.Topic | None:
    return _pick(bag, flag, [t for t in bag.of_type(*B.ODOMETRY_TYPES) if t.count],
                 "odometry", "--odom-topic", B.ODOMETRY_TYPES)


def choose_velocity(bag: B.Bag, flag: str | None, odom: B.Topic | None) -> B.Topic | None:
    if odom is None or odom.msgtype != B.POSE_STAMPED:
        return None
    cands = [t for t in bag.of_type(B.TWIST_STAMPED) if t.count and "local" in t.name]
    return _pick(bag, flag, cands, "world velocity", "--velocity-topic", (B.TWIST_STAMPED,))


def read_odometry(bag: B.Bag, odom: B.Topic, vel: B.Topic | None) -> tuple[list[PoseSample], str]:
    samples: list[PoseSample] = []
    child = ""
    for _, t_bag, msg in bag.messages([odom.name]):
        s, child = B.odometry_sample(odom.msgtype, msg)
        if s.stamp <= 0:
            s = PoseSample(t_bag, s.p, s.q, s.v)
        if samples and s.stamp <= samples[-1].stamp:
            continue  # duplicate or out-of-order stamp
        samples.append(s)
    if odom.msgtype == B.POSE_STAMPED:
        if vel is not None:
            tv = [B.twist_linear(m) for _, _, m in bag.messages([vel.name])]
            ts, vs = np.array([t for t, _ in tv]), np.array([v for _, v in tv])
            samples = [PoseSample(s.stamp, s.p, s.q, np.array(
                [np.interp(s.stamp, ts, vs[:, k]) for k in range(3)])) for s in samples]
        else:
            samples = finite_difference_velocity(samples)
    return samples, child


def describe_fov(intr: Intrinsics, cam: CameraModel) -> dict[str, Any]:
    """How the device image maps onto the model camera (same optical centre and axes)."""
    mx, my = resample_map(intr, cam)
    inside = (mx >= -0.5) & (mx < intr.width - 0.5) & (my >= -0.5) & (my < intr.height - 0.5)
    # Device pixels the model camera sees: its ray inside the model's FOV pyramid.
    u = (np.arange(intr.width) + 0.5 - intr.cx) / intr.fx
    v = (np.arange(intr.height) + 0.5 - intr.cy) / intr.fy
    seen = (np.abs(u)[None, :] <= math.tan(cam.alpha_h)) & (np.abs(v)[:, None] <= math.tan(cam.alpha_v))
    deg = math.degrees
    return {
        "device": f"{intr.width}x{intr.height} fx {intr.fx:.1f} fy {intr.fy:.1f}",
        "device_fov_deg": [round(deg(math.atan(intr.cx / intr.fx) + math.atan((intr.width - intr.cx) / intr.fx)), 1),
                           round(deg(math.atan(intr.cy / intr.fy) + math.atan((intr.height - intr.cy) / intr.fy)), 1)],
        "model_fov_deg": [round(deg(2 * cam.alpha_h), 1), round(deg(2 * cam.alpha_v), 1)],
        "model_pixels_outside_device": round(float(1.0 - inside.mean()), 4),
        "device_pixels_outside_model": round(float(1.0 - seen.mean()), 4),
        "scale": round(cam.fx / intr.fx, 3),
    }


def camera_in_odometry_frame(bag: B.Bag, opts: ImportOptions, odom_child: str,
                             cam_frame: str) -> tuple[Pose, str]:
    """O_T_C and where it came from."""
    if opts.mount is not None:
        return opts.mount.pose, (f"--mount position {list(opts.mount.position)} pitch "
                                 f"{opts.mount.pitch}")
    child = odom_child or opts.body_frame
    tf = B.static_transforms(bag)
    pose = B.chain(tf, child, cam_frame) if cam_frame else None
    if pose is None:
        raise B.BagError(f"{bag.path}: no static transform from the odometry frame {child!r} to "
                         f"the depth frame {cam_frame!r} on /tf_static; pass --mount X,Y,Z,PITCH")
    return pose, f"/tf_static {child} -> {cam_frame}"


def import_bag(opts: ImportOptions, log=print) -> dict[str, Any]:
    from tqdm import tqdm

    t_start = time.perf_counter()
    if not opts.max_gap_s > 0:
        raise ValueError(f"--max-gap must be > 0 s, got {opts.max_gap_s}")
    with B.Bag(opts.bag) as bag:
        depth_t = choose_depth(bag, opts.depth_topic)
        info_t = choose_info(bag, depth_t, opts.info_topic)
        odom_t = choose_odometry(bag, opts.odom_topic)
        if odom_t is None and opts.require_odometry:
            raise B.BagError(f"{bag.path}: no odometry topic (nav_msgs/Odometry or "
                             "geometry_msgs/PoseStamped); the dry-run needs poses")
        vel_t = choose_velocity(bag, opts.velocity_topic, odom_t)
        info_msg = bag.first(info_t.name)
        intr, distorted = B.intrinsics(info_msg)
        first_depth = bag.first(depth_t.name)
        enc = B.image_encoding(first_depth)
        if enc not in B.DEPTH_ENCODINGS:
            raise B.BagError(f"{bag.path}: {depth_t.name} has encoding {enc!r}, not a depth "
                             "encoding (16UC1 mm or 32FC1 m)")
        if (int(first_depth.width), int(first_depth.height)) != (intr.width, intr.height):
            raise B.BagError(f"{bag.path}: {depth_t.name} is {first_depth.width}x"
                             f"{first_depth.height} but {info_t.name} says {intr.width}x{intr.height}")
        cam_frame = str(first_depth.header.frame_id).lstrip("/")
        fov = describe_fov(intr, opts.camera)
        track, mount_src = PoseTrack(), None
        if odom_t is not None:
            samples, child = read_odometry(bag, odom_t, vel_t)
            o_t_c, mount_src = camera_in_odometry_frame(bag, opts, child, cam_frame)
            c_t_b = opts.mission_mount.pose.inverse()
            o_t_b = o_t_c.compose(c_t_b)
            samples = [_reframe(s, o_t_b) for s in samples]
            track = PoseTrack(samples)
        t0 = _first_stamp(bag, depth_t, first_depth, track)
        pre = DepthPreprocessor(opts.camera, fill=False) if opts.resample else None
        out_intr = Intrinsics.from_camera(opts.camera) if opts.resample else intr
        meta = {"source": {
            "bag": str(opts.bag), "ros": str(bag.ros_version), "depth_topic": depth_t.name,
            "encoding": enc, "info_topic": info_t.name,
            "odom_topic": odom_t.name if odom_t else "", "mount": mount_src or "",
            "start_epoch_s": repr(t0), "resampled": str(opts.resample),
            "fov": json.dumps(fov), "max_gap_s": repr(opts.max_gap_s)},
            "camera": {"model": json.dumps(opts.camera.to_dict()),
                       "mount_position": json.dumps(list(opts.mission_mount.position)),
                       "mount_pitch": repr(opts.mission_mount.pitch)}}
        opts.out.parent.mkdir(parents=True, exist_ok=True)
        # stamps are the bag's header stamps less t0: log times are the bag's own epoch again
        rec = Recorder(opts.out, metadata=meta, max_queue=2 * _QUEUE_AHEAD,
                       epoch_offset_ns=int(round(t0 * 1e9)), stamp_clock="bag header, less t0")
        handed = 0
        n_frames = n_unsynced = n_bad = 0
        poses = iter(track.samples)
        next_pose = next(poses, None)
        bar = tqdm(total=depth_t.count, unit="frame", desc=opts.out.name,
                   disable=not opts.progress, mininterval=1.0)
        try:
            for _, t_bag, msg in bag.messages([depth_t.name]):
                bar.update(1)
                stamp, depth = B.depth_metres(msg, opts.depth_scale)
                if stamp <= 0:
                    stamp = t_bag
                if depth.shape != (intr.height, intr.width):
                    n_bad += 1
                    continue
                synced = track.at(stamp, opts.max_gap_s) is not None
                n_unsynced += not synced
                if opts.drop_unsynced and not synced:
                    continue
                while next_pose is not None and next_pose.stamp <= stamp:
                    rec.pose(next_pose.stamp - t0, next_pose.p, next_pose.q, next_pose.v)
                    handed += 1
                    next_pose = next(poses, None)
                if pre is not None:
                    depth = pre.resample(depth, intr)
                rec.depth(depth, stamp - t0, n_frames, out_intr)
                handed += 2 if n_frames == 0 else 1  # the first frame also writes camera info
                n_frames += 1
                # Keep the recorder's bounded queue from overflowing (it drops, never blocks).
                while handed - rec.written - rec.dropped > _QUEUE_AHEAD:
                    time.sleep(0.001)
            while next_pose is not None:
                rec.pose(next_pose.stamp - t0, next_pose.p, next_pose.q, next_pose.v)
                handed += 1
                next_pose = next(poses, None)
                while handed - rec.written - rec.dropped > _QUEUE_AHEAD:
                    time.sleep(0.001)
        finally:
            bar.close()
            rec.close()
        if rec.dropped:
            raise ValueError(f"{opts.out}: the recorder dropped {rec.dropped} messages")
    dt = time.perf_counter() - t_start
    return {
        "bag": str(opts.bag), "out": str(opts.out), "frames": n_frames,
        "bad_frames": n_bad, "depth_topic": depth_t.name, "encoding": enc,
        "info_topic": info_t.name, "distortion_ignored": distorted,
        "odom_topic": odom_t.name if odom_t else None,
        "odom_type": odom_t.msgtype if odom_t else None, "poses": len(track),
        "velocity": (vel_t.name if vel_t else ("finite differences"
                     if odom_t is not None and odom_t.msgtype == B.POSE_STAMPED else
                     ("twist" if odom_t else None))),
        "mount": mount_src, "frames_without_pose": n_unsynced if odom_t else n_frames,
        "max_gap_s": opts.max_gap_s, "resampled": opts.resample, "fov": fov,
        "seconds": round(dt, 3), "frames_per_s": round(n_frames / dt, 1) if dt > 0 else 0.0,
    }


def _reframe(s: PoseSample, o_t_b: Pose) -> PoseSample:
    """W_T_O -> W_T_B (velocity kept: the offset's rotation term is neglected)."""
    w = Pose(s.p, s.q).compose(o_t_b)
    return PoseSample(s.stamp, w.p, w.q, s.v)


def _first_stamp(bag: B.Bag, depth_t: B.Topic, first_depth: Any, track: PoseTrack) -> float:
    t = B.header_stamp(first_depth.header)
    if t <= 0:
        t = bag.start_s
    if len(track):
        t = min(t, track.samples[0].stamp)
    return t
