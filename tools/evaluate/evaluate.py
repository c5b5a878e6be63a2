"""Evaluation of a model directory on a dataset, in the paper's Table I format, two protocols.

* P1 (the paper's): query points sampled as in training (spherical volume larger than the FOV +
  the safe ball), so it includes the easy out-of-view points (label 1).
* P2: points uniform inside the frustum only; the harder, more honest figure.

Metrics are per image at threshold 0.5 (sigmoid), then mean and std over images.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from colpred_daemon.perception.model_file import load_model

from ..train.data import DepthPairs, label, read_info, sample_points
from .metrics import COLUMNS, MetricAccumulator

PROTOCOLS = {"P1": "training", "P2": "frustum"}
PROTOCOL_TITLES = {"P1": "P1: points as training", "P2": "P2: frustum only"}
PAPER_TABLE_I = {  # simulated images, mean / std in %
    "accuracy": (93.1, 4.2),
    "precision": (86.0, 10.0),
    "recall": (98.6, 2.9),
}
PAPER_TABLE_I_REAL = {  # real images (D455, labels from the filled depth image), mean / std in %
    "accuracy": (95.4, 3.4),
    "precision": (92.1, 6.8),
    "recall": (98.3, 2.4),
}


def paper_row(labels: str) -> tuple[str, dict[str, tuple[float, float]]]:
    """The paper's Table I row to compare with: image-based labels are its "real images" row."""
    if labels == "image":
        return "Paper, real images", PAPER_TABLE_I_REAL
    return "Paper, simulated images", PAPER_TABLE_I


@dataclass(frozen=True)
class EvalConfig:
    model: str
    data: str
    json_path: str | None = None
    plots: str | None = None
    points_per_image: int = 4096
    batch: int = 16
    seed: int = 0
    max_images: int | None = None
    n_plots: int = 4
    threads: int = 2

    def validate(self) -> None:
        if self.points_per_image < 1 or self.batch < 1:
            raise ValueError("--points-per-image and --batch must be >= 1")
        if self.max_images is not None and self.max_images < 1:
            raise ValueError("--max-images must be >= 1")


def evaluate(cfg: EvalConfig, log=print) -> dict[str, Any]:
    cfg.validate()
    torch.set_num_threads(cfg.threads)
    info = read_info(cfg.data)
    model = load_model(cfg.model, expected_camera=info.camera)
    net = model.network()
    idx = info.done[: cfg.max_images] if cfg.max_images else info.done
    if len(idx) == 0:
        raise ValueError(f"{cfg.data}: no finished images")
    camera, safe_r = info.camera, info.safe_radius
    loader = DataLoader(DepthPairs(cfg.data, idx), batch_size=cfg.batch, shuffle=False, num_workers=0)
    accs = {p: MetricAccumulator(0.5) for p in PROTOCOLS}
    pos_frac = {p: [] for p in PROTOCOLS}
    onnx_err = None
    t0 = time.time()
    with torch.no_grad():
        for bi, (depth, col, _) in enumerate(tqdm(loader, desc="evaluate", unit="batch")):
            mu, _ = net.encoder(depth)
            if bi == 0:
                onnx_err = _onnx_vs_torch(model, depth[0, 0].numpy(), mu[0].numpy())
            for p, kind in PROTOCOLS.items():
                rng = np.random.default_rng([cfg.seed, int(p[1]), bi])
                a = sample_points(kind, rng, depth.shape[0], cfg.points_per_image, camera, safe_r)
                y = label(col, a, camera, safe_r)
                scores = torch.sigmoid(net.head(a, mu)).numpy()
                accs[p].add(scores, y.numpy())
                pos_frac[p].append(y.mean(dim=1).numpy())
    seconds = time.time() - t0
    result: dict[str, Any] = {
        "model": str(cfg.model),
        "data": str(cfg.data),
        "data_meta": {k: info.meta.get(k) for k in ("generator", "seed", "n_images", "labels", "source")
                      if k in info.meta},
        "labels": info.meta.get("labels", "exact"),
        "n_images": int(len(idx)),
        "points_per_image": cfg.points_per_image,
        "threshold": 0.5,
        "seed": cfg.seed,
        "seconds": round(seconds, 1),
        "onnx_vs_torch_max_abs_z": onnx_err,
        "protocols": {},
        "paper_table_I": {c: {"mean": m / 100, "std": s / 100} for c, (m, s) in PAPER_TABLE_I.items()},
    }
    for p in PROTOCOLS:
        s = accs[p].summary()
        result["protocols"][p] = {
            "points": PROTOCOLS[p],
            **s.to_dict(),
            "collision_fraction": float(np.concatenate(pos_frac[p]).mean()),
        }
    p1 = result["protocols"]["P1"]
    title, paper = paper_row(result["labels"])
    result["paper_table_I"] = {c: {"mean": m / 100, "std": s / 100} for c, (m, s) in paper.items()}
    result["paper_row"] = title
    result["meets_paper_P1"] = bool(all(p1[c]["mean"] >= paper[c][0] / 100 for c in COLUMNS))
    if cfg.plots:
        paths = slice_plots(net, cfg.data, idx[: cfg.n_plots], camera, safe_r, Path(cfg.plots))
        result["plots"] = [str(p) for p in paths]
    if cfg.json_path:
        Path(cfg.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.json_path).write_text(json.dumps(result, indent=2) + "\n")
    return result


