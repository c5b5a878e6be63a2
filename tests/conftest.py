"""Fixtures shared by several test modules."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Built in a child process: torch's ONNX export segfaulted inside the test process under some
# test orders (after casadi/acados and onnxruntime were loaded there); a clean interpreter makes
# the same bytes (seeded) and keeps the suite alive.
_BUILD_TINY = """
import sys, torch
from colpred_daemon.geometry import CameraModel
from colpred_daemon.perception.model_file import save_model
from colpred_daemon.perception.network import CollisionNet, NetworkConfig
torch.manual_seed(0)
torch.set_num_threads(1)
net = CollisionNet(NetworkConfig(n_z=16, channels=(8, 8, 8), stem_channels=8,
                                 hidden=(16,), input_pool=2)).eval()
save_model(net, sys.argv[1], CameraModel(), 0.25, 0.05)
"""


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """A random-weight model directory for the 480x270 camera (exercises loading only)."""
    path = tmp_path_factory.mktemp("model") / "tiny"
    done = subprocess.run([sys.executable, "-c", _BUILD_TINY, str(path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"building the tiny model failed: {done.stderr[-2000:]}"
    return path
