"""The guidance layer in a dead end (issue 12): leaving a concave pocket early.

A U open toward the vehicle, the goal behind its closed end. What must hold: the turn-back
hysteresis never holds on to a sub-goal across a wall the map shows; a sub-goal the NMPC will not
take (the vehicle crawls) is a stall within ``refuse_s``; backing out along the path is progress
(no stall); the map's blocked far side keeps the vehicle from flying the free first 3 m of the
straight line back into the pocket."""
from __future__ import annotations

import math

import numpy as np

from colpred_daemon.control.guidance import DETOUR, DIRECT, Guidance
from colpred_daemon.control.guidance.occupancy import OccupancyMap
from colpred_daemon.control.guidance.planner import PlanRequest, lookahead_point, make_plan
from colpred_daemon.control.guidance.selector import wrap
from colpred_daemon.geometry import quat_from_euler

from test_guidance import MOUNT, BoxField, stopped

Z = 1.5
# C-space-like walls 0.6 m thick: back wall at x 4.0-4.6, arms at |y| 1.3-1.9 from x = 1.0
U = [(4.0, 4.6, -1.9, 1.9), (1.0, 4.6, 1.3, 1.9), (1.0, 4.6, -1.9, -1.3)]
GOAL = np.array([6.5, 0.0, Z])


def _u_map() -> OccupancyMap:
    """The map of the U as if seen: its inside free, its walls blocked."""
    m = OccupancyMap(0.2, 40.0, 60.0)
    xs, ys = np.meshgrid(np.arange(0.0, 4.0, 0.1), np.arange(-1.2, 1.21, 0.1))
    m.mark_free(np.stack([xs.ravel(), ys.ravel()], axis=1), 0.0)
    for x0, x1, y0, y1 in U:
        xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, 0.1), np.arange(y0, y1 + 1e-9, 0.1))
        m.mark_blocked(np.stack([xs.ravel(), ys.ravel()], axis=1), 0.0)
    return m


def test_the_last_subgoal_across_a_mapped_wall_is_not_held_on_to():
    # the last sub-goal lies just beyond the back wall (where an optimistic path once led): the
    # straight way to it is far cheaper than the way out of the U, yet it crosses the wall
    cfg = stopped()
    snap = _u_map().snapshot(0.0)
    cam = np.array([3.0, 0.0, Z])
    old = np.array([5.0, 0.3, Z])
    req = PlanRequest(1, 0.0, cam, GOAL, (cam[:2].copy(), 20.0), old, snap)
    res = make_plan(cfg, req)
    assert res.path, "a way out of the U exists"
    sub = lookahead_point(cfg, snap, cam, GOAL, res.path)
    assert sub[0] < cam[0] - 0.5  # out of the open end, not toward the old sub-goal
    assert not any(np.allclose(w, old[:2]) for w in res.path)
    # with the old sub-goal in sight (no wall between), the hysteresis still holds on to it
    near = np.array([3.6, 0.2, Z])
    held = make_plan(cfg, PlanRequest(1, 0.0, cam, GOAL, (cam[:2].copy(), 20.0), near, snap))
    assert np.allclose(held.path[0], near[:2])


def _fly(g, field, p, yaw, t0, t1, dt=0.05, speed=1.0):
    """A kinematic vehicle: turns in place at the commanded rate, else flies at ``speed`` toward
    the reference (facing it). Returns (events, positions, last reference, yaw)."""
    events, ps, ref, t = [], [], None, t0
    while t < t1:
        cam = p + np.array([0.1, 0.0, 0.0])
        field.set_view(yaw, cam)  # a new image every tick
        heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        v = heading * speed if ref is not None and ref.yaw_rate is None else np.zeros(3)
        ref = g.update(t, p, quat_from_euler(0.0, 0.0, yaw), v, GOAL, 1.5)
        events += [(round(t, 2), e.kind, e.detail) for e in ref.events]
        if ref.yaw_rate is not None:
            yaw += ref.yaw_rate * dt
        else:
            d = ref.goal[:2] - p[:2]
            if float(np.hypot(*d)) > 1e-6:
                yaw = math.atan2(d[1], d[0])
                p = p + np.r_[d / np.hypot(*d), 0.0] * min(speed * dt, float(np.hypot(*d)))
        ps.append(p.copy())
        t += dt
    return events, np.asarray(ps), ref, yaw


def test_backing_out_of_the_pocket_along_the_path_is_no_stall():
    # inside the U, facing its closed end: the path leads back out of the open end, which
    # lengthens the straight distance to the goal for seconds; the path's cost-to-go falls
    field = BoxField(U)
    g = Guidance(stopped(), field, MOUNT)
    g.map = _u_map()  # as seen on the way in
    # (slowly: after the turn in place it travels less than stall_travel_m in stall_window_s,
    # and the straight distance grows all along)
    events, ps, ref, _ = _fly(g, field, np.array([3.0, 0.0, Z]), 0.0, 0.0, 8.0, speed=0.25)
    dist = np.hypot(*(GOAL[:2] - ps[:, :2]).T)
    assert dist.min() > dist[0] - g.cfg.stall_progress_m  # no straight-line progress ...
    assert 3.0 - g.cfg.stall_travel_m < ps[-1, 0] < 3.0 - 1.0  # ... on its way out
    assert not [e for e in events if e[1] == "stall"], events  # ... and that was progress


