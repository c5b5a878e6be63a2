"""Loss terms of the paper's Sec. III-B against hand-computed values."""
import math

import pytest
import torch

from tools.train.losses import LossWeights, beta_norm, kl_divergence, total_loss, weighted_bce


def test_weighted_bce_hand_values():
    logits = torch.tensor([[0.0, 2.0], [-1.0, 3.0]])
    labels = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    lam0, lam1 = 1.0, 3.0
    # c=1: -lam1 log sigmoid(x) = lam1 log(1 + e^-x); c=0: -lam0 log(1 - sigmoid(x)) = lam0 log(1 + e^x)
    hand = (3 * math.log(2) + math.log(1 + math.e**2) + 3 * math.log(1 + math.e) + 3 * math.log(1 + math.exp(-3))) / 4
    assert weighted_bce(logits, labels, lam0, lam1).item() == pytest.approx(hand, rel=1e-6)


def test_weighted_bce_unit_weights_is_torch_bce():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(4, 100, generator=g) * 5
    labels = (torch.rand(4, 100, generator=g) > 0.4).float()
    ref = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels)
    assert weighted_bce(logits, labels, 1.0, 1.0).item() == pytest.approx(ref.item(), rel=1e-6)


def test_weighted_bce_stable_for_large_logits():
    v = weighted_bce(torch.tensor([[200.0, -200.0]]), torch.tensor([[1.0, 0.0]]), 1.0, 2.0)
    assert torch.isfinite(v) and v.item() < 1e-30


def test_kl_hand_values():
    mu = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    logvar = torch.tensor([[0.0, math.log(2.0)], [0.0, 0.0]])
    # image 0: dims 0.5 and 0.5 (2 - 1 - ln 2) = 0.5 (1 - ln 2); image 1: 0 -> batch mean
    hand = (0.5 + 0.5 * (1 - math.log(2))) / 2
    assert kl_divergence(mu, logvar).item() == pytest.approx(hand, rel=1e-6)


def test_beta_norm_higgins():
    assert beta_norm(1.0, 128, 270, 480) == pytest.approx(128 / (270 * 480))
    assert beta_norm(4.0, 64, 10, 10) == pytest.approx(2.56)


def test_total_loss_combines_terms():
    logits = torch.tensor([[0.5, -0.5]])
    labels = torch.tensor([[1.0, 0.0]])
    mu, logvar = torch.tensor([[2.0]]), torch.tensor([[0.0]])
    w = LossWeights(1.0, 2.0, 0.1)
    loss, bce, kl = total_loss(logits, labels, mu, logvar, w)
    assert kl.item() == pytest.approx(2.0)
    assert loss.item() == pytest.approx(bce.item() + 0.2)


def test_bad_weights():
    with pytest.raises(ValueError):
        LossWeights(0.0, 1.0).validate()
