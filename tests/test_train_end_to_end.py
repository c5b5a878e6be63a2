"""A tiny end-to-end training run on synthetic images: the loss drops, checkpoints, resume, CLI errors."""
import json

import pytest
import torch

from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.model_file import load_model
from colpred_daemon.perception.network import NetworkConfig
from tools.train.__main__ import main as train_main
from tools.train.synthetic import write_synthetic_h5
from tools.train.trainer import TrainConfig, train

torch.set_num_threads(1)
CAM = CameraModel(width=80, height=48)
SMALL_NET = NetworkConfig(n_z=16, n_lift=8, hidden=(16, 16, 16), channels=(8, 16, 16), stem_channels=8, dropout=0.0)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_synthetic_h5(tmp_path_factory.mktemp("d") / "tiny.h5", 10, CAM, seed=0)


def _cfg(data, out, **kw):
    base = dict(data=str(data), out=str(out), epochs=4, points_per_image=512, batch=4, seed=0, lr=1e-2,
                workers=0, threads=1, val_fraction=0.2, max_val_images=2, val_points_per_image=512, net=SMALL_NET)
    base.update(kw)
    return TrainConfig(**base)


def test_training_lowers_loss_and_writes_model(data, tmp_path):
    out = tmp_path / "m"
    summary = train(_cfg(data, out), log=lambda m: None)
    hist = json.loads((out / "history.json").read_text())["epochs"]
    assert len(hist) == 4 and summary["train_images"] == 8 and summary["val_images"] == 2
    assert hist[-1]["train"]["bce"] < 0.9 * hist[0]["train"]["bce"]
    assert hist[-1]["val"]["loss"] < hist[0]["val"]["loss"]
    for f in ("model.json", "weights.pt", "encoder.onnx", "checkpoint.pt", "loss_curve.png"):
        assert (out / f).is_file(), f
    m = load_model(out, expected_camera=CAM)
    assert m.n_z == 16 and m.drone_radius == 0.25 and m.meta["training"]["epochs_done"] == 4


def test_seeded_and_resume(data, tmp_path):
    a = train(_cfg(data, tmp_path / "a", epochs=2), log=lambda m: None)
    b = train(_cfg(data, tmp_path / "b", epochs=2), log=lambda m: None)
    assert a["last_val"] == b["last_val"]  # same seed, same result
    wa = torch.load(tmp_path / "a" / "weights.pt", weights_only=True)
    wb = torch.load(tmp_path / "b" / "weights.pt", weights_only=True)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    logs = []
    r = train(_cfg(data, tmp_path / "a", epochs=3, resume=True), log=logs.append)
    assert any("resumed" in line for line in logs) and r["epochs_done"] == 3


def test_time_budget_stops_with_checkpoint(data, tmp_path):
    s = train(_cfg(data, tmp_path / "t", epochs=50, time_budget_min=1e-4), log=lambda m: None)
    assert s["epochs_done"] == 1 and (tmp_path / "t" / "checkpoint.pt").is_file()


def test_cli_bad_inputs(data, tmp_path, capsys):
    import h5py

    assert train_main(["--data", str(tmp_path / "none.h5"), "--out", str(tmp_path / "o")]) == 2
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.create_dataset("depth", data=[[[0]]])
    assert train_main(["--data", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert train_main(["--data", str(data), "--out", str(tmp_path / "o"), "--epochs", "0"]) == 2
    assert train_main(["--data", str(data), "--out", str(tmp_path / "o2"), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(e.startswith("error: ") for e in err)
    assert "no 'collision' array" in err[1]


def test_init_from_fine_tunes_an_existing_model(data, tmp_path):
    base = tmp_path / "base"
    train(_cfg(data, base, epochs=2), log=lambda m: None)
    logs = []
    ft = train(_cfg(data, tmp_path / "ft", epochs=1, lr=1e-9, init_from=str(base)), log=logs.append)
    assert any("initialized from" in line for line in logs)
    w0 = torch.load(base / "weights.pt", weights_only=True)
    w1 = torch.load(tmp_path / "ft" / "weights.pt", weights_only=True)
    # lr ~ 0: the fine-tuned weights are the base model's, not a fresh initialization
    # (BatchNorm running statistics move in train mode whatever the lr: not compared)
    keys = [k for k in w0 if "running_" not in k and "num_batches" not in k]
    assert max(float((w0[k].float() - w1[k].float()).abs().max()) for k in keys) < 1e-5
    assert ft["epochs_done"] == 1
    with pytest.raises(ValueError, match="architecture"):
        train(_cfg(data, tmp_path / "x", epochs=1, init_from=str(base),
                  net=NetworkConfig(n_z=8, n_lift=8, hidden=(16, 16, 16), channels=(8, 16, 16),
                                    stem_channels=8, dropout=0.0)), log=lambda m: None)
    with pytest.raises(ValueError, match="exclude"):
        train(_cfg(data, tmp_path / "y", init_from=str(base), resume=True), log=lambda m: None)
