"""python -m tools.worlds make/show, and its bad-input handling."""
import pytest

from tools.worlds.__main__ import main
from tools.worlds.scenarios import SCENARIOS, build_scene, check_scene_task
from tools.worlds.scene import Scene


@pytest.mark.parametrize("name", SCENARIOS)
def test_make_writes_the_benchmark_world(tmp_path, name):
    """``make NAME --seed S`` writes the scene ``python -m tools.sim --scenario NAME --seed S`` flies."""
    out = tmp_path / f"{name}.yaml"
    assert main(["make", name, "--seed", "2", "--out", str(out)]) == 0
    s = Scene.load(out)
    assert len(s.obstacles) > 0 and s.start is not None and s.goal is not None
    check_scene_task(s)
    assert s.to_dict() == Scene.from_dict(build_scene(name, 2).to_dict()).to_dict()


def test_show_writes_png(tmp_path):
    out = tmp_path / "c.yaml"
    assert main(["make", "corridor", "--out", str(out)]) == 0
    png = tmp_path / "c.png"
    cam = tmp_path / "cam.yaml"
    cam.write_text("width: 64\nheight: 36\n")
    assert main(["show", str(out), "--out", str(png), "--camera", str(cam)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_bad_inputs_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("obstacles: [{type: box, center: [0, 0, 0]}]\n")
    cases = [
        (["show", str(bad), "--out", str(tmp_path / "x.png")], "half_extents"),
        (["show", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "x.png")], "cannot read"),
        (["make", "maze", "--out", str(tmp_path / "m.yaml")], "unknown world"),
        (["make", "wall", "--out", str(tmp_path / "no" / "dir" / "m.yaml")], "cannot write"),
    ]
    for argv, word in cases:
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and word in err and "\n" not in err
