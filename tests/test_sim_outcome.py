"""Collision truth from exact geometry, goal detection, Wilson intervals, scenarios and their checks."""
from __future__ import annotations

import numpy as np
import pytest

from colpred_daemon.geometry import Pose
from tools.sim.outcome import COLLISION, LMF_RADIUS, SUCCESS, OutcomeMonitor, wilson_interval
from tools.sim.scenarios import SCENARIOS, build_scene, check_scene_task, solvable
from tools.worlds.clearance import clearance
from tools.worlds.scene import Box, Cylinder, Scene

PILLAR = Scene((Cylinder([5.0, 0.0, 1.5], 0.3, 1.5, "z"),), Pose(np.array([0.0, 0, 1.5]), np.array([1.0, 0, 0, 0])),
               np.array([10.0, 0.0, 1.5]))


def test_lmf_radius():
    assert LMF_RADIUS == pytest.approx(0.43 / 2)


def test_collision_at_exact_contact_distance():
    mon = OutcomeMonitor(PILLAR, PILLAR.goal, batch=1)
    # surface of the pillar at x = 4.7; the drone sphere touches when the centre is at 4.7 - 0.215
    assert mon.add(0.0, [4.7 - 0.216, 0.0, 1.5]) is None
    v = mon.add(0.1, [4.7 - 0.214, 0.0, 1.5])
    assert v is not None and v.outcome == COLLISION and v.t == 0.1
    # sideways pass with 1 mm to spare is not a collision
    mon2 = OutcomeMonitor(PILLAR, PILLAR.goal, batch=1)
    assert mon2.add(0.0, [5.0, 0.3 + LMF_RADIUS + 1e-3, 1.5]) is None
    assert mon2.min_clearance == pytest.approx(1e-3, abs=1e-9)


def test_ground_is_an_obstacle():
    mon = OutcomeMonitor(PILLAR, PILLAR.goal, batch=1)
    assert mon.add(0.0, [0.0, 0.0, 0.2]).outcome == COLLISION


def test_batched_check_reports_first_event():
    mon = OutcomeMonitor(PILLAR, PILLAR.goal, batch=5)
    xs = [4.0, 4.3, 4.5, 4.6, 4.9]  # collides from the third sample (4.5 > 4.485)
    out = [mon.add(i * 0.01, [x, 0.0, 1.5]) for i, x in enumerate(xs)]
    assert out[:4] == [None] * 4
    assert out[4].outcome == COLLISION and out[4].index == 2 and out[4].t == pytest.approx(0.02)


def test_success_within_goal_radius():
    mon = OutcomeMonitor(PILLAR, PILLAR.goal, goal_radius=0.5, batch=1)
    assert mon.add(0.0, [9.4, 0.0, 1.5]) is None
    assert mon.add(0.1, [9.6, 0.1, 1.5]).outcome == SUCCESS


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(95, 100)
    assert lo == pytest.approx(0.8882, abs=1e-3) and hi == pytest.approx(0.9785, abs=1e-3)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    assert wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenarios_are_seeded_valid_and_solvable(name):
    a, b, c = build_scene(name, 3), build_scene(name, 3), build_scene(name, 4)
    assert a.to_dict() == b.to_dict()
    assert a.to_dict() != c.to_dict()
    check_scene_task(a)
    assert solvable(a)
    assert a.name == name


def test_corridor_blocks_the_straight_line():
    """The worlds are not trivial: the straight segment start -> goal hits a pillar."""
    for seed in range(5):
        sc = build_scene("corridor", seed)
        s = np.linspace(0, 1, 400)[:, None]
        seg = sc.start.p + s * (sc.goal - sc.start.p)
        assert clearance(sc, seg).min() < LMF_RADIUS


def test_wall_scenario_goal_15m_behind_a_wall():
    sc = build_scene("wall", 0)
    assert np.linalg.norm(sc.goal - sc.start.p) == pytest.approx(15.0)
    seg = sc.start.p + np.linspace(0, 1, 400)[:, None] * (sc.goal - sc.start.p)
    assert clearance(sc, seg).min() < 0  # the wall is across the straight path


def test_bad_tasks_rejected():
    inside = Scene(PILLAR.obstacles, PILLAR.start, np.array([5.0, 0.1, 1.5]))
    with pytest.raises(ValueError, match="goal .* in collision: inside an obstacle"):
        check_scene_task(inside)
    start_hit = Scene(PILLAR.obstacles, Pose(np.array([4.6, 0, 1.5]), np.array([1.0, 0, 0, 0])), PILLAR.goal)
    with pytest.raises(ValueError, match="start .* in collision"):
        check_scene_task(start_hit)
    with pytest.raises(ValueError, match="needs a start pose and a goal"):
        check_scene_task(Scene((Box([1, 1, 1], [0.5, 0.5, 0.5]),)))
    with pytest.raises(ValueError, match="unknown scenario 'moon'"):
        build_scene("moon", 0)


def test_scene_file(tmp_path):
    f = tmp_path / "w.yaml"
    PILLAR.save(f)
    sc = build_scene("ignored", 0, scene_file=f)
    assert sc.to_dict() == PILLAR.to_dict()
    bad = tmp_path / "bad.yaml"
    bad.write_text("obstacles: [{type: cone}]\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        build_scene("x", 0, scene_file=bad)
