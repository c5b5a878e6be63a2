"""Encoder inference: onnxruntime and torch agree with the network; bad inputs are refused."""
import numpy as np
import pytest
import torch

from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.encoder import Encoder
from colpred_daemon.perception.model_file import load_model, save_model
from colpred_daemon.perception.network import CollisionNet, NetworkConfig

torch.set_num_threads(1)
CAM = CameraModel(width=96, height=54)


@pytest.fixture(scope="module", params=[1, 2], ids=["full-res", "min-pool-2"])
def model(tmp_path_factory, request):
    torch.manual_seed(0)
    net = CollisionNet(NetworkConfig(n_z=32, input_pool=request.param)).eval()
    path = tmp_path_factory.mktemp("m") / "model"
    save_model(net, path, CAM, 0.2, 0.05)
    return net, load_model(path)


@pytest.mark.parametrize("device", ["onnxruntime", "torch-cpu", "auto"])
def test_backends_match_torch(model, device):
    net, m = model
    enc = Encoder.from_model(m, device=device, threads=1)
    depth = np.random.default_rng(0).uniform(0, 1, (54, 96)).astype(np.float32)
    z = enc.encode(depth)
    with torch.no_grad():
        ref = net.encoder(torch.from_numpy(depth)[None, None])[0][0].numpy()
    assert z.shape == (32,) and z.dtype == np.float32
    assert np.abs(z - ref).max() < 1e-4
    assert np.array_equal(enc.encode(depth), z)  # deterministic
    if device == "auto" and not torch.cuda.is_available():
        assert enc.backend == "onnxruntime-cpu"


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((54, 95), np.float32), "shape"),
        (np.zeros((1, 54, 96), np.float32), "shape"),
        (np.zeros((54, 96), np.float64), "float32"),
        (np.full((54, 96), np.nan, np.float32), "NaN"),
        (np.full((54, 96), 2.0, np.float32), "normalized"),
        ([[0.0]], "numpy array"),
    ],
)
def test_bad_inputs(model, bad, match):
    enc = Encoder.from_model(model[1], device="onnxruntime", threads=1)
    with pytest.raises(ValueError, match=match):
        enc.encode(bad)


def test_bad_device(model):
    with pytest.raises(ValueError, match="device"):
        Encoder.from_model(model[1], device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA"):
            Encoder.from_model(model[1], device="cuda")
