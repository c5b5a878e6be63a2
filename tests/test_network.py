"""ResNet-8 VAE encoder + coordinate head: shapes, determinism, head maths and export."""
import numpy as np
import pytest
import torch

from colpred_daemon.perception.network import CollisionNet, CoordinateHead, NetworkConfig

torch.set_num_threads(1)


def _net(seed=0, **kw):
    torch.manual_seed(seed)
    return CollisionNet(NetworkConfig(**kw)).eval()


@pytest.mark.parametrize("hw, pool", [((54, 96), 1), ((270, 480), 1), ((33, 41), 1), ((33, 41), 2), ((270, 480), 2)])
def test_shapes_any_resolution(hw, pool):
    net = _net(input_pool=pool)
    depth = torch.rand(2, 1, *hw)
    a = torch.rand(2, 7, 3)
    logits, mu, logvar = net(depth, a)
    assert logits.shape == (2, 7)
    assert mu.shape == (2, 128) and logvar.shape == (2, 128)


def test_architecture_is_resnet8():
    net = _net()
    convs = [m for m in net.encoder.modules() if isinstance(m, torch.nn.Conv2d)]
    # stem + 3 blocks x (2 convs + 1x1 shortcut): 7 3x3/5x5 weight layers + 3 shortcuts = ResNet-8 with FC
    assert [c.kernel_size for c in convs if c.kernel_size != (1, 1)] == [(5, 5)] + [(3, 3)] * 6
    assert [c.out_channels for c in convs if c.kernel_size == (1, 1)] == [32, 64, 128]
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.encoder.modules())
    assert any(isinstance(m, (torch.nn.Dropout, torch.nn.Dropout2d)) for m in net.encoder.modules())
    n_params = sum(p.numel() for p in net.parameters())
    assert n_params * 4 < 20e6  # weights <= 20 MB


def test_deterministic_for_seed_and_eval():
    a, b = _net(3), _net(3)
    depth = torch.rand(1, 1, 54, 96, generator=torch.Generator().manual_seed(1))
    pts = torch.rand(1, 5, 3, generator=torch.Generator().manual_seed(2))
    la, mua, _ = a(depth, pts)
    lb, mub, _ = b(depth, pts)
    assert torch.equal(la, lb) and torch.equal(mua, mub)
    assert torch.equal(a(depth, pts)[0], la)  # eval mode: no dropout, z = mu
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    s1 = a(depth, pts, sample=True, generator=g1)[0]
    s2 = a(depth, pts, sample=True, generator=g2)[0]
    assert torch.equal(s1, s2) and not torch.equal(s1, la)  # reparameterization only when sampling


def test_head_split_first_layer_equals_concatenation():
    torch.manual_seed(0)
    cfg = NetworkConfig(n_z=16, n_lift=8, hidden=(12, 10, 9))
    head = CoordinateHead(cfg).double()
    a = torch.randn(3, 11, 3, dtype=torch.float64)
    z = torch.randn(3, 16, dtype=torch.float64)
    got = head(a, z)
    # reference: literal concatenation [h_a; z] through the first layer
    h = torch.cat([torch.tanh(head.lift(a)), z[:, None, :].expand(3, 11, 16)], dim=-1)
    for layer in head.hidden:
        h = torch.tanh(layer(h))
    ref = head.out(h)[..., 0]
    assert torch.allclose(got, ref, atol=1e-12)


def test_head_weights_export_matches_torch():
    net = _net(1, n_z=32, n_lift=16, hidden=(24, 20, 16))
    hw = net.head_weights()
    assert hw.n_lift == 16 and hw.n_z == 32
    assert [w.shape for w in hw.hidden_w] == [(24, 48), (20, 24), (16, 20)]
    a = np.random.default_rng(0).uniform(-1.2, 1.2, (50, 3))
    z = np.random.default_rng(1).normal(size=32)
    with torch.no_grad():
        ref = net.head(torch.tensor(a[None], dtype=torch.float32), torch.tensor(z[None], dtype=torch.float32))[0]
    assert np.allclose(hw.logit(a, z), ref.numpy(), atol=1e-5)


@pytest.mark.parametrize(
    "kw", [dict(hidden=(64, 256, 64)), dict(hidden=()), dict(n_z=0), dict(dropout=1.0), dict(channels=(32, -1))]
)
def test_bad_config_rejected(kw):
    with pytest.raises(ValueError):
        NetworkConfig(**kw).validate()


def test_min_pool_keeps_nearest_obstacle():
    net = _net(input_pool=2)
    depth = torch.ones(1, 1, 5, 7)
    depth[0, 0, 4, 6] = 0.2  # a one-pixel near obstacle in the odd border row/column
    pooled = -torch.nn.functional.max_pool2d(-depth, 2, stride=2, ceil_mode=True)
    assert pooled.shape == (1, 1, 3, 4) and pooled.min().item() == pytest.approx(0.2)
    assert net(depth, torch.zeros(1, 1, 3))[0].shape == (1, 1)


def test_config_dict_round_trip():
    cfg = NetworkConfig(n_z=64, hidden=(32, 32, 16), dropout=0.2, input_pool=2)
    assert NetworkConfig.from_dict(cfg.to_dict()) == cfg
