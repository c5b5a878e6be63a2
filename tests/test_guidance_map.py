"""The guidance layer's local map and its path (issue 12): occupancy.py and its use by the layer."""
import math
from dataclasses import replace

import numpy as np
import pytest

from colpred_daemon.control.guidance import DETOUR, Guidance, GuidanceConfig
from colpred_daemon.control.guidance.field import ray_samples
from colpred_daemon.control.guidance.occupancy import BLOCKED, FREE, UNKNOWN, OccupancyMap, plan
from colpred_daemon.geometry import quat_from_euler

from test_guidance import MOUNT, BoxField, stopped

Z = 1.5


def _look(m, field, cam, yaws_view, t=0.0):
    """Observe the field from ``cam`` with the camera turned to each of ``yaws_view``."""
    for yaw in yaws_view:
        field.set_view(yaw, cam)
        half = 0.85 * field.half_fov
        yaws = field_yaw(field) + np.linspace(-half, half, 49)
        ok, ds = ray_samples(field, np.asarray(cam, float), yaws, 0.4, 0.1, 3.0)
        m.observe(np.asarray(cam, float), yaws, ds, ok, t, 0.25)


def field_yaw(field):
    axis = field.view().rot[:, 2]
    return math.atan2(axis[1], axis[0])


def _label(m, x, y, t=0.0):
    r, c, _ = m.index(np.array([[x, y]]))
    return int(m.labels(t)[r[0], c[0]])


def test_observe_marks_free_up_to_the_wall_and_the_wall_without_holes():
    # the field is a clearance field: a wall's blocked band is as thick as the wall + 2 x the
    # clearance (0.8 m here), and what lies beyond it is hidden
    wall = BoxField([(2.0, 2.8, -6.0, 6.0)])
    m = OccupancyMap(0.2, 40.0, 60.0)
    cam = (0.0, 0.0, Z)
    _look(m, wall, cam, np.linspace(-1.2, 1.2, 9))
    assert _label(m, 1.0, 0.0) == FREE
    assert _label(m, 3.2, 0.0) == UNKNOWN  # hidden behind the wall
    # the wall's face is blocked all along what the rays reached (|y| <= ~2 m at 2 m)
    for y in np.arange(-1.8, 1.81, 0.1):
        r, c, _ = m.index(np.array([[2.05, y], [2.15, y], [2.25, y]]))
        assert (m.labels(0.0)[r, c] == BLOCKED).any(), y
    # and it fades back to unknown after forget_s
    assert _label(m, 2.1, 0.0, t=61.0) == UNKNOWN


def test_plan_goes_around_a_seen_wall_and_through_an_opening():
    m = OccupancyMap(0.2, 40.0, 60.0)
    # a wall across x = 2 with an opening 1.0 m wide at y in [1.5, 2.5]
    field = BoxField([(2.0, 2.8, -8.0, 1.5), (2.0, 2.8, 2.5, 8.0)])
    _look(m, field, (0.5, 0.0, Z), np.linspace(-1.2, 1.2, 9))
    goal = np.array([5.0, 0.0, Z])
    path = plan(m, np.array([0.5, 0.0]), goal, 0.0, 8.0, 0.3, 1.0, max_cells=200)
    assert path is not None and len(path) > 10
    crossing = [w for w in path if 1.9 <= w[0] <= 2.9]
    assert crossing and all(1.5 < w[1] < 2.5 for w in crossing)  # through the opening
    assert float(np.hypot(*(path[-1] - goal[:2]))) < 0.3


def test_plan_returns_none_when_walled_in():
    m = OccupancyMap(0.2, 20.0, 60.0)
    m.mark_free(np.array([[0.0, 0.0]]), 0.0)
    ring = np.array([[2.0 * math.cos(a), 2.0 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 400)])
    m.mark_blocked(ring, 0.0)
    assert plan(m, np.zeros(2), np.array([5.0, 0.0]), 0.0, 6.0, 0.3, 1.0) is None


def test_layer_leads_along_the_path_around_a_wall():
    # a wide wall 1.5 m ahead blocks every ray in view, yet the map's path goes around its end
    # in view (y = -0.9; unknown space beyond it is optimistic), not toward its hidden far end
    field = BoxField([(1.6, 2.4, -0.9, 6.0)])
    g = Guidance(stopped(), field, MOUNT)
    p = np.array([0.0, 0.0, Z])
    ref = None
    for k in range(5):
        field.set_view(0.0)  # a new image each tick (the first plan lands 0.1 s after asked)
        ref = g.update(0.1 * k, p, quat_from_euler(0.0, 0.0, 0.0), np.zeros(3),
                       np.array([5.0, 0.0, Z]), 1.5)
    assert ref.mode == DETOUR and ref.yaw_rate is None
    assert ref.goal[1] < -0.3  # toward the end it saw
    assert ref.goal[2] == Z