def test_a_refused_way_is_a_stall_within_refuse_s():
    # a sub-goal on the path that the vehicle does not approach (the NMPC would not go: here
    # it simply does not move) is a stall after refuse_s, long before stall_window_s
    field = BoxField([(1.6, 2.4, -0.9, 6.0)])
    cfg = stopped()
    g = Guidance(cfg, field, MOUNT)
    p = np.array([0.0, 0.0, Z])
    kinds, details, t_stall = [], [], None
    for k in range(int(5.0 / 0.05)):
        t = 0.05 * k
        field.set_view(0.0)
        ref = g.update(t, p, quat_from_euler(0.0, 0.0, 0.0), np.zeros(3), GOAL, 1.5)
        for e in ref.events:
            kinds.append(e.kind)
            details.append(e.detail)
            if e.kind == "stall" and t_stall is None:
                t_stall = t
    assert t_stall is not None and cfg.refuse_s <= t_stall < cfg.stall_window_s
    assert any("way refused" in d for d in details) and g.status.stalls >= 1


def test_the_map_keeps_it_from_flying_back_into_the_pocket():
    # having backed out of the U and turned to the goal, the first 3 m of the straight line are
    # free in view, but the map shows the closed end beyond: no `direct`, the path instead
    field = BoxField(U)
    g = Guidance(stopped(), field, MOUNT)
    p = np.array([0.2, 0.0, Z])
    g.map = _u_map()
    g._leash = (p[:2].copy(), g.cfg.leash_m)  # a detour toward this goal is on
    ref = None
    for k in range(4):
        field.set_view(0.0, p + np.array([0.1, 0.0, 0.0]))
        ref = g.update(0.1 * k, p, quat_from_euler(0.0, 0.0, 0.0), np.zeros(3), GOAL, 1.5)
    assert ref.mode != DIRECT
    assert ref.mode == DETOUR or ref.yaw_rate is not None
    assert abs(ref.goal[1]) > 1.0 or ref.yaw_rate is not None  # around an arm, not into the U


def test_a_turn_in_place_keeps_its_way_round_when_the_reference_flips_sides():
    # two sub-goals on either side of the vehicle, taken in turns from plan to plan: the turn
    # toward them keeps the way round it started with until one of them is in front
    from colpred_daemon.control.guidance import ALIGN, Reference

    g = Guidance(stopped(), BoxField([]), MOUNT)
    left = Reference(np.array([0.0, 3.0, Z]), 1.5, DETOUR)  # +90 deg
    right = Reference(np.array([0.0, -3.0, Z]), 1.5, DETOUR)  # -90 deg
    first = g._align(0.0, left, np.zeros(3), 0.0, 0.0, 1.5)
    assert first.yaw_rate is not None and first.yaw_rate > 0
    g.status.mode = ALIGN  # (update() records the mode it returned)
    again = g._align(0.0, right, np.zeros(3), 0.0, 0.0, 1.5)
    assert again.yaw_rate is not None and again.yaw_rate > 0  # not back the other way
    g.status.mode = DETOUR  # a turn ended: the next one starts toward its own side
    fresh = g._align(0.0, right, np.zeros(3), 0.0, 0.0, 1.5)
    assert fresh.yaw_rate is not None and fresh.yaw_rate < 0


def test_a_turn_in_place_finishes_toward_the_heading_it_started_for():
    # corridor 1004, between two pillars: a turn toward a sub-goal behind on the right (-146
    # deg) had begun when the next plans put the sub-goal ahead on the right (-45 deg). Re-aimed
    # at it with its way round kept, the turn went on clockwise the long way (280 deg), the
    # plans flipped again meanwhile, and it spun full circles for 5 s. Now a turn ends facing
    # the heading it started for, and the next one starts from there toward the reference of
    # that moment, the short way.
    from colpred_daemon.control.guidance import Reference

    cfg = stopped()
    g = Guidance(cfg, BoxField([]), MOUNT)
    behind, ahead = math.radians(-146.0), math.radians(-45.0)  # world headings of the sub-goals
    refs = [Reference(np.array([3 * math.cos(a), 3 * math.sin(a), Z]), 1.5, DETOUR)
            for a in (behind, ahead)]
    yaw, unwrapped, dt = math.radians(17.0), [], 0.01
    ends: list[float] = []  # the heading where each turn one way round stopped
    way = 0.0  # the way round of the turn going on (0: none)
    for k in range(int(8.0 / dt)):
        t = k * dt
        ref = refs[0] if t < 1.5 else refs[1]  # the plans change their mind mid-turn
        out = g._align(t, ref, np.zeros(3), wrap(yaw), 0.0, 1.5)
        g.status.mode = out.mode  # (update() records the mode it returned)
        now = 0.0 if out.yaw_rate is None else math.copysign(1.0, out.yaw_rate)
        if way and now != way:
            ends.append(yaw)
        way = now
        if out.yaw_rate is not None:
            yaw += out.yaw_rate * dt
        unwrapped.append(yaw)
    tol = 0.5 * cfg.align_angle + 0.02
    assert min(unwrapped) >= behind - 0.05, min(unwrapped)  # never on past it: no spin
    assert len(ends) == 2, ends  # the turn it started, then one back
    assert abs(wrap(ends[0] - behind)) <= tol and ends[1] > ends[0]
    assert abs(wrap(ends[1] - ahead)) <= tol
    assert out.yaw_rate is None and out.mode == DETOUR  # facing the sub-goal: the NMPC flies


def test_after_a_turn_its_subgoal_is_held_for_hold_s():
    # at the mouth of a dead end the plans put the sub-goal left, then right, then left: each
    # finished turn took the sub-goal of that moment and turned again (dead end 1000: 8.7 s).
    # After a turn the sub-goal it turned toward is held for hold_s; one in front is taken.
    from colpred_daemon.control.guidance import ALIGN, Reference

    cfg = stopped()
    g = Guidance(cfg, BoxField([]), MOUNT)
    left = Reference(np.array([0.0, 3.0, Z]), 1.5, DETOUR)
    right = Reference(np.array([0.5, -3.0, Z]), 1.5, DETOUR)
    yaw, t, dt = 0.0, 0.0, 0.01
    out = g._align(t, left, np.zeros(3), yaw, 0.0, 1.5)
    while out.yaw_rate is not None:  # the turn toward the left one
        g.status.mode = out.mode
        yaw += out.yaw_rate * dt
        t += dt
        out = g._align(t, left, np.zeros(3), yaw, 0.0, 1.5)
    g.status.mode = out.mode
    t_end = t
    while t < t_end + cfg.hold_s - 0.05:  # the plans now say right, behind the heading
        t += dt
        out = g._align(t, right, np.zeros(3), yaw, 0.0, 1.5)
        g.status.mode = out.mode
        assert out.yaw_rate is None and np.allclose(out.goal, left.goal)  # held: fly there
    t += 0.1
    out = g._align(t, right, np.zeros(3), yaw, 0.0, 1.5)
    assert out.mode == ALIGN and out.yaw_rate is not None and out.yaw_rate < 0  # then the turn
    ahead = Reference(np.array([3.0 * math.cos(yaw), 3.0 * math.sin(yaw), Z]), 1.5, DETOUR)
    g2 = Guidance(cfg, BoxField([]), MOUNT)
    g2._held = (left.goal.copy(), 10.0)
    assert np.allclose(g2._align(0.0, ahead, np.zeros(3), yaw, 0.0, 1.5).goal, ahead.goal)


def test_a_held_subgoal_across_a_wall_the_map_has_found_since_is_let_go():
    # the turn toward a sub-goal beyond an arm of the U (the map's cells there unknown when the
    # plan chose it) showed the arm: the sub-goal is no longer held, the newer reference counts
    # (held, the vehicle crawled toward it until a stall, dead end 1072)
    from colpred_daemon.control.guidance import Reference

    cfg = stopped()
    p, yaw, t = np.array([3.0, 0.0, Z]), 0.0, 1.0
    newer = Reference(np.array([0.5, 0.0, Z]), 1.5, DETOUR)  # back toward the mouth
    for aim, held in ((np.array([3.0, 3.0, Z]), False),  # beyond the arm (y 1.3-1.9)
                      (np.array([3.6, 1.1, Z]), True)):  # inside the U: nothing between
        g = Guidance(cfg, BoxField([]), MOUNT)
        g.map = _u_map()
        g.status.mode = DETOUR
        g._held = (aim.copy(), t + cfg.hold_s)
        out = g._align(t, newer, p, yaw, 0.0, 1.5)
        assert np.allclose(out.goal, aim) == held
        if not held:
            assert np.allclose(out.goal, newer.goal) and g._held is None


def test_no_look_at_a_near_goal_behind_a_mapped_wall():
    # in front of a dead end's closed end, the goal 2.8 m away behind it, turned away from it
    # toward the way out: a look at the near goal showed the closed end again (dead end 1008)
    field = BoxField(U)
    g = Guidance(stopped(), field, MOUNT)
    g.map = _u_map()
    goal = np.array([6.5, 0.3, Z])
    p = np.array([3.6, 0.0, Z])
    yaw = math.pi * 0.75  # the goal out of view, behind on the right
    for k in range(4):
        field.set_view(yaw, p + np.array([0.1 * math.cos(yaw), 0.1 * math.sin(yaw), 0.0]))
        g.update(0.1 * k, p, quat_from_euler(0.0, 0.0, yaw), np.zeros(3), goal, 1.5)
    assert g._last_look == -math.inf  # the near-goal look never fired
    g2 = Guidance(stopped(), field, MOUNT)  # the same without the map's wall: it looks
    for k in range(4):
        field.set_view(yaw, p + np.array([0.1 * math.cos(yaw), 0.1 * math.sin(yaw), 0.0]))
        g2.update(0.1 * k, p, quat_from_euler(0.0, 0.0, yaw), np.zeros(3), goal, 1.5)
    assert g2._last_look > -math.inf
