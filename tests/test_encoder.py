"""Encoder inference (onnxruntime): matches the torch network; provider selection; bad inputs."""
import numpy as np
import pytest
import torch

from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.encoder import (PROVIDER, Encoder, available_providers,
                                               provider_list, resolve_device)
from colpred_daemon.perception.model_file import ModelError, load_model, save_model
from colpred_daemon.perception.network import CollisionNet, NetworkConfig

torch.set_num_threads(1)
CAM = CameraModel(width=96, height=54)
ORT = available_providers()  # as this onnxruntime build reports them
GPU = PROVIDER["cuda"] in ORT


@pytest.fixture(scope="module", params=[1, 2], ids=["full-res", "min-pool-2"])
def model(tmp_path_factory, request):
    torch.manual_seed(0)
    net = CollisionNet(NetworkConfig(n_z=32, input_pool=request.param)).eval()
    path = tmp_path_factory.mktemp("m") / "model"
    save_model(net, path, CAM, 0.2, 0.05)
    return net, load_model(path)


@pytest.mark.parametrize("device", ["cpu", "auto"])
def test_encoder_matches_torch(model, device):
    net, m = model
    enc = Encoder.from_model(m, device=device, threads=1)
    depth = np.random.default_rng(0).uniform(0, 1, (54, 96)).astype(np.float32)
    z = enc.encode(depth)
    with torch.no_grad():
        ref = net.encoder(torch.from_numpy(depth)[None, None])[0][0].numpy()
    assert z.shape == (32,) and z.dtype == np.float32
    assert np.abs(z - ref).max() < 1e-4
    assert np.array_equal(enc.encode(depth), z)  # deterministic
    assert enc.backend == ("onnxruntime-cuda" if device == "auto" and GPU else "onnxruntime-cpu")


def test_device_resolution_from_the_provider_list():
    cpu_only = ["CPUExecutionProvider"]
    gpu = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert resolve_device("auto", cpu_only) == "cpu"
    assert resolve_device("auto", gpu) == "cuda"
    assert resolve_device("tensorrt", gpu) == "tensorrt"
    with pytest.raises(ModelError, match="'tensorrt' needs onnxruntime's TensorrtExecutionProvider"
                       ".*offers CPUExecutionProvider"):
        resolve_device("tensorrt", cpu_only)
    assert resolve_device("cuda", cpu_only, fallback=True) == "cpu"
    with pytest.raises(ModelError, match="one of auto, cpu, cuda, tensorrt, got 'gpu'"):
        resolve_device("gpu", gpu)
    trt = provider_list("tensorrt")
    assert trt[0][0] == "TensorrtExecutionProvider" and trt[0][1]["trt_engine_cache_enable"]
    assert trt[1:] == ["CUDAExecutionProvider", "CPUExecutionProvider"]


@pytest.mark.skipif(GPU, reason="checks the CPU-only onnxruntime build")
def test_missing_gpu_provider_is_one_line_or_cpu_fallback(model):
    m = model[1]
    for dev in ("cuda", "tensorrt"):
        with pytest.raises(ModelError, match=f"offers {', '.join(ORT)}") as e:
            Encoder.from_model(m, device=dev)
        assert "\n" not in str(e.value)
        assert Encoder.from_model(m, device=dev, fallback=True).backend == "onnxruntime-cpu"
    # a provider listed but not starting (CUDA libraries missing): onnxruntime drops it silently
    with pytest.raises(ModelError, match="could not start CUDAExecutionProvider"):
        Encoder.from_model(m, device="cuda", available=["CUDAExecutionProvider", *ORT])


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
    enc = Encoder.from_model(model[1], device="cpu", threads=1)
    with pytest.raises(ValueError, match=match):
        enc.encode(bad)
