"""Seeded world generators: the clutter training distribution and the closed-loop worlds."""
import math

import numpy as np
import pytest

from tools.worlds.clearance import clearance
from tools.worlds.generators import (
    ClutterParams, CorridorParams, ForestParams, clutter_sample, clutter_scene, corridor, forest,
    make_world, wall,
)
from tools.worlds.scene import Box, Cylinder, Sphere, Wall


def test_clutter_composition_matches_paper():
    s = clutter_scene(np.random.default_rng(0))
    kinds = [type(o) for o in s.obstacles]
    assert kinds.count(Wall) == 4
    pillars = [o for o in s.obstacles if isinstance(o, Cylinder) and isinstance(o.axis, str) and o.axis == "z"
               and math.isclose(o.half_length, 1.5)]
    assert len(pillars) >= 2
    objects = [o for o in s.obstacles if isinstance(o, (Box, Sphere, Cylinder))]
    assert len(objects) == 20 + 2
    # Random orientations: boxes are not all axis aligned.
    boxes = [o for o in s.obstacles if isinstance(o, Box)]
    assert any(abs(b.quat[0]) < 0.99 for b in boxes)


def test_clutter_camera_pose_is_free_and_moderately_level():
    p = ClutterParams()
    for i in range(20):
        scene, pose = clutter_sample(np.random.default_rng([7, i]), p, 0.25)
        assert clearance(scene, pose.p[None])[0] > 0.25 + p.camera_margin
        assert abs(pose.p[0]) <= 2.5 - p.camera_wall_margin + 1e-9
        axis = pose.rot @ [0, 0, 1]  # optical axis in W
        assert abs(math.asin(axis[2])) <= p.max_pitch + 1e-9
        assert abs(np.linalg.det(pose.rot) - 1) < 1e-9


def test_clutter_is_deterministic():
    a, pa = clutter_sample(np.random.default_rng([1, 3]))
    b, pb = clutter_sample(np.random.default_rng([1, 3]))
    assert a.to_dict() == b.to_dict() and np.array_equal(pa.as_array(), pb.as_array())
    c, _ = clutter_sample(np.random.default_rng([1, 4]))
    assert a.to_dict() != c.to_dict()


def test_clutter_params_validation():
    with pytest.raises(ValueError):
        ClutterParams(n_objects=-1).validate()
    with pytest.raises(ValueError):
        ClutterParams(object_kinds=("cone",)).validate()
    with pytest.raises(ValueError):
        ClutterParams(object_size=(1.0, 0.5)).validate()


def test_corridor_is_fig3_like():
    s = corridor(np.random.default_rng(0))
    walls = [o for o in s.obstacles if isinstance(o, Wall)]
    assert len(walls) == 2
    gap = abs(walls[0].start[1] - walls[1].start[1]) - walls[0].thickness
    assert math.isclose(gap, CorridorParams().width)
    pillars = [o for o in s.obstacles if isinstance(o, Cylinder)]
    assert len(pillars) == CorridorParams().n_pillars
    assert any(abs(p.center[1]) < 0.2 + 1e-9 for p in pillars)  # one on the straight line
    assert s.goal[0] > CorridorParams().length and s.start.p[0] < 0


def test_wall_world_goal_behind_wall():
    s = wall(np.random.default_rng(1))
    assert np.allclose(s.goal, [15.0, 0.0, 1.5])
    w = [o for o in s.obstacles if isinstance(o, Wall)][0]
    assert w.start[1] < 0 < w.end[1]  # blocks the straight line
    # The straight segment from start to goal crosses the wall.
    seg = np.linspace(s.start.p, s.goal, 400)
    assert clearance(s, seg).min() < 0


def test_forest_density():
    prm = ForestParams(density=0.1, min_gap=0.3)
    n = [len(forest(np.random.default_rng(k), prm).obstacles) for k in range(5)]
    area = (prm.length - 4) * 2 * prm.half_width
    assert abs(np.mean(n) - prm.density * area) < 0.25 * prm.density * area
    s = forest(np.random.default_rng(0), prm)
    assert all(isinstance(o, Cylinder) and o.axis == "z" for o in s.obstacles)


@pytest.mark.parametrize("name", ["corridor", "wall", "forest"])
def test_make_world_seeded_with_free_endpoints(name):
    a, b = make_world(name, 3), make_world(name, 3)
    assert a.to_dict() == b.to_dict()
    pts = np.array([a.start.p, a.goal])
    assert np.all(clearance(a, pts) > 0.6)


def test_make_world_unknown():
    with pytest.raises(ValueError, match="unknown world"):
        make_world("maze", 0)
