"""The model directory: ``model.json`` + ``encoder.onnx`` + ``head.npz`` (+ ``weights.pt``,
``MODEL_CARD.md``).

``model.json`` holds the format version, the architecture (:class:`NetworkConfig` fields), the
camera the model was trained for, the drone and safe radii used for labels, and a training summary.
``encoder.onnx`` is the depth -> mu encoder for onnxruntime (fixed input shape 1x1xHxW of that
camera); ``head.npz`` the head's weights (:func:`~.head.save_head`). Those three are all the daemon
reads, so it runs without torch. ``weights.pt`` is the torch ``state_dict`` of
:class:`CollisionNet`, for the offline tools (fine-tuning, evaluation); ``python -m
tools.convert_model DIR`` writes ``head.npz`` into a model directory saved before it existed.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..geometry import CameraModel
from .head import HeadWeights, load_head, save_head

FORMAT = "colpred-model/1"
MODEL_JSON = "model.json"
WEIGHTS = "weights.pt"
ONNX = "encoder.onnx"
CARD = "MODEL_CARD.md"
HEAD = "head.npz"
REQUIRED = (MODEL_JSON, ONNX, HEAD)  # what the daemon needs; weights.pt only for the tools


class ModelError(ValueError):
    """A model directory that cannot be used; the message is one line naming the problem."""


@dataclass(frozen=True)
class LoadedModel:
    path: Path
    camera: CameraModel
    arch: dict[str, Any]
    head: HeadWeights
    n_z: int
    drone_radius: float = 0.0
    safe_radius: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def onnx_path(self) -> Path:
        return self.path / ONNX

    @property
    def weights_path(self) -> Path:
        return self.path / WEIGHTS

    @property
    def head_path(self) -> Path:
        return self.path / HEAD

    def network(self):  # -> CollisionNet (torch import kept lazy for light callers)
        """Rebuild the torch network with the stored weights, in eval mode on CPU."""
        return _build_network(self.path, self.arch)


def _camera_mismatch(trained: CameraModel, expected: CameraModel) -> str | None:
    for name in ("width", "height", "alpha_h", "alpha_v", "d_max"):
        a, b = getattr(trained, name), getattr(expected, name)
        if (a != b) if isinstance(a, int) else not math.isclose(a, b, rel_tol=0, abs_tol=1e-6):
            return f"{name} {a} (model) != {b} (config)"
    return None


def read_meta(path: Path | str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_dir():
        raise ModelError(f"{path}: model directory not found")
    for name in REQUIRED:
        if not (path / name).is_file():
            hint = (" (saved before head.npz existed: python -m tools.convert_model "
                    f"{path})") if name == HEAD and (path / WEIGHTS).is_file() else ""
            raise ModelError(f"{path}: missing {name}{hint}")
    try:
        meta = json.loads((path / MODEL_JSON).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ModelError(f"{path / MODEL_JSON}: unreadable JSON ({e})".replace("\n", " ")) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelError(f"{path / MODEL_JSON}: not a {FORMAT} file")
    for key in ("arch", "camera"):
        if not isinstance(meta.get(key), dict):
            raise ModelError(f"{path / MODEL_JSON}: missing '{key}'")
    return meta


def _build_network(path: Path, arch: dict[str, Any]):
    import torch

    from .network import CollisionNet, NetworkConfig

    try:
        net = CollisionNet(NetworkConfig.from_dict(arch))
    except (ValueError, TypeError, KeyError) as e:
        raise ModelError(f"{path / MODEL_JSON}: bad arch ({e})") from None
    try:
        state = torch.load(path / WEIGHTS, map_location="cpu", weights_only=True)
        net.load_state_dict(state)
    except Exception as e:  # torch raises many types for corrupt or mismatched files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ModelError(f"{path / WEIGHTS}: cannot load weights ({msg})") from None
    return net.eval()


def load_model(path: Path | str, expected_camera: CameraModel | None = None) -> LoadedModel:
    """Load and check a model directory; raise :class:`ModelError` (one line) on any problem."""
    path = Path(path)
    meta = read_meta(path)
    try:
        camera = CameraModel.from_dict(meta["camera"])
    except (KeyError, TypeError, ValueError) as e:
        raise ModelError(f"{path / MODEL_JSON}: bad camera ({e})") from None
    if expected_camera is not None:
        why = _camera_mismatch(camera, expected_camera)
        if why:
            raise ModelError(f"{path}: model was trained for another camera: {why}")
    try:
        head = load_head(path / HEAD)
    except ValueError as e:
        raise ModelError(f"{path / HEAD}: {e}") from None
    arch = meta["arch"]
    widths = [int(w.shape[0]) for w in head.hidden_w]
    for key, got in (("n_z", head.n_z), ("n_lift", head.n_lift), ("hidden", widths)):
        if key in arch and (list(arch[key]) if key == "hidden" else arch[key]) != got:
            raise ModelError(f"{path / HEAD}: head has {key} = {got}, model.json says {arch[key]}")
    return LoadedModel(
        path=path,
        camera=camera,
        arch=dict(meta["arch"]),
        head=head,
        n_z=int(head.n_z),
        drone_radius=float(meta.get("drone_radius", 0.0)),
        safe_radius=float(meta.get("safe_radius", 0.0)),
        meta=meta,
    )


def export_onnx(net, camera: CameraModel, out: Path) -> None:
    """Write the depth -> mu encoder as ONNX with the camera's fixed input shape."""
    import warnings

    import torch

    from .network import MuEncoder

    wrapper = MuEncoder(net.encoder).eval()
    dummy = torch.zeros(1, 1, camera.height, camera.width)
    # The TorchScript exporter needs no onnxscript and gives a plain static-shape graph.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            wrapper,
            (dummy,),
            str(out),
            input_names=["depth"],
            output_names=["mu"],
            opset_version=17,
            dynamo=False,
        )


