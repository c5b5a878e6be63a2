"""Training loop: Adam, cosine LR, checkpoint every epoch, resume, validation metrics, loss-curve PNG.

Output directory = a model directory (model.json, weights.pt, encoder.onnx, MODEL_CARD.md, written
after every epoch so it is always usable) + ``checkpoint.pt`` (optimizer state, history, RNG) +
``history.json`` + ``loss_curve.png``.
"""
from __future__ import annotations

import json
import math
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from colpred_daemon.perception.model_file import save_model
from colpred_daemon.perception.network import CollisionNet, NetworkConfig

from ..evaluate.metrics import MetricAccumulator
from .data import Augment, DepthPairs, label, read_info, sample_points, split_indices
from .losses import LossWeights, beta_norm, total_loss

CHECKPOINT = "checkpoint.pt"


@dataclass(frozen=True)
class TrainConfig:
    data: str
    out: str
    epochs: int = 20
    val: str | None = None  # separate validation file; default: a split of the training file
    points_per_image: int = 4096
    batch: int = 16
    seed: int = 0
    time_budget_min: float | None = None
    resume: bool = False
    lr: float = 1e-3
    lr_final_fraction: float = 0.05
    weight_decay: float = 0.0
    lambda0: float = 1.0
    lambda1: float = 2.0
    beta: float = 1.0
    val_fraction: float = 0.05
    max_val_images: int = 300
    val_points_per_image: int = 4096
    workers: int = 1
    device: str = "auto"
    threads: int = 2
    max_images: int | None = None  # use only the first N finished images (throughput tests)
    augment: bool = True
    reset_logvar: bool = False  # on --resume: re-initialize the log sigma^2 layer (after a posterior collapse)
    # Start from the weights of this model directory (fine-tuning): fresh optimizer and schedule,
    # the architecture is taken from it (the --n-z/--hidden/... flags must match or are ignored).
    init_from: str | None = None
    net: NetworkConfig = field(default_factory=NetworkConfig)

    def validate(self) -> None:
        if self.epochs < 1:
            raise ValueError(f"--epochs must be >= 1, got {self.epochs}")
        if self.points_per_image < 1 or self.batch < 1:
            raise ValueError("--points-per-image and --batch must be >= 1")
        if self.time_budget_min is not None and self.time_budget_min <= 0:
            raise ValueError(f"--time-budget-min must be > 0, got {self.time_budget_min}")
        if self.lr <= 0:
            raise ValueError(f"--lr must be > 0, got {self.lr}")
        if self.beta < 0:
            raise ValueError(f"--beta must be >= 0, got {self.beta}")
        if self.init_from is not None and self.resume:
            raise ValueError("--init-from and --resume exclude each other")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"--device must be auto, cpu or cuda, got {self.device!r}")
        LossWeights(self.lambda0, self.lambda1, 0.0).validate()
        self.net.validate()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["net"] = self.net.to_dict()
        return d


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda requested but no CUDA device is available")
    return torch.device(name)


def lr_at(cfg: TrainConfig, progress: float) -> float:
    """Cosine decay from lr to lr * lr_final_fraction over progress in [0, 1]."""
    p = min(max(progress, 0.0), 1.0)
    lo = cfg.lr * cfg.lr_final_fraction
    return lo + 0.5 * (cfg.lr - lo) * (1.0 + math.cos(math.pi * p))


@torch.no_grad()
def evaluate_loader(
    net: CollisionNet,
    loader: DataLoader,
    camera,
    safe_radius: float,
    weights: LossWeights,
    points: int,
    seed: int,
    device: torch.device,
    kind: str = "training",
) -> dict[str, Any]:
    """Loss and per-image metrics at 0.5 with fixed-seed points (same points every epoch)."""
    net.eval()
    acc = MetricAccumulator(0.5)
    tot = bce_t = kl_t = 0.0
    n = 0
    for bi, (depth, col, _) in enumerate(loader):
        rng = np.random.default_rng([seed, 7919, bi])
        a = sample_points(kind, rng, depth.shape[0], points, camera, safe_radius)
        y = label(col, a, camera, safe_radius)
        logits, mu, logvar = net(depth.to(device), a.to(device), sample=False)
        loss, bce, kl = total_loss(logits, y.to(device), mu, logvar, weights)
        k = depth.shape[0]
        tot += float(loss) * k
        bce_t += float(bce) * k
        kl_t += float(kl) * k
        n += k
        acc.add(torch.sigmoid(logits).cpu().numpy(), y.numpy())
    s = acc.summary()
    out = {"loss": tot / max(n, 1), "bce": bce_t / max(n, 1), "kl": kl_t / max(n, 1), "n_images": n}
    for c in ("accuracy", "precision", "recall"):
        out[c] = s.mean[c]
        out[c + "_std"] = s.std[c]
    return out


