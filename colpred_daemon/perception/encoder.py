"""Inference of the image encoder: depth image -> z = mu (the latent the NMPC's head consumes).

The model's ``encoder.onnx`` runs through onnxruntime; no torch. ``device`` picks the execution
provider: ``cpu``, ``cuda`` (CUDAExecutionProvider), ``tensorrt`` (TensorrtExecutionProvider, its
engine cached under ``${XDG_CACHE_HOME:-~/.cache}/colpred-daemon/tensorrt``, CUDA then CPU as
onnxruntime's own fallbacks for unsupported nodes) or ``auto`` (CUDA when this onnxruntime offers
it, else CPU). The GPU providers come with the ``onnxruntime-gpu`` wheel. A requested provider
that is missing is a :class:`ModelError` naming what onnxruntime has, unless ``fallback`` is set
(then CPU, logged).
"""
from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .model_file import LoadedModel, ModelError

DEVICES = ("auto", "cpu", "cuda", "tensorrt")
PROVIDER = {"cpu": "CPUExecutionProvider", "cuda": "CUDAExecutionProvider",
            "tensorrt": "TensorrtExecutionProvider"}

log = logging.getLogger("colpred.encoder")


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


def available_providers() -> list[str]:
    """The execution providers this onnxruntime build offers, as it reports them."""
    import onnxruntime as ort

    return list(ort.get_available_providers())


def resolve_device(device: str, available: list[str], fallback: bool = False) -> str:
    """``model.device`` -> the device to run on, given onnxruntime's provider list."""
    if device not in DEVICES:
        raise ModelError(f"encoder device must be one of {', '.join(DEVICES)}, got {device!r}")
    if device == "auto":
        return "cuda" if PROVIDER["cuda"] in available else "cpu"
    if PROVIDER[device] in available:
        return device
    msg = (f"model.device {device!r} needs onnxruntime's {PROVIDER[device]}, but this onnxruntime "
           f"offers {', '.join(available) or 'none'} (install onnxruntime-gpu with CUDA/TensorRT)")
    if not fallback:
        raise ModelError(msg)
    log.warning("event=encoder_fallback detail=%r", msg + "; running on CPU")
    return "cpu"


def provider_list(device: str, cache_dir: Path | None = None) -> list[Any]:
    """onnxruntime ``providers=`` for a resolved device (most preferred first)."""
    if device == "cpu":
        return [PROVIDER["cpu"]]
    if device == "cuda":
        return [PROVIDER["cuda"], PROVIDER["cpu"]]
    cache = cache_dir or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / \
        "colpred-daemon" / "tensorrt"
    cache.mkdir(parents=True, exist_ok=True)
    return [(PROVIDER["tensorrt"], {"trt_engine_cache_enable": True,
                                    "trt_engine_cache_path": str(cache)}),
            PROVIDER["cuda"], PROVIDER["cpu"]]


class Encoder:
    """``encode(depth (H, W) float32) -> z (n_z,) float32``; ``backend`` names what runs it."""

    def __init__(self, model: LoadedModel, backend: str, runner: Callable[[np.ndarray], Any]) -> None:
        self.model = model
        self.backend = backend
        self.shape = model.camera.shape
        self.n_z = model.n_z
        self._run = runner

    @staticmethod
    def from_model(model: LoadedModel, device: str = "auto", threads: int | None = None,
                   fallback: bool = False, available: list[str] | None = None) -> "Encoder":
        """``available`` overrides onnxruntime's provider list (tests of the selection)."""
        have = available_providers() if available is None else available
        dev = resolve_device(device, have, fallback)
        runner, used = _onnx_runner(model, provider_list(dev), threads)
        if dev != "cpu" and used[0] != PROVIDER[dev]:
            # onnxruntime drops a provider it cannot initialise (CUDA libraries missing) silently
            msg = (f"model.device {dev!r}: onnxruntime could not start {PROVIDER[dev]} "
                   f"(session runs on {', '.join(used)}); check the CUDA/TensorRT libraries")
            if not fallback:
                raise ModelError(msg)
            log.warning("event=encoder_fallback detail=%r", msg)
            dev = "cpu"
        return Encoder(model, f"onnxruntime-{dev}", runner)

    def encode(self, depth: np.ndarray) -> np.ndarray:
        x = check_depth(depth, self.shape)
        z = np.asarray(self._run(x[None, None]), dtype=np.float32).reshape(-1)
        if z.shape != (self.n_z,):
            raise ModelError(f"{self.model.path}: encoder returned {z.shape}, expected ({self.n_z},)")
        return z


def open_session(onnx_path: Path, providers: list[Any], threads: int | None = None) -> Any:
    """An onnxruntime session on ``onnx_path``; ModelError (one line) for a broken file."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # One thread by default: on the shared 2-core CPU a second thread gave no p50 gain and a
    # worse p99 (docs/benchmarks.md), and the NMPC needs the other core. No busy-wait spinning.
    opts.intra_op_num_threads = int(threads) if threads else 1
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3  # provider fallbacks are reported by us, in one line
    try:
        with warnings.catch_warnings():  # a dropped provider is reported by from_model instead
            warnings.simplefilter("ignore", UserWarning)
            return ort.InferenceSession(str(onnx_path), opts, providers=providers)
    except Exception as e:  # onnxruntime raises its own exception types for bad files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ModelError(f"{onnx_path}: cannot load ONNX encoder ({msg})") from None


def check_session(model: LoadedModel, sess: Any) -> str:
    """Input shape of the model camera, output (1, n_z); returns the input's name."""
    inputs, outputs = sess.get_inputs(), sess.get_outputs()
    if len(inputs) != 1 or len(outputs) < 1:
        raise ModelError(f"{model.onnx_path}: expected one input and an output, got "
                         f"{len(inputs)} and {len(outputs)}")
    want = [1, 1, *model.camera.shape]
    if list(inputs[0].shape) != want:
        raise ModelError(f"{model.onnx_path}: input shape {inputs[0].shape} != {want} of the model "
                         "camera")
    if list(outputs[0].shape) != [1, model.n_z]:
        raise ModelError(f"{model.onnx_path}: output shape {outputs[0].shape} != [1, {model.n_z}] "
                         "(the head's n_z)")
    return str(inputs[0].name)


def _onnx_runner(model: LoadedModel, providers: list[Any], threads: int | None):
    sess = open_session(model.onnx_path, providers, threads)
    name = check_session(model, sess)

    def run(x: np.ndarray) -> np.ndarray:
        return sess.run(None, {name: x})[0]

    return run, list(sess.get_providers())
