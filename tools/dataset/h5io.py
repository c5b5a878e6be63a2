"""The dataset HDF5 file: layout, creation, resume checks and reading.

Layout (agreed seam, see docs/architecture.md):

* ``depth``, ``collision``: uint16 (N, H, W), normalized depth * 65535, chunks (1, H, W), gzip
  (+ shuffle filter);
* ``pose``: float64 (N, 7), W_T_C as [px, py, pz, qw, qx, qy, qz];
* ``done``: bool (N,), set after image i is written (resume and sharding key);
* attribute ``meta``: JSON (format, camera, drone_radius, safe_radius, generator {name, params},
  seed, code_version, n_images).

Files are written in HDF5 SWMR mode so that ``info`` can read one that is still being generated.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

FORMAT = "colpred-dataset/1"
DEPTH_SCALE = 65535.0
# Meta keys that must agree for a resume (code_version may change between runs).
RESUME_KEYS = ("format", "camera", "drone_radius", "safe_radius", "generator", "seed", "n_images")


def to_uint16(depth: np.ndarray) -> np.ndarray:
    return np.round(np.clip(depth, 0.0, 1.0) * DEPTH_SCALE).astype(np.uint16)


def from_uint16(raw: np.ndarray) -> np.ndarray:
    return (np.asarray(raw, dtype=np.float32) / np.float32(DEPTH_SCALE)).astype(np.float32)


def _bad(path: Path, why: str) -> ValueError:
    return ValueError(f"{path}: {why}")


def open_read(path: str | Path) -> h5py.File:
    """Open a dataset for reading (SWMR when possible); ValueError if missing, corrupt or foreign."""
    p = Path(path)
    if not p.exists():
        raise _bad(p, "no such file")
    try:
        try:
            f = h5py.File(p, "r", swmr=True, libver="latest")
        except (OSError, ValueError):
            f = h5py.File(p, "r")
    except OSError:
        raise _bad(p, "not a readable HDF5 file (corrupt or not HDF5)") from None
    try:
        read_meta(f, p)
        check_layout(f, p)
    except ValueError:
        f.close()
        raise
    return f


def read_meta(f: h5py.File, path: Path) -> dict[str, Any]:
    raw = f.attrs.get("meta")
    if raw is None:
        raise _bad(path, "not a colpred dataset (no 'meta' attribute)")
    try:
        meta = json.loads(raw if isinstance(raw, str) else bytes(raw).decode())
    except (ValueError, TypeError):
        raise _bad(path, "dataset 'meta' attribute is not valid JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _bad(path, f"not a colpred dataset (meta format is not {FORMAT!r})")
    return meta


def check_layout(f: h5py.File, path: Path) -> None:
    meta = read_meta(f, path)
    n = int(meta.get("n_images", -1))
    cam = meta.get("camera", {})
    shape = (n, int(cam.get("height", -1)), int(cam.get("width", -1)))
    want = {"depth": (shape, np.uint16), "collision": (shape, np.uint16),
            "pose": ((n, 7), np.float64), "done": ((n,), np.bool_)}
    for name, (shp, dt) in want.items():
        if name not in f:
            raise _bad(path, f"dataset '{name}' missing")
        ds = f[name]
        if tuple(ds.shape) != shp or ds.dtype != dt:
            raise _bad(path, f"dataset '{name}' has shape {ds.shape} {ds.dtype}, expected {shp} {np.dtype(dt)}")


def create(path: Path, meta: dict[str, Any]) -> h5py.File:
    """Create a fresh file with all datasets preallocated, then switch to SWMR writing."""
    n = int(meta["n_images"])
    h, w = int(meta["camera"]["height"]), int(meta["camera"]["width"])
    f = h5py.File(path, "w", libver="latest")
    try:
        img = dict(shape=(n, h, w), dtype=np.uint16, chunks=(1, h, w) if n else None,
                   compression="gzip", compression_opts=4, shuffle=True, fillvalue=0)
        if n == 0:
            img.pop("compression"), img.pop("compression_opts"), img.pop("shuffle"), img.pop("chunks")
        f.create_dataset("depth", **img)
        f.create_dataset("collision", **img)
        f.create_dataset("pose", shape=(n, 7), dtype=np.float64, fillvalue=0.0)
        f.create_dataset("done", shape=(n,), dtype=np.bool_, fillvalue=False)
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
        f.swmr_mode = True
    except Exception:
        f.close()
        raise
    return f


def open_resume(path: Path, meta: dict[str, Any]) -> h5py.File:
    """Reopen an existing file for appending; ValueError if it was made with other parameters."""
    f = open_read(path)
    try:
        old = read_meta(f, path)
    finally:
        f.close()
    diff = [k for k in RESUME_KEYS if json.dumps(old.get(k), sort_keys=True) != json.dumps(meta.get(k), sort_keys=True)]
    if diff:
        raise _bad(path, f"exists with different {', '.join(diff)}; pass --force to overwrite or pick another --out")
    try:
        f = h5py.File(path, "r+", libver="latest")
    except OSError as e:
        if "already open for write" not in str(e):
            raise _bad(path, f"cannot open for writing ({e})") from None
        # A killed writer left the SWMR status flags set; the caller holds the writer lock, so
        # nobody is writing it now (see generate._writer_lock). Clear them like `h5clear -s`.
        from .h5clear import clear_status_flags

        clear_status_flags(path)
        try:
            f = h5py.File(path, "r+", libver="latest")
        except OSError as e2:
            raise _bad(path, f"cannot open for writing ({e2})") from None
    f.swmr_mode = True
    return f


def summary(path: str | Path) -> dict[str, Any]:
    """What ``info`` reports: path, meta, counts, completion."""
    p = Path(path)
    with open_read(p) as f:
        meta = read_meta(f, p)
        done = np.asarray(f["done"][:], dtype=bool)
        return {
            "path": str(p),
            "n_images": int(meta["n_images"]),
            "n_done": int(done.sum()),
            "complete": bool(done.all()),
            "file_size_bytes": p.stat().st_size,
            "meta": meta,
        }
