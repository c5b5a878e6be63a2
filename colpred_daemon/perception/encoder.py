"""Inference of the image encoder: depth image -> z = mu (the latent the NMPC's head consumes).

Backends: ``"onnxruntime"`` on CPU (the model's ``encoder.onnx``; measured faster than torch eager
on the 2-core CPU, see docs/benchmarks.md), ``"torch"`` (eager, CPU or CUDA). ``device="auto"``
picks torch on CUDA when a GPU is present, onnxruntime on CPU otherwise.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .model_file import LoadedModel, ModelError

BACKENDS = ("auto", "cpu", "onnxruntime", "torch", "torch-cpu", "cuda")


def check_depth(depth: Any, shape: tuple[int, int]) -> np.ndarray:
    """Validate one normalized depth image; return it as a C-contiguous float32 array."""
    if not isinstance(depth, np.ndarray):
        raise ValueError(f"depth image must be a numpy array, got {type(depth).__name__}")
    if depth.dtype != np.float32:
        raise ValueError(f"depth image must be float32, got {depth.dtype}")
    if depth.shape != shape:
        raise ValueError(f"depth image must have shape {shape} (H, W), got {depth.shape}")
    if not np.all(np.isfinite(depth)):
        raise ValueError("depth image contains NaN or inf")
    lo, hi = float(depth.min()), float(depth.max())
    if lo < 0.0 or hi > 1.0 + 1e-6:
        raise ValueError(f"depth image must be normalized to [0, 1], got range [{lo:.3g}, {hi:.3g}]")
    return np.ascontiguousarray(depth)


class Encoder:
    """``encode(depth (H, W) float32) -> z (n_z,) float32``; ``backend`` names what runs it."""

    def __init__(self, model: LoadedModel, backend: str, runner: Any) -> None:
        self.model = model
        self.backend = backend
        self.shape = model.camera.shape
        self.n_z = model.n_z
        self._run = runner

    @staticmethod
    def from_model(model: LoadedModel, device: str = "auto", threads: int | None = None) -> "Encoder":
        if device not in BACKENDS:
            raise ValueError(f"encoder device must be one of {', '.join(BACKENDS)}, got {device!r}")
        if device == "auto":
            device = "cuda" if _cuda_available() else "onnxruntime"
        if device == "cpu":
            device = "onnxruntime"
        if device == "onnxruntime":
            return Encoder(model, "onnxruntime-cpu", _onnx_runner(model, threads))
        if device == "cuda" and not _cuda_available():
            raise ValueError("encoder device 'cuda' requested but no CUDA device is available")
        dev = "cuda" if device == "cuda" else "cpu"
        return Encoder(model, f"torch-{dev}", _torch_runner(model, dev, threads))

    def encode(self, depth: np.ndarray) -> np.ndarray:
        x = check_depth(depth, self.shape)
        z = np.asarray(self._run(x[None, None]), dtype=np.float32).reshape(-1)
        if z.shape != (self.n_z,):
            raise ModelError(f"{self.model.path}: encoder returned {z.shape}, expected ({self.n_z},)")
        return z


def _cuda_available() -> bool:
    try:
        import torch

        return bool(torch.cuda.is_available())
    except ImportError:
        return False


def _onnx_runner(model: LoadedModel, threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # One thread by default: on the shared 2-core CPU a second thread gave no p50 gain and a
    # worse p99 (docs/benchmarks.md), and the NMPC needs the other core. No busy-wait spinning.
    opts.intra_op_num_threads = int(threads) if threads else 1
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        sess = ort.InferenceSession(str(model.onnx_path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types for bad files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ModelError(f"{model.onnx_path}: cannot load ONNX encoder ({msg})") from None
    (inp,) = sess.get_inputs()
    want = [1, 1, *model.camera.shape]
    if list(inp.shape) != want:
        raise ModelError(f"{model.onnx_path}: input shape {inp.shape} != {want} of the model camera")
    name = inp.name

    def run(x: np.ndarray) -> np.ndarray:
        return sess.run(None, {name: x})[0]

    return run


def _torch_runner(model: LoadedModel, dev: str, threads: int | None):
    import torch

    if threads:
        torch.set_num_threads(int(threads))
    enc = model.network().encoder.to(dev).eval()

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            mu, _ = enc(torch.from_numpy(x).to(dev))
        return mu.cpu().numpy()

    return run