def plot_history(history: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    steps = history.get("step_loss", [])
    if steps:
        s = np.asarray(steps)
        axes[0].plot(s[:, 0], s[:, 1], lw=0.5, alpha=0.4, label="train loss (batch)")
        if len(s) >= 20:
            k = max(5, len(s) // 50)
            sm = np.convolve(s[:, 1], np.ones(k) / k, mode="valid")
            axes[0].plot(s[k - 1 :, 0], sm, label=f"train loss ({k}-batch mean)")
    ep = history.get("epochs", [])
    if ep:
        x = [e["step"] for e in ep]
        axes[0].plot(x, [e["val"]["loss"] for e in ep], "o-", label="val loss")
        e_idx = [e["epoch"] for e in ep]
        for c in ("accuracy", "precision", "recall"):
            axes[1].plot(e_idx, [100 * e["val"][c] for e in ep], "o-", label=f"val {c}")
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("L = weighted BCE + beta_norm KL")
    axes[0].set_yscale("log")
    axes[0].legend()
    axes[0].grid(alpha=0.3)
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("% (per-image mean, threshold 0.5, P1 points)")
    axes[1].legend()
    axes[1].grid(alpha=0.3)
    fig.suptitle("colpred training")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def hardware_line(device: torch.device, threads: int) -> str:
    if device.type == "cuda":
        return f"CUDA {torch.cuda.get_device_name(0)}"
    import os

    return f"{platform.machine()} CPU, {os.cpu_count()} cores visible, torch threads {threads}, no GPU"


def _split(cfg: TrainConfig, info, vinfo) -> tuple[np.ndarray, np.ndarray, str]:
    """(train indices, val indices, val file) from the images finished so far."""
    n_total = min(info.n_total, cfg.max_images) if cfg.max_images else info.n_total
    done = info.done[info.done < n_total]
    if vinfo is not None:
        train_idx, val_idx, val_path = done, vinfo.done[: cfg.max_val_images], str(cfg.val)
    else:
        train_idx, val_idx = split_indices(done, n_total, cfg.val_fraction, cfg.max_val_images)
        val_path = str(cfg.data)
    if len(train_idx) < 1 or len(val_idx) < 1:
        raise ValueError(f"{cfg.data}: not enough finished images ({len(done)}) for training and validation")
    return train_idx, val_idx, val_path


def train(cfg: TrainConfig, log=print, command: str | None = None) -> dict[str, Any]:
    """Run (or resume) a training; return the final summary (also stored in model.json)."""
    cfg.validate()
    t_start = time.time()
    torch.set_num_threads(cfg.threads)
    device = pick_device(cfg.device)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)

    info = read_info(cfg.data)
    vinfo = read_info(cfg.val) if cfg.val else None
    if vinfo is not None and not vinfo.camera.matches(info.camera):
        raise ValueError(f"{cfg.val}: camera differs from the training set's")
    train_idx, val_idx, val_path = _split(cfg, info, vinfo)
    camera, safe_r = info.camera, info.safe_radius

    torch.manual_seed(cfg.seed)
    net = CollisionNet(cfg.net).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    weights = LossWeights(cfg.lambda0, cfg.lambda1, beta_norm(cfg.beta, cfg.net.n_z, camera.height, camera.width))
    history: dict[str, Any] = {"step_loss": [], "epochs": []}
    start_epoch, step, train_seconds, p0 = 0, 0, 0.0, 0.0
    progress = 0.0
    ckpt_path = out / CHECKPOINT
    if cfg.resume:
        if not ckpt_path.is_file():
            raise ValueError(f"{ckpt_path}: no checkpoint to resume from")
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if NetworkConfig.from_dict(ck["net"]) != cfg.net:
            raise ValueError(f"{ckpt_path}: checkpoint architecture differs from the requested one")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        history = ck["history"]
        start_epoch, step, train_seconds = int(ck["epoch"]) + 1, int(ck["step"]), float(ck["train_seconds"])
        p0 = float(ck.get("progress", 0.0)) if cfg.time_budget_min else 0.0
        if cfg.reset_logvar:
            net.encoder.reset_logvar()
            log("log sigma^2 layer re-initialized (sigma ~ 0.05)")
        log(f"resumed from {ckpt_path} after epoch {start_epoch} (step {step})")
    if cfg.init_from is not None:
        from colpred_daemon.perception.model_file import ModelError, load_model

        try:
            init = load_model(cfg.init_from, expected_camera=camera)
        except ModelError as e:
            raise ValueError(str(e)) from None
        init_net = init.network()
        if init_net.cfg != cfg.net:
            raise ValueError(f"{cfg.init_from}: architecture {init_net.cfg} differs from the requested {cfg.net}")
        net.load_state_dict(init_net.state_dict())
        history["init_from"] = str(cfg.init_from)
        log(f"initialized from {cfg.init_from}")
    history.setdefault("commands", []).append(command or "(api) " + json.dumps(cfg.to_dict()))
    if start_epoch >= cfg.epochs:
        log(f"nothing to do: {start_epoch} epochs already done (--epochs {cfg.epochs})")

    train_set = DepthPairs(cfg.data, train_idx, Augment() if cfg.augment else None, cfg.seed)
    val_set = DepthPairs(val_path, val_idx, None, cfg.seed)
    loader_kw = dict(num_workers=cfg.workers, pin_memory=device.type == "cuda")
    val_loader = DataLoader(val_set, batch_size=cfg.batch, shuffle=False, **loader_kw)
    # Planned steps from the planned file size (the file may still be growing).
    n_planned = min(info.n_total, cfg.max_images) if cfg.max_images else info.n_total
    steps_per_epoch = math.ceil(max(len(train_set), n_planned - len(val_idx)) / cfg.batch)
    total_steps = steps_per_epoch * cfg.epochs
    budget_s = cfg.time_budget_min * 60.0 if cfg.time_budget_min else None
    eps_gen = torch.Generator(device=device)
    log(
        f"train {len(train_set)} images, val {len(val_set)} ({'file ' + val_path if cfg.val else 'split of train'}), "
        f"{cfg.points_per_image} points/image, batch {cfg.batch}, {steps_per_epoch} steps/epoch, device {device}, "
        f"lambda0 {cfg.lambda0} lambda1 {cfg.lambda1} beta_norm {weights.beta_norm:.3g}"
    )
    stopped_by_budget = False
    tty = sys.stderr.isatty()
    for epoch in range(start_epoch, cfg.epochs):
        if len(info.done) < info.n_total:  # file still being generated: use what is finished now
            info = read_info(cfg.data)
            train_idx, val_idx, _ = _split(cfg, info, vinfo)
            train_set.indices, val_set.indices = train_idx, val_idx
            log(f"epoch {epoch + 1}: dataset still growing, {len(info.done)}/{info.n_total} images finished; "
                f"train {len(train_idx)}, val {len(val_idx)}")
        train_set.epoch = epoch
        order = torch.Generator().manual_seed(cfg.seed * 100003 + epoch)
        loader = DataLoader(train_set, batch_size=cfg.batch, shuffle=True, generator=order, drop_last=False, **loader_kw)
        eps_gen.manual_seed(cfg.seed * 7 + epoch)
        net.train()
        t_epoch = time.time()
        run_loss = run_bce = run_kl = 0.0
        n_batches = 0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="batch", mininterval=0.5 if tty else 30, file=sys.stderr)
        for bi, (depth, col, _) in enumerate(bar):
            rng = np.random.default_rng([cfg.seed, epoch, bi])
            a = sample_points("training", rng, depth.shape[0], cfg.points_per_image, camera, safe_r)
            y = label(col, a, camera, safe_r)
            # Schedule position: by steps, or by the time budget when that comes first; a resumed
            # run continues from the position it stopped at (p0) towards 1 within its new budget.
            progress = step / total_steps
            if budget_s:
                progress = max(progress, p0 + (1.0 - p0) * (time.time() - t_start) / budget_s)
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, progress)
            logits, mu, logvar = net(depth.to(device), a.to(device), sample=True, generator=eps_gen)
            loss, bce, kl = total_loss(logits, y.to(device), mu, logvar, weights)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            n_batches += 1
            run_loss += float(loss.detach())
            run_bce += float(bce.detach())
            run_kl += float(kl.detach())
            history["step_loss"].append([step, float(loss.detach())])
            bar.set_postfix(loss=f"{run_loss / n_batches:.4f}", kl=f"{run_kl / n_batches:.1f}", lr=f"{opt.param_groups[0]['lr']:.2g}", refresh=False)
            if budget_s and time.time() - t_start > budget_s:
                stopped_by_budget = True
                break
        bar.close()
        train_seconds += time.time() - t_epoch
        val = evaluate_loader(net, val_loader, camera, safe_r, weights, cfg.val_points_per_image, cfg.seed, device)
        rec = {
            "epoch": epoch + 1,
            "step": step,
            "batches": n_batches,
            "train_images": int(len(train_set)),
            "complete": not stopped_by_budget,
            "train": {"loss": run_loss / max(n_batches, 1), "bce": run_bce / max(n_batches, 1), "kl": run_kl / max(n_batches, 1)},
            "val": val,
            "epoch_seconds": time.time() - t_epoch,
            "lr": opt.param_groups[0]["lr"],
        }
        history["epochs"].append(rec)
        log(
            f"epoch {epoch + 1}: train loss {rec['train']['loss']:.4f} (bce {rec['train']['bce']:.4f}, kl {rec['train']['kl']:.1f}) "
            f"| val loss {val['loss']:.4f} acc {100 * val['accuracy']:.2f} prec {100 * val['precision']:.2f} "
            f"rec {100 * val['recall']:.2f} | {rec['epoch_seconds']:.0f} s"
        )
        summary = _summary(cfg, info, train_idx, val_idx, history, train_seconds, device, step)
        save_model(net, out, camera, info.drone_radius, safe_r, training=summary)
        torch.save(
            {
                "model": net.state_dict(),
                "optimizer": opt.state_dict(),
                "epoch": epoch,
                "step": step,
                "history": history,
                "train_seconds": train_seconds,
                "progress": progress,
                "net": cfg.net.to_dict(),
                "config": cfg.to_dict(),
            },
            out / (CHECKPOINT + ".tmp"),
        )
        (out / (CHECKPOINT + ".tmp")).replace(ckpt_path)
        (out / "history.json").write_text(json.dumps({"epochs": history["epochs"]}, indent=1) + "\n")
        plot_history(history, out / "loss_curve.png")
        if stopped_by_budget:
            log(f"time budget of {cfg.time_budget_min} min reached during epoch {epoch + 1}; checkpoint saved (use --resume)")
            break
    return _summary(cfg, info, train_idx, val_idx, history, train_seconds, device, step)


def _summary(cfg, info, train_idx, val_idx, history, train_seconds, device, step) -> dict[str, Any]:
    last = history["epochs"][-1] if history["epochs"] else None
    return {
        "data": str(cfg.data),
        "data_meta": {k: info.meta.get(k) for k in ("generator", "seed", "n_images", "code_version", "labels", "source")
                      if k in info.meta},
        "train_images": int(len(train_idx)),
        "train_images_per_epoch": [int(e.get("train_images", 0)) for e in history["epochs"]],
        "val_images": int(len(val_idx)),
        "val_source": cfg.val or f"every {max(2, round(1 / cfg.val_fraction))}th image of {cfg.data} (at most {cfg.max_val_images})",
        "epochs_done": len(history["epochs"]),
        "steps": step,
        "train_seconds": round(train_seconds, 1),
        "hardware": hardware_line(device, cfg.threads),
        "config": {k: v for k, v in cfg.to_dict().items() if k not in ("out", "resume")},
        "last_val": last["val"] if last else None,
        "commands": list(history.get("commands", [])),
        "torch": torch.__version__,
    }