def _onnx_vs_torch(model, depth: np.ndarray, mu: np.ndarray) -> float:
    """Max |z| difference between the shipped ONNX encoder and torch on one image."""
    from colpred_daemon.perception.encoder import Encoder

    enc = Encoder.from_model(model, device="cpu", threads=1)
    return float(np.abs(enc.encode(depth.astype(np.float32)) - mu).max())


def format_table(result: dict[str, Any]) -> str:
    """The paper's Table I layout with P1 and P2 rows under the paper's row."""
    head = f"{'':30s}| {'Accuracy':^15s}| {'Precision':^15s}| {'Recall':^15s}"
    sub = f"{'':30s}|" + "".join(f" {'mean':>6s} {'std':>6s} |" for _ in COLUMNS)
    lines = [head, sub, "-" * len(sub)]
    title, paper = paper_row(result.get("labels", "exact"))
    row = f"{title:30s}|" + "".join(f" {paper[c][0]:5.1f}% {paper[c][1]:5.1f}% |" for c in COLUMNS)
    lines.append(row)
    for p, r in result["protocols"].items():
        lines.append(
            f"{PROTOCOL_TITLES[p]:30s}|"
            + "".join(f" {100 * r[c]['mean']:5.1f}% {100 * r[c]['std']:5.1f}% |" for c in COLUMNS)
        )
    lines.append(
        f"{result['n_images']} images, {result['points_per_image']} points/image per protocol, threshold 0.5; "
        f"collision fraction P1 {100 * result['protocols']['P1']['collision_fraction']:.1f}%, "
        f"P2 {100 * result['protocols']['P2']['collision_fraction']:.1f}%; "
        f"{'image-based labels (filled depth, inflated by the drone radius)' if result.get('labels') == 'image' else 'exact labels (scene geometry)'}"
    )
    return "\n".join(lines)


def _training_volume(camera) -> tuple[float, float]:
    """Azimuth half-range and radius of the training (P1) point volume, from the sampler defaults."""
    import inspect

    from tools.dataset import labels as L

    prm = inspect.signature(L.sample_training_points).parameters
    return camera.alpha_h + float(prm["margin_h"].default), float(prm["radius_factor"].default) * camera.d_max


def slice_plots(net, data: str, indices: np.ndarray, camera, safe_r: float, out: Path, n: int = 220) -> list[Path]:
    """Predicted vs. true collision over the horizontal slice y_C = 0 of the frustum, per image."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    ds = DepthPairs(data, indices)
    ax_n = np.linspace(-1.3, 1.3, n)  # normalized a_x; the FOV is |a_x| <= a_z
    az_n = np.linspace(0.0, 1.15, n)
    gx, gz = np.meshgrid(ax_n, az_n)
    a = np.stack([gx, np.zeros_like(gx), gz], axis=-1).reshape(1, -1, 3).astype(np.float32)
    x_m = ax_n * camera.d_max * np.tan(camera.alpha_h)  # metric axes for display
    z_m = az_n * camera.d_max
    ext = [x_m[0], x_m[-1], z_m[0], z_m[-1]]
    paths = []
    for k in range(len(ds)):
        depth, col, i = ds[k]
        at = torch.from_numpy(a)
        with torch.no_grad():
            mu, _ = net.encoder(depth[None])
            prob = torch.sigmoid(net.head(at, mu)).numpy().reshape(n, n)
        true = label(col[None], at, camera, safe_r).numpy().reshape(n, n)
        fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
        axes[0].imshow(depth[0].numpy(), cmap="viridis", vmin=0, vmax=1)
        axes[0].axhline(camera.height / 2, color="r", lw=0.8)
        axes[0].set_title(f"image {i}: depth (red: slice row)")
        for axx, img, title, cmap in (
            (axes[1], true, "true collision (inflated)", "Greys"),
            (axes[2], prob, "predicted score sigmoid", "magma"),
        ):
            im = axx.imshow(img, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=0, vmax=1)
            axx.set_title(title)
            fig.colorbar(im, ax=axx, fraction=0.046)
        err = np.zeros((n, n, 3))
        pred = prob >= 0.5
        err[pred & (true > 0.5)] = (0.6, 0.6, 0.6)  # true positive: grey
        err[pred & (true < 0.5)] = (1.0, 0.6, 0.0)  # false positive: orange
        err[~pred & (true > 0.5)] = (1.0, 0.0, 0.0)  # false negative (unsafe): red
        err[~pred & (true < 0.5)] = (1.0, 1.0, 1.0)
        axes[3].imshow(err, origin="lower", extent=ext, aspect="auto")
        axes[3].set_title("TP grey, TN white, FP orange, FN red")
        fig.text(0.5, 0.01, "cyan dashed: FOV; green dotted: P1 (training) point volume", ha="center", fontsize=8)
        az_max, r_max = _training_volume(camera)
        for axx in axes[1:]:
            zz = np.array([0, camera.d_max])
            for sgn in (-1, 1):
                axx.plot(sgn * zz * np.tan(camera.alpha_h), zz, "c--", lw=0.8)  # FOV
            th = np.linspace(-az_max, az_max, 60)  # P1 sampling volume (slice y = 0)
            axx.plot(np.r_[0, r_max * np.sin(th), 0], np.r_[0, r_max * np.cos(th), 0], "g:", lw=0.8)
            axx.set_xlim(ext[0], ext[1])
            axx.set_ylim(ext[2], ext[3])
            axx.set_xlabel("x_C (m)")
            axx.set_ylabel("z_C (m)")
        fig.tight_layout()
        p = out / f"slice_{int(i):05d}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths
