"""tools.evaluate: JSON and table format (P1 and P2 side by side), slice plots, bad inputs."""
import json

import pytest
import torch

from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.network import NetworkConfig
from tools.evaluate.__main__ import main as eval_main
from tools.train.synthetic import write_synthetic_h5
from tools.train.trainer import TrainConfig, train

torch.set_num_threads(1)
CAM = CameraModel(width=80, height=48)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("e")
    data = write_synthetic_h5(d / "train.h5", 6, CAM, seed=0)
    test = write_synthetic_h5(d / "test.h5", 5, CAM, seed=1)
    net = NetworkConfig(n_z=16, n_lift=8, hidden=(16, 16, 16), channels=(8, 16, 16), stem_channels=8)
    cfg = TrainConfig(data=str(data), out=str(d / "m"), epochs=1, points_per_image=256, batch=3, workers=0,
                      threads=1, max_val_images=1, val_points_per_image=256, net=net)
    train(cfg, log=lambda m: None)
    return d / "m", test


def test_eval_json_table_and_plots(trained, tmp_path, capsys):
    model, test = trained
    js, plots = tmp_path / "metrics.json", tmp_path / "plots"
    rc = eval_main(["--model", str(model), "--data", str(test), "--json", str(js), "--plots", str(plots),
                    "--points-per-image", "300", "--n-plots", "2", "--threads", "1", "--card"])
    assert rc == 0
    r = json.loads(js.read_text())
    assert r["n_images"] == 5 and r["threshold"] == 0.5
    for p in ("P1", "P2"):
        for c in ("accuracy", "precision", "recall"):
            v = r["protocols"][p][c]
            assert set(v) == {"mean", "std", "n_images"}
            assert 0.0 <= v["mean"] <= 1.0 or v["n_images"] == 0
        assert 0.0 < r["protocols"][p]["collision_fraction"] < 1.0
    assert isinstance(r["meets_paper_P1"], bool)
    assert r["onnx_vs_torch_max_abs_z"] < 1e-4
    assert sorted(p.name for p in plots.glob("*.png")) == ["slice_00000.png", "slice_00001.png"]
    out = capsys.readouterr().out
    assert "Accuracy" in out and "Paper, simulated images" in out
    assert "P1: points as training" in out and "P2: frustum only" in out
    card = (model / "MODEL_CARD.md").read_text()
    assert "## Evaluation" in card and "## Training" in card and "P2: frustum only" in card


def test_eval_bad_inputs(trained, tmp_path, capsys):
    model, test = trained
    other = write_synthetic_h5(tmp_path / "other.h5", 2, CameraModel(width=64, height=48))
    assert eval_main(["--model", str(model), "--data", str(other)]) == 2
    assert eval_main(["--model", str(tmp_path / "nomodel"), "--data", str(test)]) == 2
    assert eval_main(["--model", str(model), "--data", str(tmp_path / "none.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("error: ") for e in err)
    assert "another camera" in err[0]
