"""Weights of the coordinate FC head g_theta(a, z): the seam between the trained model and the NMPC.

Architecture (paper Sec. III-A, Fig. 2), with a the normalized camera-frame point (3,) and z the
latent (n_z,):

    h_a = tanh(W_lift a + b_lift)                  # lift the 3-D point before concatenation
    h_1 = tanh(W_1 [h_a; z] + b_1)
    h_k = tanh(W_k h_{k-1} + b_k)                  # k = 2 .. n_hidden
    logit = w_out . h_last + b_out                 # score = sigmoid(logit) at training,
                                                   # exp(logit)/2 in the NMPC constraint

``logit <= 0`` is the safe side of the paper's 0.5 threshold in both forms.
Matrices follow torch's ``nn.Linear`` layout: W has shape (out, in).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class HeadWeights:
    w_lift: np.ndarray  # (n_lift, 3)
    b_lift: np.ndarray  # (n_lift,)
    hidden_w: tuple[np.ndarray, ...]  # first is (n_1, n_lift + n_z), then (n_k, n_{k-1})
    hidden_b: tuple[np.ndarray, ...]
    w_out: np.ndarray  # (1, n_last)
    b_out: np.ndarray  # (1,)

    @property
    def n_lift(self) -> int:
        return int(self.w_lift.shape[0])

    @property
    def n_z(self) -> int:
        return int(self.hidden_w[0].shape[1] - self.n_lift)

    def validate(self) -> None:
        """Raise ValueError if shapes do not chain or values are not finite."""
        if self.w_lift.shape[1] != 3 or self.b_lift.shape != (self.n_lift,):
            raise ValueError(f"head lift layer must map 3 -> n, got {self.w_lift.shape}")
        if len(self.hidden_w) != len(self.hidden_b) or not self.hidden_w:
            raise ValueError("head needs at least one hidden layer with matching biases")
        prev = None
        for k, (w, b) in enumerate(zip(self.hidden_w, self.hidden_b)):
            if prev is not None and w.shape[1] != prev:
                raise ValueError(f"head hidden layer {k} expects {w.shape[1]} inputs, gets {prev}")
            if b.shape != (w.shape[0],):
                raise ValueError(f"head hidden layer {k} bias has shape {b.shape}")
            prev = w.shape[0]
        if self.w_out.shape != (1, prev) or self.b_out.shape != (1,):
            raise ValueError(f"head output layer must map {prev} -> 1, got {self.w_out.shape}")
        for arr in (self.w_lift, self.b_lift, *self.hidden_w, *self.hidden_b, self.w_out, self.b_out):
            if not np.all(np.isfinite(arr)):
                raise ValueError("head weights contain non-finite values")

    def logit(self, a: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Reference numpy evaluation: a (..., 3), z (n_z,) -> logit (...)."""
        a = np.asarray(a, dtype=np.float64)
        h = np.tanh(a @ self.w_lift.T + self.b_lift)
        zb = np.broadcast_to(np.asarray(z, dtype=np.float64), h.shape[:-1] + (self.n_z,))
        h = np.concatenate([h, zb], axis=-1)
        for w, b in zip(self.hidden_w, self.hidden_b):
            h = np.tanh(h @ w.T + b)
        return (h @ self.w_out.T + self.b_out)[..., 0]


HEAD_FORMAT = "colpred-head/1"


def save_head(head: HeadWeights, path: str | Path) -> None:
    """Write the head as a torch-free ``.npz`` (float64 arrays, no pickles)."""
    arrays = {"format": np.array(HEAD_FORMAT), "w_lift": head.w_lift, "b_lift": head.b_lift,
              "w_out": head.w_out, "b_out": head.b_out}
    for k, (w, b) in enumerate(zip(head.hidden_w, head.hidden_b)):
        arrays[f"hidden_w_{k}"], arrays[f"hidden_b_{k}"] = w, b
    with open(path, "wb") as f:  # a file object: np.savez must not append ".npz" to the name
        np.savez(f, **arrays)


def load_head(path: str | Path) -> HeadWeights:
    """Read :func:`save_head`'s file; ValueError (one line) if it is not one or does not chain."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # OSError, zipfile.BadZipFile, EOFError, ValueError on broken files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"not a head file ({msg})") from None
    if str(data.get("format", "")) != HEAD_FORMAT:
        raise ValueError(f"not a {HEAD_FORMAT} file")
    n = sum(1 for k in data if k.startswith("hidden_w_"))
    try:
        head = HeadWeights(
            w_lift=data["w_lift"].astype(np.float64), b_lift=data["b_lift"].astype(np.float64),
            hidden_w=tuple(data[f"hidden_w_{k}"].astype(np.float64) for k in range(n)),
            hidden_b=tuple(data[f"hidden_b_{k}"].astype(np.float64) for k in range(n)),
            w_out=data["w_out"].astype(np.float64), b_out=data["b_out"].astype(np.float64))
    except KeyError as e:
        raise ValueError(f"head file lacks array {e}") from None
    head.validate()
    return head
