"""Model directory: save/load round trip, head export equality, one-line errors."""
import json

import numpy as np
import pytest
import torch

from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.model_file import ModelError, load_model, save_model
from colpred_daemon.perception.network import CollisionNet, NetworkConfig

torch.set_num_threads(1)
CAM = CameraModel(width=96, height=54)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    torch.manual_seed(0)
    net = CollisionNet(NetworkConfig(n_z=32, n_lift=16, hidden=(32, 32, 32))).eval()
    with torch.no_grad():  # move BN stats away from defaults so the round trip checks them
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    path = tmp_path_factory.mktemp("m") / "model"
    save_model(net, path, CAM, drone_radius=0.25, safe_radius=0.05, training={"note": "test"})
    return net, path


def test_round_trip(saved):
    net, path = saved
    m = load_model(path, expected_camera=CAM)
    assert m.camera == CAM and m.n_z == 32 and m.drone_radius == 0.25 and m.safe_radius == 0.05
    assert m.arch["hidden"] == [32, 32, 32]
    depth = torch.rand(1, 1, 54, 96, generator=torch.Generator().manual_seed(0))
    a = np.random.default_rng(0).uniform(-1.3, 1.3, (200, 3))
    with torch.no_grad():
        mu, _ = net.encoder(depth)
        ref = net.head(torch.tensor(a[None], dtype=torch.float32), mu)[0].numpy()
        mu2, _ = m.network().encoder(depth)
    assert torch.equal(mu, mu2)
    # HeadWeights (the NMPC's view) equals the torch head to 1e-5
    assert np.abs(m.head.logit(a, mu[0].numpy()) - ref).max() < 1e-5
    assert (path / "weights.pt").stat().st_size < 20e6


FILES = ("model.json", "weights.pt", "encoder.onnx", "head.npz")


def _copy(path, d, skip=()):
    d.mkdir()
    for f in FILES:
        if f not in skip:
            (d / f).write_bytes((path / f).read_bytes())
    return d


def test_missing_file(saved, tmp_path):
    _, path = saved
    for name in ("model.json", "encoder.onnx", "head.npz"):
        d = _copy(path, tmp_path / name, skip=(name,))
        with pytest.raises(ModelError, match=f"missing {name}") as e:
            load_model(d)
        assert "\n" not in str(e.value)
    # weights.pt is for the offline tools only: the daemon's load does not need it
    assert load_model(_copy(path, tmp_path / "no-pt", skip=("weights.pt",))).n_z == 32


def test_head_npz_is_the_torch_head_and_the_converter_rewrites_it(saved, tmp_path):
    from colpred_daemon.perception.model_file import convert_model_dir

    net, path = saved
    ref = net.head_weights()
    d = _copy(path, tmp_path / "old", skip=("head.npz",))
    with pytest.raises(ModelError, match="python -m tools.convert_model"):
        load_model(d)
    convert_model_dir(d)
    for m in (load_model(path), load_model(d)):
        for a, b in zip((m.head.w_lift, m.head.b_lift, *m.head.hidden_w, *m.head.hidden_b,
                         m.head.w_out, m.head.b_out),
                        (ref.w_lift, ref.b_lift, *ref.hidden_w, *ref.hidden_b, ref.w_out,
                         ref.b_out)):
            assert a.dtype == np.float64 and np.array_equal(a, b)


def test_not_a_directory(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "nope")


def test_camera_mismatch(saved):
    _, path = saved
    with pytest.raises(ModelError, match="another camera: width 96") as e:
        load_model(path, expected_camera=CameraModel())
    assert "\n" not in str(e.value)
    with pytest.raises(ModelError, match="alpha_h"):
        load_model(path, expected_camera=CameraModel(width=96, height=54, alpha_h=0.7))


def test_corrupt_files(saved, tmp_path):
    _, path = saved
    d = _copy(path, tmp_path / "bad")
    (d / "head.npz").write_bytes((path / "head.npz").read_bytes()[:100])  # truncated
    with pytest.raises(ModelError, match="head.npz: not a head file") as e:
        load_model(d)
    assert "\n" not in str(e.value)
    (d / "head.npz").write_bytes((path / "head.npz").read_bytes())
    (d / "weights.pt").write_bytes(b"garbage")
    with pytest.raises(ModelError, match="cannot load weights"):
        load_model(d).network()
    (d / "model.json").write_text("{not json")
    with pytest.raises(ModelError, match="unreadable JSON"):
        load_model(d)
    meta = json.loads((path / "model.json").read_text())
    meta["arch"]["hidden"] = [64, 64, 64]  # does not match the stored tensors
    (d / "model.json").write_text(json.dumps(meta))
    (d / "weights.pt").write_bytes((path / "weights.pt").read_bytes())
    with pytest.raises(ModelError, match="head has hidden = \\[32, 32, 32\\], model.json says") as e:
        load_model(d)
    assert "\n" not in str(e.value)


def test_shipped_default_model():
    """models/default loads for the project's camera config, with a head and ONNX encoder that agree."""
    from pathlib import Path

    from colpred_daemon.config import CameraConfig
    from colpred_daemon.perception.encoder import Encoder

    path = Path(__file__).resolve().parents[1] / "models" / "default"
    if not (path / "model.json").is_file():
        pytest.skip("models/default not shipped yet")
    m = load_model(path, expected_camera=CameraConfig().model())
    assert (path / "MODEL_CARD.md").is_file()
    assert sum(f.stat().st_size for f in path.iterdir() if f.is_file()) < 20e6
    depth = np.random.default_rng(0).uniform(0.2, 1.0, m.camera.shape).astype(np.float32)
    z = Encoder.from_model(m, device="cpu", threads=1).encode(depth)
    net = m.network()
    with torch.no_grad():
        mu, _ = net.encoder(torch.from_numpy(depth)[None, None])
    assert np.abs(z - mu[0].numpy()).max() < 1e-4
    a = np.random.default_rng(1).uniform(-1.2, 1.2, (64, 3))
    # The head weights in float64 (as the NMPC uses them) against torch in float64: exact up to
    # rounding (in float32 the logits of +-20 differ by ~1e-5 from rounding alone).
    with torch.no_grad():
        ref = net.double().head(torch.tensor(a[None], dtype=torch.float64), mu.double())[0].numpy()
    assert np.abs(m.head.logit(a, mu[0].numpy().astype(np.float64)) - ref).max() < 1e-9