def test_with_the_path_far_off_the_heading_it_turns_in_place_toward_it():
    # walled in across the view, the goal to the right: the path goes right along the wall,
    # more than align_angle off the heading, and the vehicle is at rest: a turn in place, right
    goal = np.array([3.0, -6.0, Z])
    g = Guidance(stopped(), BoxField([(1.0, 1.8, -9.0, 9.0)]), MOUNT)
    ref = g.update(0.0, np.array([0.0, 0.0, Z]), quat_from_euler(0.0, 0.0, 0.0), np.zeros(3),
                   goal, 1.5)
    assert ref.yaw_rate is not None and ref.yaw_rate < 0.0


def test_it_lines_up_with_an_opening_before_going_through():
    # a wall across x = 2.0-2.8 with an opening y in [0.9, 1.9] (C-space-like thickness); the
    # vehicle 1.5 m in front of it, 1.4 m beside the opening's axis: the sub-goal is a point in
    # front of the opening on its axis, not a cut through its edge
    field = BoxField([(2.0, 2.8, -9.0, 0.9), (2.0, 2.8, 1.9, 9.0)])
    g = Guidance(stopped(), field, MOUNT)
    p = np.array([0.4, 0.0, Z])
    goal = np.array([5.0, 1.4, Z])
    ref = None
    for k, yaw in enumerate(np.linspace(-0.8, 0.8, 9)):  # look around first
        field.set_view(yaw, p + np.array([0.1, 0.0, 0.0]))
        ref = g.update(0.1 * k, p, quat_from_euler(0.0, 0.0, yaw), np.zeros(3), goal, 1.5)
    field.set_view(0.6, p + np.array([0.1, 0.0, 0.0]))
    ref = g.update(1.0, p, quat_from_euler(0.0, 0.0, 0.6), np.zeros(3), goal, 1.5)
    assert ref.mode == DETOUR
    assert ref.goal[0] < 2.0 - 0.5 and abs(ref.goal[1] - 1.4) < 0.15  # on its centre line


def test_a_sharp_turn_of_the_path_at_speed_brakes_first():
    g = Guidance(stopped(), BoxField([]), MOUNT)
    from colpred_daemon.control.guidance import Reference
    ref = Reference(np.array([0.0, -3.0, Z]), 1.5, DETOUR)  # 90 deg right of the heading
    fast = g._align(0.0, ref, np.zeros(3), 0.0, 1.4, 1.5)
    assert fast.yaw_rate is None and fast.speed == stopped().brake_speed
    slow = g._align(0.0, ref, np.zeros(3), 0.0, 0.1, 1.5)
    assert slow.yaw_rate is not None and slow.yaw_rate < 0.0


def test_passage_is_found_across_a_ragged_band_with_its_axis_through_it():
    # the network's blocked band in front of a wall is 0.5-1 m thick and ragged; an opening
    # y in [1.1, 1.9] seen from the lower left: the path hugs its lower edge, the passage's
    # centre and axis do not
    from colpred_daemon.control.guidance.occupancy import cost_to_go
    from colpred_daemon.control.guidance.planner import find_passage

    rng = np.random.default_rng(0)
    m = OccupancyMap(0.2, 40.0, 60.0)
    m.mark_free(np.array([[0.0, -1.0]]), 0.0)
    for y in np.arange(-6.0, 8.0, 0.1):
        if 1.1 <= y <= 1.9:
            continue
        x0 = 2.0 - rng.uniform(0.0, 0.5)  # ragged near face
        m.mark_blocked(np.array([[x, y] for x in np.arange(x0, 2.8, 0.1)]), 0.0)
    cam, goal = np.array([0.5, -1.0, Z]), np.array([5.0, 0.5, Z])
    cfg = stopped()
    field = cost_to_go(m, cam, goal, 0.0, 8.0, 0.3, 4.0, 0.8)
    path = field.path_from(cam, 100)
    ps = find_passage(cfg, field, path, cam)
    assert ps is not None
    assert abs(ps.centre[1] - 1.5) < 0.2 and 1.3 < ps.centre[0] < 2.9  # on the line through it
    assert ps.axis[0] > math.cos(math.radians(15))  # through the wall, toward +x
    assert 0.5 < ps.width_m < 1.2


def test_no_passage_along_a_wall():
    from colpred_daemon.control.guidance.occupancy import cost_to_go
    from colpred_daemon.control.guidance.planner import find_passage

    m = OccupancyMap(0.2, 40.0, 60.0)
    m.mark_free(np.array([[0.0, 0.0]]), 0.0)
    m.mark_blocked(np.array([[x, 0.5] for x in np.arange(-1.0, 6.0, 0.1)]), 0.0)  # wall on the left
    cam, goal = np.array([0.0, 0.0, Z]), np.array([5.0, 0.0, Z])
    field = cost_to_go(m, cam, goal, 0.0, 8.0, 0.3, 4.0, 0.8)
    assert find_passage(stopped(), field, field.path_from(cam, 100), cam) is None


def _slot_layer(cfg=None):
    """The layer of the test above, after looking around in front of the opening y in [0.9, 1.9]
    (its plan has found the passage)."""
    field = BoxField([(2.0, 2.8, -9.0, 0.9), (2.0, 2.8, 1.9, 9.0)])
    g = Guidance(cfg or stopped(), field, MOUNT)
    p = np.array([0.4, 0.0, Z])
    goal = np.array([5.0, 1.4, Z])
    for k, yaw in enumerate(np.linspace(-0.8, 0.8, 9)):
        field.set_view(yaw, p + np.array([0.1, 0.0, 0.0]))
        g.update(0.1 * k, p, quat_from_euler(0.0, 0.0, yaw), np.zeros(3), goal, 1.5)
    assert g._plan is not None and g._plan.passage is not None
    return g, goal


def test_the_lineup_point_reached_off_the_axis_leads_through():
    # the NMPC brings the vehicle no nearer to a sub-goal 0.3 m away: there, 0.35 m off the
    # axis (beyond lineup_tol_m), the sub-goal is through the opening, not the lineup point
    g, goal = _slot_layer()
    cfg, ps = g.cfg, g._plan.passage
    lineup = ps.centre - ps.axis * cfg.lineup_m
    side = np.array([-ps.axis[1], ps.axis[0]])
    near = lineup - 0.2 * ps.axis + 0.35 * side
    assert math.hypot(*(near - lineup)) < 0.5
    sub = g._lined_up(1.0, np.r_[near, Z], goal, 0.0)
    assert float((sub[:2] - ps.centre) @ ps.axis) == pytest.approx(cfg.path_lookahead_m)
    # farther off the axis and not at the lineup point yet: the lineup point
    far = lineup - 0.2 * ps.axis + 0.7 * side
    sub = g._lined_up(1.0, np.r_[far, Z], goal, 0.0)
    assert np.allclose(sub[:2], lineup)


def test_a_passage_is_held_while_newer_plans_lose_it_then_let_go():
    # the map's channel through a slot closes for a view: a plan without the passage keeps the
    # vehicle lined up with it for passage_hold_s after it was last found, not sent round the
    # wall's other end
    g, goal = _slot_layer(stopped(passage_hold_s=3.0))
    found, ps = g._plan, g._plan.passage
    cam = np.array([0.4, 0.0, Z])
    first = g._lined_up(1.0, cam, goal, 0.0)  # last found at 1.0
    assert first is not None
    g._plan = replace(found, passage=None)  # a newer plan that found none
    assert np.allclose(g._lined_up(3.9, cam, goal, 0.0), first)  # held
    # ... but not by a vehicle facing away from it: a "passage" behind it is none it is lining
    # up with (a held one sent the vehicle back across a dead end's mouth)
    g_behind, _ = _slot_layer(stopped(passage_hold_s=3.0))
    g_behind._lined_up(1.0, cam, goal, 0.0)
    g_behind._plan = replace(g_behind._plan, passage=None)
    assert g_behind._lined_up(1.5, cam, goal, math.pi) is None
    # (the angle is passage_hold_angle's: at pi, nothing is behind)
    g_any, _ = _slot_layer(stopped(passage_hold_s=3.0, passage_hold_angle=math.pi))
    g_any._lined_up(1.0, cam, goal, 0.0)
    g_any._plan = replace(g_any._plan, passage=None)
    assert g_any._lined_up(1.5, cam, goal, math.pi) is not None
    with pytest.raises(ValueError, match="passage_hold_angle"):
        GuidanceConfig(passage_hold_angle=4.0).validate()
    assert g._lined_up(4.1, cam, goal, 0.0) is None  # let go: the path instead
    # a stall or a refused way drops a held passage at once
    g._plan = found
    g._lined_up(5.0, cam, goal, 0.0)
    g._plan = replace(found, passage=None)
    g._sub = first
    g._block_ahead(cam, 5.1)
    assert g._lined_up(5.2, cam, goal, 0.0) is None
    # off (0 s): only the newest plan's passage counts
    g0, goal = _slot_layer(stopped(passage_hold_s=0.0))
    found0 = g0._plan
    g0._lined_up(1.0, cam, goal, 0.0)
    g0._plan = replace(found0, passage=None)
    assert g0._lined_up(1.1, cam, goal, 0.0) is None



