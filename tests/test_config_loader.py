"""The typed YAML loader: defaults, type checks, unknown keys, errors naming file and key."""
from dataclasses import dataclass
from typing import Literal

import pytest

from colpred_daemon.config import CameraConfig, ConfigError, load_file, load_section


@dataclass(frozen=True)
class Inner:
    rate_hz: float = 100.0
    mode: Literal["a", "b"] = "a"


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    count: int = 1
    inner: Inner = Inner()
    vec: tuple[float, float, float] = (0.0, 0.0, 0.0)


def test_defaults_and_values():
    cfg = load_section(Outer, {"count": 3, "inner": {"rate_hz": 50}, "vec": [1, 2, 3]})
    assert cfg.count == 3 and cfg.inner.rate_hz == 50.0 and cfg.inner.mode == "a"
    assert cfg.vec == (1.0, 2.0, 3.0) and cfg.name == "x"


@pytest.mark.parametrize(
    "data,key,fragment",
    [
        ({"count": "three"}, "count", "expected an integer"),
        ({"count": True}, "count", "expected an integer"),
        ({"inner": {"mode": "c"}}, "inner.mode", "one of 'a', 'b'"),
        ({"inner": {"rate": 1}}, "inner.rate", "unknown key"),
        ({"vec": [1, 2]}, "vec", "3 items"),
        ({"inner": {"rate_hz": float("nan")}}, "inner.rate_hz", "finite"),
        ({"inner": 5}, "inner", "mapping"),
    ],
)
def test_errors_name_file_and_key(data, key, fragment):
    with pytest.raises(ConfigError) as ei:
        load_section(Outer, data, file="m.yaml")
    msg = str(ei.value)
    assert msg.startswith(f"m.yaml: {key}: ") and fragment in msg
    assert "\n" not in msg


def test_camera_validation_and_file(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text("width: 480\nheight: 270\nalpha_h: 2.0\n")
    with pytest.raises(ConfigError) as ei:
        load_file(CameraConfig, p)
    assert "alpha_h" in str(ei.value) and str(p) in str(ei.value)
    p.write_text("width: 480\nheight: [\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_file(CameraConfig, p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_file(CameraConfig, tmp_path / "missing.yaml")


def test_shipped_camera_config_is_the_papers_d455():
    cam = load_file(CameraConfig, "config/camera.yaml").model()
    assert (cam.width, cam.height, cam.alpha_h, cam.alpha_v, cam.d_max) == (480, 270, 0.785, 0.442, 5.0)
