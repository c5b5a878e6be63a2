"""Training loss of the paper's Sec. III-B: class-weighted BCE + beta-scaled KL (Higgins et al.).

The paper prints the BCE's negative-class term as ``(1 - c) (1 - log c_hat)``; that is a typo for the
standard weighted BCE, which is what is implemented here:

    L_BCE = -1/(n b) sum_ij [ lambda_1 c_ij log c_hat_ij + lambda_0 (1 - c_ij) log(1 - c_hat_ij) ]
    L_KL  = -beta_norm / 2 * 1/b sum_i sum_k [ 1 + log sigma_ik^2 - mu_ik^2 - sigma_ik^2 ]

with c_hat = sigmoid(logit) evaluated in the log domain for stability
(log c_hat = -softplus(-logit), log(1 - c_hat) = -softplus(logit)). The KL is averaged over the
batch (the paper's sum over i would tie its weight to the batch size) and summed over the n_z
latent dimensions; beta_norm = beta * n_z / (n_H * n_V) (Higgins et al., normalized beta).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F


def beta_norm(beta: float, n_z: int, height: int, width: int) -> float:
    """Higgins' normalized beta: beta * (latent size) / (input size)."""
    return float(beta) * n_z / float(height * width)


def weighted_bce(logits: torch.Tensor, labels: torch.Tensor, lambda0: float, lambda1: float) -> torch.Tensor:
    """Mean over all points of the class-weighted binary cross-entropy (labels in {0, 1})."""
    c = labels.to(logits.dtype)
    per_point = lambda1 * c * F.softplus(-logits) + lambda0 * (1.0 - c) * F.softplus(logits)
    return per_point.mean()


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, sigma^2) || N(0, 1)) summed over latent dims, averaged over the batch."""
    return (-0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp())).sum(dim=1).mean()


@dataclass(frozen=True)
class LossWeights:
    lambda0: float = 1.0
    lambda1: float = 2.0
    beta_norm: float = 0.0

    def validate(self) -> None:
        if self.lambda0 <= 0 or self.lambda1 <= 0:
            raise ValueError(f"loss weights lambda0, lambda1 must be > 0, got {self.lambda0}, {self.lambda1}")
        if self.beta_norm < 0:
            raise ValueError(f"beta_norm must be >= 0, got {self.beta_norm}")


def total_loss(
    logits: torch.Tensor, labels: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor, w: LossWeights
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L, L_BCE, KL) where L = L_BCE + beta_norm * KL."""
    bce = weighted_bce(logits, labels, w.lambda0, w.lambda1)
    kl = kl_divergence(mu, logvar)
    return bce + w.beta_norm * kl, bce, kl
