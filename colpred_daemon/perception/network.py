"""The collision classifier of the paper's Fig. 2 in torch: ResNet-8 variational encoder + coordinate head.

* Encoder (DroNet-style ResNet-8): 5x5 stride-2 conv (32), 3x3 max-pool stride 2, three residual
  blocks (32, 64, 128 channels, stride 2, batch norm, ReLU, dropout) with 1x1 stride-2 shortcuts,
  global average pooling (so any input resolution works), then two FC layers for mu and log sigma^2.
* Head (coordinate network): h_a = tanh(W_lift a + b_lift), then tanh hidden layers over [h_a; z],
  then one logit. Its weights export to :class:`HeadWeights`, the seam with the NMPC.

Input depth: (B, 1, H, W) float32 normalized depth in [0, 1]; points a: (B, P, 3) normalized.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .head import HeadWeights


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture hyper-parameters; stored in ``model.json`` under ``arch``."""

    n_z: int = 128
    n_lift: int = 32
    hidden: tuple[int, ...] = (64, 64, 64)
    channels: tuple[int, ...] = (32, 64, 128)
    stem_channels: int = 32
    dropout: float = 0.1
    # Optional k x k min-pooling of the input depth (keeps the nearest obstacle of each block, so it
    # never hides one): 1 = the paper's full-resolution input; 2 = 4x fewer encoder FLOPs.
    input_pool: int = 1

    def validate(self) -> None:
        if self.n_z <= 0 or self.n_lift <= 0 or self.stem_channels <= 0:
            raise ValueError("network n_z, n_lift and stem_channels must be positive")
        if not self.hidden or any(h <= 0 or h > 128 for h in self.hidden):
            raise ValueError(f"network hidden widths must be in 1..128, got {list(self.hidden)}")
        if not self.channels or any(c <= 0 for c in self.channels):
            raise ValueError(f"network channels must be positive, got {list(self.channels)}")
        if self.input_pool < 1:
            raise ValueError(f"network input_pool must be >= 1, got {self.input_pool}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"network dropout must be in [0, 1), got {self.dropout}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["channels"] = list(self.channels)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "NetworkConfig":
        known = {k: d[k] for k in ("n_z", "n_lift", "stem_channels", "dropout", "input_pool") if k in d}
        cfg = NetworkConfig(
            hidden=tuple(int(h) for h in d.get("hidden", (64, 64, 64))),
            channels=tuple(int(c) for c in d.get("channels", (32, 64, 128))),
            **{k: (float(v) if k == "dropout" else int(v)) for k, v in known.items()},
        )
        cfg.validate()
        return cfg


class ResBlock(nn.Module):
    """DroNet residual block (pre-activation): BN-ReLU-conv(s2)-BN-ReLU-dropout-conv + 1x1 s2 shortcut."""

    def __init__(self, c_in: int, c_out: int, dropout: float) -> None:
        super().__init__()
        self.bn1 = nn.BatchNorm2d(c_in)
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.drop = nn.Dropout2d(dropout) if dropout > 0 else nn.Identity()
        self.conv2 = nn.Conv2d(c_out, c_out, 3, stride=1, padding=1, bias=False)
        self.shortcut = nn.Conv2d(c_in, c_out, 1, stride=2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv1(F.relu(self.bn1(x)))
        y = self.conv2(self.drop(F.relu(self.bn2(y))))
        return y + self.shortcut(x)


class Encoder(nn.Module):
    """ResNet-8 variational encoder: depth (B, 1, H, W) -> (mu, logvar), each (B, n_z)."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        self.input_pool = cfg.input_pool
        self.stem = nn.Conv2d(1, cfg.stem_channels, 5, stride=2, padding=2)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        blocks = []
        c = cfg.stem_channels
        for c_out in cfg.channels:
            blocks.append(ResBlock(c, c_out, cfg.dropout))
            c = c_out
        self.blocks = nn.Sequential(*blocks)
        self.bn_out = nn.BatchNorm2d(c)
        self.fc_mu = nn.Linear(c, cfg.n_z)
        self.fc_logvar = nn.Linear(c, cfg.n_z)
        self.reset_logvar()

    def reset_logvar(self) -> None:
        """Small posterior spread (sigma ~ 0.05): with sigma = 1 at init the sampled z is mostly
        noise, the head learns to ignore it and the posterior collapses to the prior."""
        with torch.no_grad():
            nn.init.kaiming_uniform_(self.fc_logvar.weight, a=5**0.5)
            self.fc_logvar.weight.mul_(0.1)
            self.fc_logvar.bias.fill_(-6.0)

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.input_pool > 1:  # min-pool = -maxpool(-x); ceil_mode keeps odd borders
            k = self.input_pool
            depth = -F.max_pool2d(-depth, k, stride=k, ceil_mode=True)
        x = self.blocks(self.pool(self.stem(depth)))
        x = F.relu(self.bn_out(x)).mean(dim=(2, 3))  # global average pooling: any resolution
        return self.fc_mu(x), self.fc_logvar(x)


class MuEncoder(nn.Module):
    """Inference wrapper (ONNX export): depth (1, 1, H, W) -> mu (1, n_z); z = mu at inference."""

    def __init__(self, encoder: Encoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return self.encoder(depth)[0]


class CoordinateHead(nn.Module):
    """g_theta(a, z) -> logit, structured exactly as :class:`HeadWeights`.

    W_1 [h_a; z] is computed as W_1a h_a + (W_1z z + b_1) with the z part once per image: the same
    maths as the concatenation, but P times cheaper in the z columns when P points share one image.
    """

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        self.n_lift = cfg.n_lift
        self.lift = nn.Linear(3, cfg.n_lift)
        widths = [cfg.n_lift + cfg.n_z, *cfg.hidden]
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.out = nn.Linear(widths[-1], 1)

    def forward(self, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """a (B, P, 3), z (B, n_z) -> logits (B, P)."""
        h_a = torch.tanh(self.lift(a))
        first = self.hidden[0]
        w_a, w_z = first.weight[:, : self.n_lift], first.weight[:, self.n_lift :]
        z_part = z @ w_z.T + first.bias  # (B, n_1), once per image
        h = torch.tanh(h_a @ w_a.T + z_part[:, None, :])
        for layer in self.hidden[1:]:
            h = torch.tanh(layer(h))
        return self.out(h)[..., 0]

    def head_weights(self) -> HeadWeights:
        def np64(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().double().numpy().copy()

        hw = HeadWeights(
            w_lift=np64(self.lift.weight),
            b_lift=np64(self.lift.bias),
            hidden_w=tuple(np64(layer.weight) for layer in self.hidden),
            hidden_b=tuple(np64(layer.bias) for layer in self.hidden),
            w_out=np64(self.out.weight),
            b_out=np64(self.out.bias),
        )
        hw.validate()
        return hw


class CollisionNet(nn.Module):
    """Encoder + head. ``forward`` samples z by reparameterization when ``sample`` else uses mu."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.head = CoordinateHead(cfg)

    def forward(
        self,
        depth: torch.Tensor,
        a: torch.Tensor,
        sample: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """depth (B, 1, H, W), a (B, P, 3) -> (logits (B, P), mu, logvar)."""
        mu, logvar = self.encoder(depth)
        z = mu
        if sample:
            eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
            z = mu + eps * torch.exp(0.5 * logvar)
        return self.head(a, z), mu, logvar

    def head_weights(self) -> HeadWeights:
        return self.head.head_weights()
