"""Datasets with image-based labels: from a flight recording (real data), or relabelled from a
synthetic dataset (to measure what image-based labels change).

``from_recording``: each recorded depth frame goes through the daemon's own preprocessing
(resample to the model camera, IP-Basic hole filling, normalization: what the encoder sees), and
its collision image is computed from that filled image alone (:mod:`.image_labels`), as the paper
does for its real images. The pose is W_T_C at the frame's stamp, interpolated from the recorded
body poses (within the import's max gap) and the recording's camera mount; NaN where the recording
has none. Written in the project's dataset format, so training and evaluation read it as they are.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from colpred_daemon.geometry import CameraModel, CameraMount, Pose
from colpred_daemon.perception.filling import DepthPreprocessor
from colpred_daemon.recording import RecordingReader, decode_depth, decode_pose
from colpred_daemon.recording import schemas as S
from colpred_daemon.sources.base import Intrinsics

from tools.import_bag.sync import DEFAULT_MAX_GAP_S, PoseTrack

from . import h5io
from .generate import _check_out, _fresh, _writer_lock, code_version
from .image_labels import DEFAULT_GRID, DEFAULT_TOL_M, collision_from_depth


def image_label_params(tol: float, grid: int) -> dict[str, Any]:
    return {"labels": "image", "label_tol_m": tol, "label_grid": grid,
            "label_rule": "union of balls of the drone radius around every pixel of the filled depth image"}


def _recording_mount(meta: dict[str, dict[str, str]], fallback: CameraMount) -> CameraMount:
    cam = meta.get("camera", {})
    try:
        return CameraMount(tuple(json.loads(cam["mount_position"])), float(cam["mount_pitch"]))
    except (KeyError, ValueError, TypeError):
        return fallback


def from_recording(rec_path: Path, out: Path, camera: CameraModel, mount: CameraMount,
                   drone_radius: float, safe_radius: float, every: int = 1,
                   max_frames: int | None = None, tol: float = DEFAULT_TOL_M,
                   grid: int = DEFAULT_GRID, force: bool = False, progress: bool = True,
                   log=print) -> dict[str, Any]:
    from tqdm import tqdm

    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    out = _check_out(out, [rec_path], force)
    t0 = time.perf_counter()
    with RecordingReader(rec_path) as rec:
        meta_rec = rec.metadata
        n_depth = rec.counts.get(S.TOPIC_DEPTH, 0)
        poses = PoseTrack([decode_pose(m) for m in rec.messages([S.TOPIC_POSE])])
    src = meta_rec.get("source", {})
    try:
        max_gap = float(src.get("max_gap_s", DEFAULT_MAX_GAP_S))
    except ValueError:
        max_gap = DEFAULT_MAX_GAP_S
    mount = _recording_mount(meta_rec, mount)
    picks = list(range(0, n_depth, every))[:max_frames]
    n = len(picks)
    if n == 0:
        raise ValueError(f"{rec_path}: no depth frames to take")
    meta = {
        "format": h5io.FORMAT, "camera": camera.to_dict(), "drone_radius": drone_radius,
        "safe_radius": safe_radius, "seed": None, "n_images": n, "code_version": code_version(),
        "depth_scale": h5io.DEPTH_SCALE,
        "generator": {"name": "recording", "params": {
            "recording": str(rec_path), "every": every, "fill": "IP-Basic (daemon preprocessing)",
            **image_label_params(tol, grid)}},
        "labels": "image",
        "source": {k: v for k, v in src.items()},
        "pose": "W_T_C [px, py, pz, qw, qx, qy, qz], camera optical frame; NaN = no pose",
    }
    pre = DepthPreprocessor(camera)
    wanted = set(picks)
    n_pose = 0
    t_label = 0.0
    with _writer_lock(out):
        f = _fresh(out, meta)
        try:
            bar = tqdm(total=n, unit="img", desc=out.name, disable=not progress, mininterval=1.0)
            j = 0
            intr = None
            with RecordingReader(rec_path) as rec:
                for k, msg in enumerate(rec.messages([S.TOPIC_DEPTH])):
                    if "intrinsics" in msg.data:
                        intr = Intrinsics.from_dict(msg.data["intrinsics"])
                    if k not in wanted:
                        continue
                    if intr is None:
                        raise ValueError(f"{rec_path}: depth frame without intrinsics")
                    img = pre.process_array(decode_depth(msg.data), intr)
                    tl = time.perf_counter()
                    coll = collision_from_depth(img, camera, drone_radius, tol, grid)
                    t_label += time.perf_counter() - tl
                    s = poses.at(msg.stamp, max_gap)
                    if s is not None:
                        pose = mount.camera_pose(Pose(s.p, s.q)).as_array()
                        n_pose += 1
                    else:
                        pose = np.full(7, np.nan)
                    f["depth"][j] = h5io.to_uint16(img)
                    f["collision"][j] = h5io.to_uint16(coll)
                    f["pose"][j] = pose
                    j += 1
                    bar.update(1)
                    if j >= n:
                        break
            bar.close()
            f.flush()
            done = np.zeros(n, bool)
            done[:j] = True
            f["done"][:] = done
            f.flush()
        finally:
            f.close()
    dt = time.perf_counter() - t0
    return {"path": str(out), "recording": str(rec_path), "n_images": j, "with_pose": n_pose,
            "seconds": round(dt, 2), "images_per_s": round(j / dt, 2) if dt > 0 else 0.0,
            "label_images_per_s": round(j / t_label, 2) if t_label > 0 else 0.0}


def relabel(src: Path, out: Path, tol: float = DEFAULT_TOL_M, grid: int = DEFAULT_GRID,
            max_images: int | None = None, force: bool = False, progress: bool = True) -> dict[str, Any]:
    """Copy of a dataset with the collision images recomputed from its depth images alone."""
    from tqdm import tqdm

    out = _check_out(out, [src], force)
    with h5io.open_read(src) as f:
        meta = h5io.read_meta(f, Path(src))
        done = np.flatnonzero(np.asarray(f["done"][:], bool))[:max_images]
    camera = CameraModel.from_dict(meta["camera"])
    r = float(meta["drone_radius"])
    new_meta = {**meta, "n_images": int(len(done)), "labels": "image",
                "generator": {"name": "relabel", "params": {
                    "source": str(src), "source_generator": meta.get("generator"),
                    "source_seed": meta.get("seed"), **image_label_params(tol, grid)}}}
    t0 = time.perf_counter()
    t_label = 0.0
    with _writer_lock(out):
        g = _fresh(out, new_meta)
        try:
            with h5io.open_read(src) as f:
                for j, i in enumerate(tqdm(done, unit="img", desc=out.name, disable=not progress,
                                           mininterval=1.0)):
                    depth = f["depth"][i]
                    tl = time.perf_counter()
                    coll = collision_from_depth(h5io.from_uint16(depth), camera, r, tol, grid)
                    t_label += time.perf_counter() - tl
                    g["depth"][j] = depth
                    g["collision"][j] = h5io.to_uint16(coll)
                    g["pose"][j] = f["pose"][i]
            g.flush()
            g["done"][:] = True
            g.flush()
        finally:
            g.close()
    dt = time.perf_counter() - t0
    return {"path": str(out), "source": str(src), "n_images": int(len(done)), "seconds": round(dt, 2),
            "label_images_per_s": round(len(done) / t_label, 2) if t_label > 0 else 0.0}