def test_nearer_than_the_lineup_point_it_joins_the_axis_ahead_not_back():
    # 0.7 m in front of the opening and 0.6 m off its axis: the lineup point (1.2 m in front)
    # lies behind; the sub-goal is on the axis ahead of the vehicle instead (no turn about)
    g, goal = _slot_layer()
    ps = g._plan.passage
    side = np.array([-ps.axis[1], ps.axis[0]])
    cam = ps.centre - 0.7 * ps.axis + 0.6 * side
    sub = g._lined_up(1.0, np.r_[cam, Z], goal, 0.0)[:2]
    assert abs(float((sub - ps.centre) @ side)) < 1e-6  # on the axis
    assert float((sub - cam) @ ps.axis) > 0.0  # ahead of the vehicle
    assert float((sub - ps.centre) @ ps.axis) <= -0.4 + 1e-6  # still in front of the opening


def test_a_passage_whose_way_through_leads_away_from_the_goal_is_not_lined_up_with():
    # blocked cells on either side of a wall's end make a "passage" whose axis runs along the
    # wall; through it, away from the goal, is no way to it: the path instead
    g, goal = _slot_layer()
    ps = g._plan.passage
    assert g._lined_up(1.0, np.array([0.4, 0.0, Z]), goal, 0.0) is not None
    g._plan = replace(g._plan, passage=replace(ps, axis=-ps.axis))
    g._passage = None
    assert g._lined_up(1.0, np.r_[ps.centre + 0.8 * ps.axis, Z], goal, 0.0) is None


def test_a_crawl_through_a_lined_up_passage_is_a_refused_way():
    # led through a passage (axis +x), the vehicle edges along at 0.1 m/s or slides sideways at
    # 1 m/s (above refuse_speed): less than refuse_through_speed x refuse_s
    # along the axis in refuse_s, refused; 1 m/s along it, not; not led through, never
    cfg = stopped()
    for vel, refused in (((0.1, 0.0), True), ((0.0, 1.0), True), ((1.0, 0.0), False)):
        g = Guidance(cfg, BoxField([]), MOUNT)
        g._through = np.array([1.0, 0.0])
        hits = [g._crawls_through(0.1 * k, np.array([0.1 * k * vel[0], 0.1 * k * vel[1], Z]), True)
                for k in range(int(cfg.refuse_s / 0.1) + 2)]
        assert any(hits) is refused
    g._through = None
    assert not any(g._crawls_through(0.1 * k, np.zeros(3), True) for k in range(40))
    g0 = Guidance(replace(cfg, refuse_through_speed=0.0), BoxField([]), MOUNT)
    g0._through = np.array([1.0, 0.0])
    assert not any(g0._crawls_through(0.1 * k, np.zeros(3), True) for k in range(40))


def test_a_blocked_cell_hit_head_on_is_known_along_that_bearing_only():
    # a wall across x = 2 seen from (0, 0) facing it: toward (5, 0) the first blocked cell was
    # hit along that bearing (a look that way would show nothing new); from (0, 1.4) along +x
    # its first blocked cell was hit only by a ray 0.6 rad off (a look may show more); no
    # blocked cell on the line, or none seen: nothing known; seen free again, the hit is gone
    wall = BoxField([(2.0, 2.8, -6.0, 6.0)])
    m = OccupancyMap(0.2, 40.0, 60.0)
    _look(m, wall, (0.0, 0.0, Z), [0.0])
    assert m.first_hit_along(np.zeros(2), np.array([5.0, 0.0]), 0.0, 0.2)
    assert not m.first_hit_along(np.array([0.0, 1.4]), np.array([5.0, 1.4]), 0.0, 0.2)
    assert m.first_hit_along(np.array([0.0, 1.4]), np.array([5.0, 1.4]), 0.0, 0.7)
    assert not m.first_hit_along(np.array([0.0, -3.0]), np.array([5.0, -3.0]), 0.0, 0.2)
    assert not m.first_hit_along(np.array([1.0, 0.0]), np.array([1.0, 5.0]), 0.0, 0.2)
    m.mark_free(np.array([[x, y] for x in np.arange(1.9, 2.9, 0.1) for y in (-0.1, 0.0, 0.1)]), 1.0)
    assert not m.first_hit_along(np.zeros(2), np.array([5.0, 0.0]), 1.0, 0.2)
