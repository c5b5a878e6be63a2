"""Reading the dataset HDF5 for training/evaluation, augmentation, and point sampling + labelling.

Layout (agreed with the dataset engineer): ``depth`` and ``collision`` uint16 (N, H, W) holding
normalized depth * 65535, ``pose`` (N, 7), ``done`` bool (N,) (images written so far), attribute
``meta`` = JSON (camera dict, drone_radius, safe_radius, generator, seed, n_images, ...).
Only images with ``done`` set are used, so a file still being generated can be read.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from colpred_daemon.geometry import CameraModel

UINT16_SCALE = 65535.0


def open_h5(path: Path | str):
    """Read-only handle; SWMR when the writer uses it (a file still being generated), else plain."""
    import h5py

    try:
        return h5py.File(path, "r", libver="latest", swmr=True, locking=False)
    except (OSError, ValueError):
        return h5py.File(path, "r", locking=False)


@dataclass(frozen=True)
class DatasetInfo:
    path: Path
    camera: CameraModel
    n_total: int
    done: np.ndarray  # indices of the images that are written
    drone_radius: float
    safe_radius: float
    meta: dict[str, Any]


def read_info(path: Path | str) -> DatasetInfo:
    """Open and check a dataset file; ValueError with a one-line message if unusable."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: dataset file not found")
    try:
        f = open_h5(path)
    except OSError as e:
        raise ValueError(f"{path}: not a readable HDF5 file ({str(e).splitlines()[0]})") from None
    with f:
        for name in ("depth", "collision"):
            if name not in f:
                raise ValueError(f"{path}: dataset has no '{name}' array")
        depth, col = f["depth"], f["collision"]
        if depth.ndim != 3 or depth.shape != col.shape:
            raise ValueError(f"{path}: 'depth' {depth.shape} and 'collision' {col.shape} must be equal (N, H, W)")
        if "meta" not in f.attrs:
            raise ValueError(f"{path}: dataset has no 'meta' attribute")
        try:
            meta = json.loads(f.attrs["meta"])
            camera = CameraModel.from_dict(meta["camera"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: bad 'meta' attribute ({e})") from None
        if (camera.height, camera.width) != tuple(depth.shape[1:]):
            raise ValueError(f"{path}: images are {depth.shape[1:]} but meta camera is {camera.shape}")
        n = int(depth.shape[0])
        done = np.flatnonzero(np.asarray(f["done"][:], dtype=bool)) if "done" in f else np.arange(n)
    if "safe_radius" not in meta:
        raise ValueError(f"{path}: meta has no 'safe_radius'")
    return DatasetInfo(
        path=path,
        camera=camera,
        n_total=n,
        done=done,
        drone_radius=float(meta.get("drone_radius", 0.0)),
        safe_radius=float(meta["safe_radius"]),
        meta=meta,
    )


def split_indices(done: np.ndarray, n_total: int, val_fraction: float, max_val: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic split by index: every k-th image (k = round(1 / val_fraction)), at most
    ``max_val`` of them, is validation; the rest of the finished images is training.

    The split depends only on the file's planned size, so it is the same while the file is still
    being generated (the validation images that exist so far) and after.
    """
    done = np.asarray(done, dtype=np.int64)
    if val_fraction <= 0:
        return done, done[:0]
    stride = min(max(2, int(round(1.0 / val_fraction))), max(2, int(n_total)))  # >= 1 val image in small files
    cand = np.arange(stride - 1, n_total, stride)[: max(0, int(max_val))]
    is_val = np.isin(done, cand)
    train, val = done[~is_val], done[is_val]
    if len(train) < 1:
        raise ValueError(f"dataset has {len(done)} finished images: too few to split off validation")
    return train, val


@dataclass(frozen=True)
class Augment:
    """Random horizontal flip (image and collision image together), pixel shift of both, depth noise."""

    flip: bool = True
    max_shift_px: int = 4
    max_noise_std: float = 0.01

    def apply(self, rng: np.random.Generator, depth: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.flip and rng.random() < 0.5:
            depth, col = depth[:, ::-1], col[:, ::-1]
        if self.max_shift_px > 0:
            dy, dx = rng.integers(-self.max_shift_px, self.max_shift_px + 1, size=2)
            depth, col = _shift(depth, dy, dx), _shift(col, dy, dx)
        if self.max_noise_std > 0:
            # Noise on the network input only: the labels stay those of the clean geometry.
            sigma = rng.uniform(0.0, self.max_noise_std)
            depth = np.clip(depth + rng.normal(0.0, sigma, depth.shape).astype(np.float32), 0.0, 1.0)
        return np.ascontiguousarray(depth, dtype=np.float32), np.ascontiguousarray(col, dtype=np.float32)


def _shift(img: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """Translate by (dy, dx) pixels, replicating the border (both images get the same shift)."""
    if dy == 0 and dx == 0:
        return img
    h, w = img.shape
    p = max(abs(int(dy)), abs(int(dx)))
    padded = np.pad(img, p, mode="edge")
    return padded[p - dy : p - dy + h, p - dx : p - dx + w]


class DepthPairs(Dataset):
    """(depth (1, H, W), collision (H, W), index) float32 tensors for the given image indices.

    Augmentation randomness depends only on (seed, epoch, image index), so it does not depend on
    worker count or order. Set ``epoch`` before each pass.
    """

    def __init__(self, path: Path | str, indices: np.ndarray, augment: Augment | None = None, seed: int = 0) -> None:
        self.path = str(path)
        self.indices = np.asarray(indices, dtype=np.int64)
        self.augment = augment
        self.seed = int(seed)
        self.epoch = 0
        self._h5 = None

    def __len__(self) -> int:
        return len(self.indices)

    def _file(self):
        if self._h5 is None:  # opened lazily, once per worker process
            self._h5 = open_h5(self.path)
        return self._h5

    def __getitem__(self, k: int):
        i = int(self.indices[k])
        f = self._file()
        depth = f["depth"][i].astype(np.float32) / UINT16_SCALE
        col = f["collision"][i].astype(np.float32) / UINT16_SCALE
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            depth, col = self.augment.apply(rng, depth, col)
        return torch.from_numpy(depth)[None], torch.from_numpy(col), i

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_h5"] = None  # h5py handles do not cross process boundaries
        return state


def sample_points(kind: str, rng: np.random.Generator, b: int, p: int, camera: CameraModel, safe_radius: float) -> torch.Tensor:
    """Normalized query points (b, p, 3) float32 from the dataset engineer's samplers.

    ``kind`` is "training" (spherical volume larger than the FOV + the safe ball: protocol P1) or
    "frustum" (uniform inside the FOV only: protocol P2).
    """
    from tools.dataset import labels as L

    if kind == "training":
        pts = L.sample_training_points(rng, b, p, camera, safe_radius=safe_radius)
    elif kind == "frustum":
        pts = L.sample_frustum_points(rng, b, p, camera)
    else:
        raise ValueError(f"unknown point sampling {kind!r}")
    return torch.as_tensor(np.asarray(pts), dtype=torch.float32).reshape(b, p, 3)


def label(col: torch.Tensor, a: torch.Tensor, camera: CameraModel, safe_radius: float) -> torch.Tensor:
    """Ground-truth labels (b, p) float32 in {0, 1} from the collision image (dataset engineer's labeller)."""
    from tools.dataset import labels as L

    y = L.label_points(col, a, camera, safe_radius)
    return torch.as_tensor(np.asarray(y) if not isinstance(y, torch.Tensor) else y).to(torch.float32)