def save_model(
    net,
    path: Path | str,
    camera: CameraModel,
    drone_radius: float,
    safe_radius: float,
    training: dict[str, Any] | None = None,
    card: str | None = None,
) -> Path:
    """Write model.json, weights.pt, encoder.onnx, head.npz (and MODEL_CARD.md if given)."""
    import torch

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    was_device = next(net.parameters()).device
    net_cpu = net.to("cpu")
    meta = {
        "format": FORMAT,
        "arch": net_cpu.cfg.to_dict(),
        "camera": camera.to_dict(),
        "drone_radius": float(drone_radius),
        "safe_radius": float(safe_radius),
        "input": "depth float32 (H, W) normalized by d_max, 1 = no return; points normalized (eq. 6)",
        "training": training or {},
    }
    # Write to temporaries then rename, so a crash never leaves a half-written model.
    tmp_w = path / (WEIGHTS + ".tmp")
    torch.save(net_cpu.state_dict(), tmp_w)
    tmp_o = path / (ONNX + ".tmp")
    export_onnx(net_cpu, camera, tmp_o)
    tmp_h = path / (HEAD + ".tmp")
    save_head(net_cpu.head_weights(), tmp_h)
    tmp_w.replace(path / WEIGHTS)
    tmp_o.replace(path / ONNX)
    tmp_h.replace(path / HEAD)
    (path / MODEL_JSON).write_text(json.dumps(meta, indent=2) + "\n")
    if card is not None:
        (path / CARD).write_text(card)
    net.to(was_device)
    return path


def convert_model_dir(path: Path | str) -> Path:
    """Write ``head.npz`` from ``weights.pt`` (needs torch); returns the file written."""
    path = Path(path)
    if not (path / WEIGHTS).is_file():
        raise ModelError(f"{path}: missing {WEIGHTS}")
    meta = json.loads((path / MODEL_JSON).read_text()) if (path / MODEL_JSON).is_file() else None
    if not isinstance(meta, dict) or not isinstance(meta.get("arch"), dict):
        raise ModelError(f"{path / MODEL_JSON}: missing or without 'arch'")
    net = _build_network(path, meta["arch"])
    try:
        head = net.head_weights()
    except ValueError as e:
        raise ModelError(f"{path / WEIGHTS}: bad head ({e})") from None
    save_head(head, path / HEAD)
    return path / HEAD
