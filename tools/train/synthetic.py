"""A tiny synthetic dataset in the agreed HDF5 layout (for tests of training and evaluation).

Scenes are a background plane plus a few fronto-parallel boxes, drawn directly in the depth image;
the collision image approximates the obstacle inflation by pulling every depth value closer by the
drone radius (good enough for exercising the pipeline, not a substitute for tools.dataset).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from colpred_daemon.geometry import CameraModel


def write_synthetic_h5(path: Path | str, n: int, camera: CameraModel, seed: int = 0, drone_radius: float = 0.25, safe_radius: float = 0.05) -> Path:
    import h5py

    rng = np.random.default_rng(seed)
    h, w = camera.shape
    path = Path(path)
    with h5py.File(path, "w") as f:
        kw = dict(dtype=np.uint16, chunks=(1, h, w), compression="gzip")
        d_ds = f.create_dataset("depth", (n, h, w), **kw)
        c_ds = f.create_dataset("collision", (n, h, w), **kw)
        f.create_dataset("pose", data=np.tile([0, 0, 0, 1.0, 0, 0, 0], (n, 1)))
        f.create_dataset("done", data=np.ones(n, dtype=bool))
        for i in range(n):
            img = np.full((h, w), rng.uniform(0.6, 1.0), np.float32)
            for _ in range(3):
                r0, c0 = rng.integers(0, h), rng.integers(0, w)
                img[r0 : r0 + h // 3, c0 : c0 + w // 4] = rng.uniform(0.1, 0.5)
            col = np.clip(img - drone_radius / camera.d_max, 0.0, 1.0)
            d_ds[i] = np.round(img * 65535).astype(np.uint16)
            c_ds[i] = np.round(col * 65535).astype(np.uint16)
        f.attrs["meta"] = json.dumps(
            {
                "camera": camera.to_dict(),
                "drone_radius": drone_radius,
                "safe_radius": safe_radius,
                "generator": {"name": "tools.train.synthetic"},
                "seed": seed,
                "n_images": n,
            }
        )
    return path
