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


# -- extends: ---------------------------------------------------------------------------------------
def _files(tmp_path, **texts):
    for name, text in texts.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    return tmp_path


def test_extends_reads_the_base_first_and_merges_section_by_section(tmp_path):
    from colpred_daemon.config import load_layered, read_yaml_layers

    d = _files(tmp_path, **{
        "base/a.yaml": "s: {name: a, inner: {rate_hz: 10, mode: b}, vec: [1, 2, 3]}\nt: {name: t}\n",
        "base/b.yaml": "extends: a.yaml\ns: {count: 2, inner: {rate_hz: 20}}\n",
        "c.yaml": "extends: base/b.yaml\ns: {count: 3, vec: [4, 5, 6]}\n"})
    layers = read_yaml_layers(d / "c.yaml")
    assert [p.name for p, _ in layers] == ["a.yaml", "b.yaml", "c.yaml"]  # relative to each file
    assert all("extends" not in data for _, data in layers)
    cfg = load_layered(Outer, layers, "s")
    # s: name from a, count from c over b's; a key's value replaced whole, a list or a mapping
    # (b's inner without a's mode); t only in a: kept
    assert cfg == Outer(name="a", count=3, inner=Inner(rate_hz=20.0, mode="a"), vec=(4.0, 5.0, 6.0))
    assert load_layered(Outer, layers, "t") == Outer(name="t")
    assert load_layered(Outer, layers, "absent") == Outer()


@pytest.mark.parametrize("text,fragment", [
    ("extends: 5\n", "expected the path of a base file (a string"),
    ("extends: ''\n", "expected the path of a base file (a string"),
    ("extends: nowhere.yaml\n", "expected an existing file"),
    ("extends: c.yaml\n", "cycle"),        # itself
    ("extends: ./b.yaml\n", "cycle"),      # b -> c -> b, named another way
])
def test_extends_errors_name_the_file_the_key_and_what_was_expected(tmp_path, text, fragment):
    from colpred_daemon.config import read_yaml_layers

    d = _files(tmp_path, **{"b.yaml": "extends: c.yaml\n", "c.yaml": text})
    top = d / ("b.yaml" if "b.yaml" in text else "c.yaml")
    with pytest.raises(ConfigError) as ei:
        read_yaml_layers(top)
    msg = str(ei.value)
    assert msg.startswith(f"{d / 'c.yaml'}: extends: ") and fragment in msg and "\n" not in msg, msg


def test_a_bad_value_of_a_base_is_reported_against_the_base(tmp_path):
    from colpred_daemon.config import load_layered, read_yaml_layers

    d = _files(tmp_path, **{"a.yaml": "s: {count: three, inner: {rate_hz: 1}}\n",
                            "b.yaml": "extends: a.yaml\ns: {inner: {mode: c}}\n"})
    layers = read_yaml_layers(d / "b.yaml")
    with pytest.raises(ConfigError) as ei:
        load_layered(Outer, layers, "s")
    assert ei.value.file == str(d / "a.yaml") and ei.value.key == "s.count"
    assert f"(read through the extends of {d / 'b.yaml'})" in str(ei.value)
    (d / "a.yaml").write_text("s: {count: 2}\n")
    with pytest.raises(ConfigError) as ei:  # the child's own bad value: the child
        load_layered(Outer, read_yaml_layers(d / "b.yaml"), "s")
    assert ei.value.file == str(d / "b.yaml") and ei.value.key == "s.inner.mode"
    (d / "b.yaml").write_text("extends: a.yaml\ns: 5\n")
    with pytest.raises(ConfigError, match=r"b\.yaml: s: expected a mapping, got 5"):
        load_layered(Outer, read_yaml_layers(d / "b.yaml"), "s")


def test_one_merge_serves_mission_overrides_and_extends():
    # mission overrides merge all the way down; `extends:` one level inside each section (a
    # nested mapping or a list of the later file replaces the earlier one's whole)
    from colpred_daemon.config.loader import merge_mappings, merge_sections

    base = {"nmpc": {"w": [1, 2], "inner": {"a": 1, "b": 2}, "k": 1}, "top": 1}
    over = {"nmpc": {"inner": {"b": 3}, "w": [9]}, "top": {"now": "a mapping"}}
    deep = merge_mappings(base, over)
    assert deep == {"nmpc": {"w": [9], "inner": {"a": 1, "b": 3}, "k": 1},
                    "top": {"now": "a mapping"}}
    assert merge_sections([base, over]) == {"nmpc": {"w": [9], "inner": {"b": 3}, "k": 1},
                                            "top": {"now": "a mapping"}}
    assert base["nmpc"]["inner"] == {"a": 1, "b": 2}  # the inputs are left as they were
