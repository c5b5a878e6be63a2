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
