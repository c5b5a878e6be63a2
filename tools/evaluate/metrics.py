"""Per-image classification metrics at a threshold (positive class = collision, label 1).

The paper's Table I reports the mean and std over images of per-image accuracy, precision and
recall. An image where a ratio is undefined (no predicted positives for precision, no true
positives for recall) contributes NaN to that column and is left out of its mean and std; the
count of images used is reported with every column.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COLUMNS = ("accuracy", "precision", "recall")


def per_image_metrics(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> dict[str, np.ndarray]:
    """scores, labels (B, P) -> dict of (B,) arrays: accuracy, precision, recall (NaN if undefined)."""
    scores = np.asarray(scores, dtype=float)
    labels = np.asarray(labels)
    if scores.shape != labels.shape or scores.ndim != 2:
        raise ValueError(f"scores and labels must both be (B, P), got {scores.shape} and {labels.shape}")
    pred = scores >= threshold  # NB threshold 0.5 on sigmoid == logit >= 0 (the NMPC's unsafe side)
    true = labels.astype(bool)
    tp = np.sum(pred & true, axis=1).astype(float)
    fp = np.sum(pred & ~true, axis=1).astype(float)
    fn = np.sum(~pred & true, axis=1).astype(float)
    n = float(labels.shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.sum(pred == true, axis=1) / n
        prec = np.where(tp + fp > 0, tp / (tp + fp), np.nan)
        rec = np.where(tp + fn > 0, tp / (tp + fn), np.nan)
    return {"accuracy": acc, "precision": prec, "recall": rec}


@dataclass
class MetricSummary:
    """Mean, std and image count per column (fractions in [0, 1])."""

    mean: dict[str, float]
    std: dict[str, float]
    count: dict[str, int]

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {c: {"mean": self.mean[c], "std": self.std[c], "n_images": self.count[c]} for c in COLUMNS}


def summarize(per_image: dict[str, np.ndarray]) -> MetricSummary:
    mean, std, count = {}, {}, {}
    for c in COLUMNS:
        v = np.asarray(per_image[c], dtype=float)
        v = v[np.isfinite(v)]
        count[c] = int(v.size)
        mean[c] = float(v.mean()) if v.size else float("nan")
        std[c] = float(v.std()) if v.size else float("nan")  # population std over images
    return MetricSummary(mean, std, count)


class MetricAccumulator:
    """Collects per-image metrics over batches."""

    def __init__(self, threshold: float = 0.5) -> None:
        self.threshold = threshold
        self._parts: dict[str, list[np.ndarray]] = {c: [] for c in COLUMNS}

    def add(self, scores: np.ndarray, labels: np.ndarray) -> None:
        m = per_image_metrics(scores, labels, self.threshold)
        for c in COLUMNS:
            self._parts[c].append(m[c])

    def per_image(self) -> dict[str, np.ndarray]:
        return {c: (np.concatenate(v) if v else np.zeros(0)) for c, v in self._parts.items()}

    def summary(self) -> MetricSummary:
        return summarize(self.per_image())
