"""Scene model (YAML round trip, validation) and the exact clearance query."""
import math

import numpy as np
import pytest

from colpred_daemon.geometry import Pose, quat_from_euler
from tools.worlds.clearance import clearance
from tools.worlds.scene import Box, Cylinder, Scene, Sphere, Wall


def _scene() -> Scene:
    return Scene(
        (Box([1, 2, 3], [0.5, 0.2, 0.1], quat_from_euler(0.1, 0.2, 0.3)),
         Cylinder([0, 0, 1], 0.3, 1.0, "z"), Cylinder([5, 0, 1], 0.2, 0.5, [1.0, 1.0, 0.0]),
         Sphere([2, -2, 1], 0.4), Wall([0, 3], [4, 3], 0.0, 2.5, 0.2)),
        Pose(np.array([0.0, -1.0, 1.5]), quat_from_euler(0, 0, 0.5)), np.array([10.0, 0.0, 1.5]), "test",
    )


def test_yaml_round_trip(tmp_path):
    s = _scene()
    s.save(tmp_path / "s.yaml")
    t = Scene.load(tmp_path / "s.yaml")
    assert t.to_dict() == s.to_dict()
    a, b = s.primitives(), t.primitives()
    for k in ("kind", "center", "rot", "params"):
        assert np.allclose(getattr(a, k), getattr(b, k))
    pts = np.random.default_rng(0).uniform(-3, 6, size=(200, 3))
    assert np.allclose(clearance(s, pts), clearance(t, pts))


def test_start_yaw_form(tmp_path):
    (tmp_path / "s.yaml").write_text("obstacles: []\nstart: {position: [1, 2, 3], yaw: 1.0}\ngoal: [4, 5, 6]\n")
    s = Scene.load(tmp_path / "s.yaml")
    assert np.allclose(s.start.p, [1, 2, 3]) and np.allclose(s.goal, [4, 5, 6])
    assert np.allclose(s.start.rot @ [1, 0, 0], [math.cos(1.0), math.sin(1.0), 0])


@pytest.mark.parametrize("text, word", [
    ("obstacles: [{type: cone, center: [0, 0, 0]}]", "type"),
    ("obstacles: [{type: box, center: [0, 0], half_extents: [1, 1, 1]}]", "center"),
    ("obstacles: [{type: box, center: [0, 0, 0], half_extents: [1, -1, 1]}]", "half_extents"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: 0}]", "radius"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: 1, colour: red}]", "colour"),
    ("obstacles: [{type: sphere, center: [0, 0, 0]}]", "missing"),
    ("obstacles: [{type: box, center: [0,0,0], half_extents: [1,1,1], quat: [1, 1, 0, 0]}]", "unit"),
    ("obstacles: [{type: cylinder, center: [0,0,0], radius: 1, half_length: 1, axis: w}]", "axis"),
    ("obstacles: [{type: wall, start: [0, 0], end: [0, 0]}]", "differ"),
    ("obstacles: {a: 1}", "list"),
    ("colour: red", "unknown"),
    ("start: {position: [0, 0]}", "start position"),
    ("goal: [1, 2, nan]", "goal"),
    ("[1, 2", "YAML"),
    ("- 1\n- 2", "mapping"),
])
def test_invalid_scene_files(tmp_path, text, word):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ValueError) as e:
        Scene.load(f)
    msg = str(e.value)
    assert str(f) in msg and word in msg and "\n" not in msg


def test_missing_scene_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        Scene.load(tmp_path / "nope.yaml")


def test_box_clearance_exact():
    s = Scene((Box([0, 0, 0], [1.0, 2.0, 3.0]),))
    pts = np.array([[2.0, 0, 0], [0, 3.5, 0], [0, 0, -4.0], [2.0, 3.0, 0], [2.0, 3.0, 4.0], [0.5, 0, 0], [0, 0, 0]])
    want = [1.0, 1.5, 1.0, math.sqrt(2), math.sqrt(3), -0.5, -1.0]
    assert np.allclose(clearance(s, pts), want)


def test_rotated_box_clearance_matches_local_frame():
    q = quat_from_euler(0.3, -0.4, 1.1)
    c = np.array([1.0, -2.0, 0.5])
    s = Scene((Box(c, [0.5, 0.2, 0.3], q),))
    local = np.array([[1.5, 0.0, 0.0], [0.5, 0.2, 1.3], [0.0, 0.0, 0.0]])
    world = Pose(c, q).transform(local)
    assert np.allclose(clearance(s, world), [1.0, 1.0, -0.2])


def test_cylinder_and_sphere_clearance_exact():
    s = Scene((Cylinder([0, 0, 0], 0.5, 1.0, "z"),))
    pts = np.array([[2.0, 0, 0], [0, 0, 3.0], [1.5, 0, 2.0], [0.2, 0, 0], [0, 0, 0.9]])
    assert np.allclose(clearance(s, pts), [1.5, 2.0, math.sqrt(2), -0.3, -0.1])
    h = Scene((Cylinder([0, 0, 0], 0.5, 1.0, "x"),))
    assert np.allclose(clearance(h, np.array([[0, 2.0, 0], [3.0, 0, 0]])), [1.5, 2.0])
    sp = Scene((Sphere([1, 1, 1], 0.5),))
    assert np.allclose(clearance(sp, np.array([[1, 1, 3.0], [1, 1, 1.0]])), [1.5, -0.5])


def test_union_is_min_and_empty_is_inf():
    s = Scene((Sphere([0, 0, 0], 1.0), Sphere([5, 0, 0], 1.0)))
    assert np.allclose(clearance(s, np.array([[2.0, 0, 0], [3.5, 0, 0]])), [1.0, 0.5])
    assert np.isinf(clearance(Scene(), np.zeros((2, 3)))).all()


def test_wall_is_a_box():
    w = Wall([0, 0], [4, 0], 0.0, 2.0, 0.2)
    s = Scene((w,))
    assert np.allclose(clearance(s, np.array([[2.0, 1.1, 1.0], [2.0, 0.0, 3.0], [5.0, 0.0, 1.0]])), [1.0, 1.0, 1.0])
