"""Seeded world generators: the clutter training distribution and the closed-loop benchmark worlds."""
import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.worlds.clearance import clearance
from tools.worlds.generators import ClutterParams, clutter_sample, clutter_scene
from tools.worlds.scenarios import (
    DETOUR_SCENARIOS, BehindWallParams, WindowParams, behind_wall, dead_end, window,
    LMF_RADIUS, SCENARIOS, CorridorParams, ForestParams, WallParams, check_scene_task, corridor, forest,
    make_world, solvable, wall,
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
    prm = CorridorParams()
    assert (prm.length, prm.n_pillars, prm.min_gap) == (14.0, 7, 0.9)
    s = corridor(np.random.default_rng(0))
    walls = [o for o in s.obstacles if isinstance(o, Wall)]
    assert len(walls) == 2
    gap = abs(walls[0].start[1] - walls[1].start[1]) - walls[0].thickness
    assert math.isclose(gap, prm.width)
    pillars = [o for o in s.obstacles if isinstance(o, Cylinder)]
    assert len(pillars) == prm.n_pillars + 1  # the one on the centre line and n_pillars more
    assert any(abs(p.center[1]) <= 0.15 + 1e-9 for p in pillars)  # one on the straight line
    for i, a in enumerate(pillars):  # no slit narrower than min_gap, between pillars or to a wall
        assert prm.width / 2 - abs(a.center[1]) - a.radius >= prm.min_gap - 1e-9
        for b in pillars[i + 1:]:
            assert np.hypot(*(a.center[:2] - b.center[:2])) - a.radius - b.radius >= prm.min_gap - 1e-9
    assert s.goal[0] > prm.length and s.start.p[0] < 0


def test_wall_world_goal_behind_wall():
    s = wall(np.random.default_rng(1))
    assert np.allclose(s.goal, [WallParams().distance, 0.0, 1.5]) and np.allclose(s.goal, [15.0, 0.0, 1.5])
    w = [o for o in s.obstacles if isinstance(o, Wall)][0]
    assert w.start[0] == w.end[0] == WallParams().wall_x
    assert w.start[1] < 0 < w.end[1]  # blocks the straight line
    assert len(s.obstacles) == 1 + WallParams().n_obstacles
    # The straight segment from start to goal crosses the wall.
    seg = np.linspace(s.start.p, s.goal, 400)
    assert clearance(s, seg).min() < 0


def test_forest_density():
    assert ForestParams().min_gap == 0.9
    prm = ForestParams(density=0.1, min_gap=0.3)
    n = [len(forest(np.random.default_rng(k), prm).obstacles) for k in range(5)]
    area = (prm.length - 4) * 2 * prm.half_width
    assert abs(np.mean(n) - prm.density * area) < 0.25 * prm.density * area
    s = forest(np.random.default_rng(0), prm)
    assert all(isinstance(o, Cylinder) and o.axis == "z" for o in s.obstacles)


@pytest.mark.parametrize("name", SCENARIOS)
def test_make_world_is_the_simulators_world(name):
    """make_world (python -m tools.worlds make) gives exactly the scene tools.sim flies."""
    from tools.sim.scenarios import build_scene

    a, b = make_world(name, 3), make_world(name, 3)
    assert a.to_dict() == b.to_dict() == build_scene(name, 3).to_dict()
    assert a.to_dict() != make_world(name, 4).to_dict()
    assert a.name == name
    check_scene_task(a)
    assert solvable(a)
    assert np.all(clearance(a, np.array([a.start.p, a.goal])) > LMF_RADIUS)


def test_make_world_params_and_unknown():
    short = make_world("forest", 2, ForestParams(length=10.0, density=0.05))
    assert np.allclose(short.goal, [10.0, 0.0, 1.5])
    with pytest.raises(ValueError, match="unknown world"):
        make_world("maze", 0)


def _round(v):
    if isinstance(v, float):
        return round(v, 6) + 0.0  # + 0.0: -0.0 -> 0.0
    if isinstance(v, (list, tuple)):
        return [_round(x) for x in v]
    if isinstance(v, dict):
        return {k: _round(x) for k, x in v.items()}
    return v


# sha256 (first 16 hex) of the scene (obstacles, start, goal) rounded to 1e-6, as of the merge of the
# two generator sets into tools.worlds.scenarios. The published closed-loop benchmark numbers were
# measured on these worlds: a change here is a change of the benchmark, not a refactoring.
PINNED_WORLDS = {
    ("corridor", 0): (10, "286b1862504986cd"),
    ("corridor", 5): (10, "d41ea67dab3caed0"),
    ("wall", 0): (5, "73d36650b3c2c3de"),
    ("wall", 5): (5, "2ec6c041fc817a13"),
    ("forest", 0): (14, "a36d2c3abedf5ba1"),
    ("forest", 5): (17, "868ea831bff68314"),
    ("clutter", 0): (62, "46408b4a7b813a77"),
    ("clutter", 5): (62, "a8e6afccee80a12e"),
}


@pytest.mark.parametrize("name,seed", sorted(PINNED_WORLDS))
def test_benchmark_worlds_unchanged(name, seed):
    scene = make_world(name, seed)
    digest = hashlib.sha256(json.dumps(_round(scene.to_dict()), sort_keys=True).encode()).hexdigest()[:16]
    assert (len(scene.obstacles), digest) == PINNED_WORLDS[name, seed]


def test_worlds_do_not_import_sim_and_share_the_drone_radius():
    from tools.sim import outcome, scenarios as sim_scenarios
    from tools.worlds import __main__ as cli, scenarios as worlds_scenarios

    assert outcome.LMF_RADIUS == LMF_RADIUS == pytest.approx(0.43 / 2)
    assert sim_scenarios.build_scene is worlds_scenarios.build_scene  # one home, re-exported
    assert tuple(cli.NAMES) == SCENARIOS == ("corridor", "wall", "forest", "clutter", "behind_wall",
                                             "window", "dead_end")
    code = ("import sys, tools.worlds.scenarios, tools.worlds.generators, tools.worlds.__main__; "
            "bad = [m for m in sys.modules if m.startswith('tools.sim')]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


# -- the detour worlds (issue 12) ----------------------------------------------------------------
@pytest.mark.parametrize("name", DETOUR_SCENARIOS)
def test_detour_worlds_block_the_line_vary_and_are_solvable(name):
    """Every seed: a free start and goal, a grid path around (solvable), the straight line blocked;
    sizes and offsets differ between seeds; the same seed gives the same scene bytes."""
    goals, sizes = set(), set()
    for seed in range(1000, 1006):
        s = make_world(name, seed)
        check_scene_task(s)
        assert solvable(s)
        line = np.linspace(s.start.p, s.goal, 200)
        assert clearance(s, line).min() < LMF_RADIUS  # the straight line needs a detour
        goals.add(round(float(s.goal[0]), 3))
        sizes.add(tuple(round(float(np.linalg.norm(o.end - o.start)), 3) for o in s.obstacles))
    assert len(goals) == 6 and len(sizes) == 6
    a = json.dumps(make_world(name, 1003).to_dict(), sort_keys=True).encode()
    b = json.dumps(make_world(name, 1003).to_dict(), sort_keys=True).encode()
    assert a == b


def test_detour_world_shapes():
    bw = behind_wall(np.random.default_rng(0))
    assert len(bw.obstacles) == 1 and bw.goal[0] > bw.obstacles[0].start[0]
    w = window(np.random.default_rng(0), WindowParams(near_edge=(1.0, 1.0), opening_width=(1.4, 1.4)))
    lo = min(w.obstacles[0].end[1], w.obstacles[1].start[1])
    hi = max(w.obstacles[0].end[1], w.obstacles[1].start[1])
    assert hi - lo == pytest.approx(1.4) and min(abs(lo), abs(hi)) == pytest.approx(1.0)
    d = dead_end(np.random.default_rng(0))
    assert len(d.obstacles) == 3  # back wall and two arms, open toward the start (x < back)
    back = d.obstacles[0]
    assert all(max(o.start[0], o.end[0]) <= back.start[0] + 1e-9 for o in d.obstacles[1:])
    # a wall that leaves no opening is not solvable: the check would reject it
    closed = window(np.random.default_rng(0), WindowParams(opening_width=(0.3, 0.3)))
    assert not solvable(closed)
