"""python -m tools.import_bag BAG --out REC.mcap [--depth-topic T] [--odom-topic T] [--mount X,Y,Z,PITCH] ...

Reads a ROS 1 ``.bag`` or a ROS 2 bag (``.db3`` / ``.mcap`` storage file or bag directory) with
realsense-ros depth and its camera_info, and T265 / mavros / nav_msgs odometry, and writes the
project's recording (``colpred-daemon --dry-run REC.mcap``, ``python -m tools.evaluate --data
REC.mcap``). Topics are found by type when there is one candidate, else chosen by flag. A bad bag
or choice prints one line ``error: ...`` and exits 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from colpred_daemon.config import CameraConfig, ConfigError, load_file
from colpred_daemon.geometry import CameraMount

from .sync import DEFAULT_MAX_GAP_S


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _mount(text: str) -> CameraMount:
    try:
        x, y, z, pitch = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z,PITCH (m, m, m, rad), got {text!r}") from None
    return CameraMount((x, y, z), pitch)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="python -m tools.import_bag", description=__doc__.split("\n")[0])
    ap.add_argument("bag", type=Path, help="ROS 1 .bag, ROS 2 .db3/.mcap file or bag directory")
    ap.add_argument("--out", type=Path, required=True, help="recording to write (.mcap)")
    ap.add_argument("--depth-topic", help="sensor_msgs/Image depth topic (default: the only one)")
    ap.add_argument("--info-topic", help="its sensor_msgs/CameraInfo (default: the sibling camera_info)")
    ap.add_argument("--odom-topic", help="nav_msgs/Odometry or geometry_msgs/PoseStamped topic")
    ap.add_argument("--velocity-topic", help="TwistStamped world velocity for a PoseStamped odometry")
    ap.add_argument("--mount", type=_mount, help="depth camera in the odometry child frame (FLU): "
                    "X,Y,Z,PITCH (m, rad, positive = nose-down); default: the bag's /tf_static")
    ap.add_argument("--body-frame", default="base_link",
                    help="child frame of a PoseStamped odometry, for /tf_static (default base_link)")
    ap.add_argument("--depth-scale", type=float, help="metres per depth count (default: 16UC1 0.001, 32FC1 1)")
    ap.add_argument("--max-gap", type=float, default=DEFAULT_MAX_GAP_S,
                    help=f"largest odometry gap bridged at a depth stamp, s (default {DEFAULT_MAX_GAP_S})")
    ap.add_argument("--drop-unsynced", action="store_true", help="drop depth frames without odometry within --max-gap")
    ap.add_argument("--require-odometry", action="store_true",
                    help="fail if the bag has no odometry (the dry-run needs poses)")
    ap.add_argument("--resample", action="store_true",
                    help="write model-camera frames (default: device frames; the daemon resamples)")
    ap.add_argument("--camera", type=Path, default=None, help="camera config (default config/camera.yaml)")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def _camera_config(path: Path | None) -> CameraConfig:
    from tools.dataset.config import DEFAULT_CAMERA

    p = path if path is not None else DEFAULT_CAMERA
    if path is None and not p.exists():
        return CameraConfig()
    return load_file(CameraConfig, p)


def _report(s: dict) -> str:
    fov = s["fov"]
    lines = [f"{s['out']}: {s['frames']} depth frames from {s['depth_topic']} ({s['encoding']}), "
             f"{s['poses']} poses from {s['odom_topic'] or 'no odometry'}; "
             f"{s['frames_per_s']:.0f} frames/s"]
    lines.append(f"  camera  device {fov['device']} ({fov['device_fov_deg'][0]} x {fov['device_fov_deg'][1]} deg) "
                 f"-> model {fov['model_fov_deg'][0]} x {fov['model_fov_deg'][1]} deg, scale {fov['scale']}; "
                 f"model pixels outside the device view {100 * fov['model_pixels_outside_device']:.1f} % "
                 f"(holes), device pixels cropped {100 * fov['device_pixels_outside_model']:.1f} %; "
                 + ("resampled in the file" if s["resampled"] else "device frames kept (the daemon resamples)"))
    if s["distortion_ignored"]:
        lines.append("  note    camera_info has distortion coefficients; the frames are used as rectified")
    if s["odom_topic"]:
        lines.append(f"  poses   {s['odom_type']}, velocity from {s['velocity']}; camera in odometry frame from "
                     f"{s['mount']}; frames without a pose within {s['max_gap_s']} s: {s['frames_without_pose']}")
    else:
        lines.append("  poses   none: fine for tools.evaluate / tools.dataset, refused by colpred-daemon --dry-run")
    if s["bad_frames"]:
        lines.append(f"  skipped {s['bad_frames']} frames of another size than camera_info")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    from .bag import BagError
    from .importer import ImportOptions, import_bag

    try:
        cam_cfg = _camera_config(a.camera)
        opts = ImportOptions(
            bag=a.bag, out=a.out, camera=cam_cfg.model(), mission_mount=cam_cfg.mount(),
            depth_topic=a.depth_topic, info_topic=a.info_topic, odom_topic=a.odom_topic,
            velocity_topic=a.velocity_topic, mount=a.mount, body_frame=a.body_frame,
            depth_scale=a.depth_scale, max_gap_s=a.max_gap, resample=a.resample,
            drop_unsynced=a.drop_unsynced, require_odometry=a.require_odometry,
            progress=not a.no_progress)
        s = import_bag(opts)
    except (BagError, ConfigError, ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    print(json.dumps(s, sort_keys=True) if a.json else _report(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
