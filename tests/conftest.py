"""Fixtures shared by several test modules."""
import pytest

from colpred_daemon.geometry import CameraModel


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """A random-weight model directory for the 480x270 camera (exercises loading only)."""
    import torch

    from colpred_daemon.perception.model_file import save_model
    from colpred_daemon.perception.network import CollisionNet, NetworkConfig

    torch.manual_seed(0)
    torch.set_num_threads(1)
    net = CollisionNet(NetworkConfig(n_z=16, channels=(8, 8, 8), stem_channels=8,
                                     hidden=(16,), input_pool=2)).eval()
    path = tmp_path_factory.mktemp("model") / "tiny"
    save_model(net, path, CameraModel(), 0.25, 0.05)
    return path
