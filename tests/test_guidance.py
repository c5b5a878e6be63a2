"""The guidance layer above the NMPC (issue 12): selector, scan, align, stall detector, memory."""
import math

import numpy as np
import pytest

from colpred_daemon.control.guidance import (ALIGN, DETOUR, DIRECT, EXPLORE, SCAN, Guidance,
                                             GuidanceConfig, Memory, StallDetector, survey)
from colpred_daemon.geometry import CameraMount, Pose, quat_from_euler

Q0 = quat_from_euler(0.0, 0.0, 0.0)
MOUNT = CameraMount()


class BoxField:
    """Synthetic field: the camera of ``view`` sees +-45 deg; points inside any box are blocked."""

    half_fov = math.pi / 4

    def __init__(self, boxes, yaw=0.0, p=(0.0, 0.0, 1.5)):
        self.boxes = boxes  # [(x0, x1, y0, y1)]
        self.set_view(yaw, p)

    def set_view(self, yaw, p=(0.0, 0.0, 1.5)):
        body = Pose(np.asarray(p, float), quat_from_euler(0.0, 0.0, yaw))
        self._view = MOUNT.camera_pose(body)

    def view(self):
        return self._view

    def free(self, pts):
        pts = np.asarray(pts, float)
        ok = np.ones(len(pts), bool)
        for x0, x1, y0, y1 in self.boxes:
            ok &= ~((pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1))
        return ok


GOAL = np.array([8.0, 0.0, 1.5])
P0 = np.array([0.0, 0.0, 1.5])


def stopped(**kw) -> GuidanceConfig:
    """Settings for a layer whose vehicle has stopped in front of what blocks the way: the tests
    start at rest there, so the layer steps in at once (start_grace_s 0, not a start's grace)."""
    return GuidanceConfig(start_grace_s=0.0, **kw)


def _update(g, t, p=P0, yaw=0.0, v=(0.0, 0.0, 0.0), goal=GOAL):
    return g.update(t, np.asarray(p, float), quat_from_euler(0.0, 0.0, yaw), np.asarray(v, float),
                    goal, 1.5)


def test_free_line_goes_direct():
    g = Guidance(stopped(), BoxField([]), MOUNT)
    ref = _update(g, 0.0)
    assert ref.mode == DIRECT and ref.yaw_rate is None and np.allclose(ref.goal, GOAL)


def _hover(g, f, t_end, dt=0.1, **kw):
    """Updates with a new image each ``dt`` up to ``t_end`` (the planner's first plan lands
    ``plan_latency_s`` after it is asked for); the last reference."""
    ref = None
    for k in range(int(round(t_end / dt)) + 1):
        f.set_view(kw.get("yaw", 0.0))
        ref = _update(g, k * dt, **kw)
    return ref


def test_after_a_new_goal_the_nmpc_gets_the_start_grace_before_the_layer_steps_in():
    # a wall 2 m ahead, the line to the goal blocked from the first image: at rest, the layer
    # waits start_grace_s (the start is no slowing down in front of it: with a pillar within
    # 3 m of the start it stepped in at once and lost the vehicle among the first pillars)
    f = BoxField([(2.0, 2.3, -3.0, 0.6)])
    g = Guidance(GuidanceConfig(start_grace_s=2.0), f, MOUNT)
    assert _hover(g, f, 1.9).mode == DIRECT
    assert _hover(g, f, 2.2).mode != DIRECT  # not got going in 2 s: in
    # at pace from the start, the line blocked: the NMPC copes (a pillar it swerves around),
    # until it has slowed down below intervene_speed for intervene_s
    g = Guidance(GuidanceConfig(start_grace_s=2.0), f, MOUNT)

    def modes(t0, n, v):
        out = []
        for k in range(n):
            f.set_view(0.0)  # a new image each 0.1 s
            out.append(_update(g, t0 + 0.1 * k, v=v).mode)
        return out

    assert modes(0.0, 30, (1.0, 0.0, 0.0)) == [DIRECT] * 30
    slowed = modes(3.0, 16, (0.0, 0.0, 0.0))
    assert slowed[:9] == [DIRECT] * 9 and slowed[-1] != DIRECT  # intervene_s (1 s) after slowing
    g.reset()  # a new goal is a new start
    assert modes(5.0, 5, (0.0, 0.0, 0.0)) == [DIRECT] * 5


def test_blocked_centre_picks_the_free_side():
    # a wall 2 m ahead from y = -3 to y = 0.6: the centre and the right are blocked, the left free
    f = BoxField([(2.0, 2.3, -3.0, 0.6)])
    g = Guidance(stopped(), f, MOUNT)
    first = _update(g, 0.0)  # the plan is on its way: the goal meanwhile, the NMPC underneath
    assert first.mode == DETOUR and np.allclose(first.goal, GOAL)
    ref = _hover(g, f, 0.3)
    assert ref.mode == DETOUR and ref.yaw_rate is None
    assert ref.goal[1] > 0.5  # the sub-goal lies to the left, beyond the wall's end
    assert ref.goal[2] == GOAL[2]
    # mirrored wall: the right side
    f = BoxField([(2.0, 2.3, -0.6, 3.0)])
    g = Guidance(stopped(), f, MOUNT)
    assert _hover(g, f, 0.3).goal[1] < -0.5


def test_selector_prefers_the_shorter_way_around():
    # a wall 2 m ahead, 1 m past the line on the left, 3 m on the right: left is shorter
    cfg = stopped()
    s = survey(BoxField([(2.0, 2.3, -3.0, 1.0)]), cfg, P0, GOAL, Memory(1.0, 40.0), 0.0)
    assert not s.goal_line_free and s.best is not None and s.best.yaw > 0.3


def test_nothing_free_scans_toward_the_goal_side_in_place():
    # walled in ahead and on both sides of the view; the goal is to the right (negative ENU yaw).
    # Without the map's path (planner off, or no path) the layer scans in place.
    goal = np.array([3.0, -6.0, 1.5])
    g = Guidance(stopped(planner=False), BoxField([(1.0, 1.3, -9.0, 9.0)]), MOUNT)
    ref = _update(g, 0.0, goal=goal)
    assert ref.mode == SCAN and ref.yaw_rate == pytest.approx(-stopped().scan_yaw_rate)
    assert [e.kind for e in ref.events] == ["scan"]
    # the camera turned right past the wall's end: a free way shows, the scan ends
    g.field = BoxField([(1.0, 1.3, -9.0, 9.0)], yaw=-1.4)
    ref = _update(g, 0.2, yaw=-1.4, goal=goal)
    assert ref.yaw_rate is None and ref.mode in (DETOUR, DIRECT)


def test_stopped_with_the_goal_behind_turns_in_place():
    """The NMPC hovers with the goal > 90 deg off the heading at v = 0 (no yaw gradient): the
    layer turns toward it, translation-free, and stops turning once it faces it."""
    goal = P0 + 0.73 * np.array([math.cos(2.3), math.sin(2.3), 0.0])
    f = BoxField([])
    g = Guidance(stopped(), f, MOUNT)
    ref = _update(g, 0.0, goal=goal)
    assert ref.mode == ALIGN and ref.yaw_rate > 0  # counter-clockwise toward +2.3 rad
    f.set_view(2.3)
    ref = _update(g, 0.2, yaw=2.3, goal=goal)
    assert ref.mode == DIRECT and ref.yaw_rate is None


def test_nmpc_hovers_with_the_goal_behind_at_rest():
    """The diagnosis of the 0.73 m hover: at v = 0 with the goal behind, the NMPC's optimum is
    the zero command (the oracle solver from the shared cache; no obstacle near)."""
    from colpred_daemon.control.heads import obstacle_params
    from tools.sim.controllers import episode_solver
    from tools.sim.episode import EpisodeSpec

    spec = EpisodeSpec(scenario="behind_wall", controller="oracle")
    ctrl, _, _ = episode_solver(spec)
    ctrl.set_odometry(P0, Q0, np.zeros(3))
    ctrl.set_image(obstacle_params([], 8), spec.mount.camera_pose(Pose(P0, Q0)))
    out = {}
    for bearing in (1.0, 2.3):
        ctrl.reset()
        ctrl.set_goal(P0 + 0.73 * np.array([math.cos(bearing), math.sin(bearing), 0.0]), 1.5)
        for _ in range(20):
            cmd = ctrl.step()
        out[bearing] = cmd
    assert out[1.0].forward > 0.1 and abs(out[1.0].yaw_rate) > 0.1  # goal ahead-left: it goes
    assert abs(out[2.3].forward) < 1e-3 and abs(out[2.3].yaw_rate) < 1e-3  # behind: it hovers
    assert float(np.max(out[2.3].scores)) < 0.01
    # ... which is why a guided step turns in place there, the layer on or off (face_goal)
    from colpred_daemon.control.guidance.step import guided_step

    for bearing, turns in ((1.0, False), (2.3, True)):
        ctrl.reset()
        goal = P0 + 0.73 * np.array([math.cos(bearing), math.sin(bearing), 0.0])
        cmd, ref = guided_step(None, ctrl, 0.0, P0, Q0, np.zeros(3), goal, 1.5,
                               facing=GuidanceConfig())
        assert ref is None and (cmd.status == "turn_to_goal") == turns
        assert cmd.forward == 0.0 if turns else cmd.ok
        if turns:  # left (ENU +), as the FRD setpoint's negative rate
            assert cmd.yaw_rate == pytest.approx(-1.8)
        off, _ = guided_step(None, ctrl, 0.0, P0, Q0, np.zeros(3), goal, 1.5,
                             facing=GuidanceConfig(face_goal=False))
        assert off.status != "turn_to_goal"


def test_stall_detector_fires_once_per_window_and_sees_the_escape():
    d = StallDetector(window_s=5.0, progress_m=0.5)
    assert not any(d.update(10.0 - 0.2 * k, 0.5 * k) for k in range(20))  # steady progress
    t0 = 10.0
    fired = [t0 + 0.1 * k for k in range(120) if d.update(6.0, t0 + 0.1 * k)]
    # 5 s after the last 0.5 m of progress (t = 9.0, d = 6.4), then a window later
    assert len(fired) == 2 and fired[0] == pytest.approx(14.0) and fired[1] == pytest.approx(19.0)
    assert not d.escaped(5.8)  # not 0.5 m better than the closest before the stall (6.0)
    assert d.escaped(5.4) and not d.escaped(5.0)  # once


def test_memory_cells_decay_and_tolerate_drift():
    m = Memory(cell_m=1.0, half_life_s=10.0)
    for k in range(50):
        m.visit(np.array([2.5, 3.5, 1.5]), 0.1 * k, 0.1)
    spent = (1 - 0.5 ** 0.5) / (math.log(2) / 10.0)  # 5 s spent, decaying meanwhile: 4.23 s
    assert m.visits(np.array([2.5, 3.5, 0.0]), 5.0) == pytest.approx(spent, rel=0.02)
    # drift of 0.3 m keeps the coarse cell
    assert m.visits(np.array([2.8, 3.2, 1.5]), 5.0) == pytest.approx(m.visits(np.array([2.5, 3.5, 1.5]), 5.0))
    assert m.visits(np.array([2.5, 3.5, 1.5]), 15.0) == pytest.approx(spent / 2, rel=0.02)  # half-life
    assert m.visits(np.array([5.5, 3.5, 1.5]), 5.0) == 0.0
    m.mark_blocked(np.array([2.5, 3.5, 1.5]), 0.0, 5.0)
    assert m.blocked(np.array([2.5, 3.5, 1.5]), 0.1, 5.0) == pytest.approx(1.0)  # same bin
    assert m.blocked(np.array([2.5, 3.5, 1.5]), math.pi, 5.0) == 0.0
    assert m.blocked(np.array([2.5, 3.5, 1.5]), 0.0, 15.0) == pytest.approx(0.5, rel=0.05)
    n = len(m)
    m.forget_old(200.0)
    assert n == 2 and len(m) == 0


def test_memory_keeps_it_from_the_dead_end_it_found():
    """Two symmetric ways; the one found blocked from this cell is not taken again."""
    f = BoxField([(2.0, 2.3, -0.8, 0.8)])
    cfg = stopped()
    free_mem = survey(f, cfg, P0, GOAL, Memory(1.0, 40.0), 0.0)
    m = Memory(1.0, 40.0)
    m.mark_blocked(P0, free_mem.best.yaw, 0.0, 1.0)
    other = survey(f, cfg, P0, GOAL, m, 0.0)
    assert np.sign(other.best.yaw) == -np.sign(free_mem.best.yaw)


def test_stall_switches_to_explore_with_an_event():
    f = BoxField([(2.0, 2.3, -0.6, 3.0)])
    cfg = stopped(stall_window_s=2.0)
    g = Guidance(cfg, f, MOUNT)
    kinds = []
    for k in range(40):  # the vehicle does not move: no progress
        f.set_view(0.0)  # a new image each tick
        ref = _update(g, 0.1 * k)
        kinds += [e.kind for e in ref.events]
    assert "stall" in kinds and ref.mode == EXPLORE and g.status.stalls == 1
    assert g.status.as_dict()["mode"] == EXPLORE


def test_config_validation_and_mission_section(tmp_path):
    from colpred_daemon.config import ConfigError
    from colpred_daemon.config.mission import load_mission

    with pytest.raises(ValueError, match="headings"):
        stopped(headings=1).validate()
    with pytest.raises(ValueError, match="min_free_m"):
        stopped(min_free_m=5.0).validate()
    good = tmp_path / "m.yaml"
    good.write_text("guidance:\n  enabled: true\n  scan_yaw_rate: 0.5\n")
    cfg = load_mission(good)
    assert cfg.guidance.enabled is True and cfg.guidance.scan_yaw_rate == 0.5
    assert stopped().enabled is False  # off unless the mission turns it on
    assert load_mission(tmp_path / "m.yaml").guidance.stall_window_s == stopped().stall_window_s
    bad = tmp_path / "bad.yaml"
    bad.write_text("guidance:\n  scan_rate: 0.5\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: guidance.scan_rate: unknown key"):
        load_mission(bad)
    bad.write_text("guidance:\n  stall_window_s: -1\n")
    with pytest.raises(ConfigError, match="guidance"):
        load_mission(bad)


def test_no_stall_while_the_vehicle_travels_along_a_wall():
    # along a wall to the opening in it the distance to the goal hardly changes: no stall while
    # it keeps moving; once it stops, a stall a window later
    d = StallDetector(window_s=5.0, progress_m=0.5, travel_m=2.0)
    goal = np.array([3.0, 0.0])
    fired = []
    for k in range(121):  # 12 s at 1 m/s along y, the distance to the goal ~constant
        t = 0.1 * k
        p = np.array([0.0, 0.1 * k if t <= 8.0 else 8.0])
        dist = 3.0 + 0.01 * math.sin(t)  # the goal keeps its distance (a circle around it)
        if d.update(dist, t, p):
            fired.append(t)
    # only after it stopped at 8 s: a window after it last moved 2 m (at about 6 s)
    assert fired and 8.0 < fired[0] <= 8.0 + 5.0
    still = StallDetector(window_s=5.0, progress_m=0.5, travel_m=2.0)
    assert any(still.update(3.0, 0.1 * k, np.zeros(2)) for k in range(60))


def test_the_layer_leaves_a_slowed_nmpc_that_still_makes_way_alone():
    # a pillar on the line: the NMPC slows to 0.5-0.65 m/s as it swerves between pillars, at
    # times to 0.2 m/s for a moment. Stepping in there (at once, below 0.5 x speed), the layer
    # braked and turned in place toward paths over a map the pillars clutter, and spun
    # (corridor 1004, 1007, 1017); it waits until the vehicle has (nearly) stopped for
    # intervene_s, as it does in front of a wall
    f = BoxField([])
    cfg = stopped()
    g = Guidance(cfg, f, MOUNT)
    assert _update(g, 0.0, v=(1.5, 0.0, 0.0)).mode == DIRECT  # the line seen free
    f.boxes = [(1.5, 1.8, -0.2, 0.2)]
    t = 0.0
    for _ in range(5):
        t += 0.1
        f.set_view(0.0)
        ref = _update(g, t, v=(0.55, 0.0, 0.0))
        assert ref.mode == DIRECT and ref.yaw_rate is None and np.allclose(ref.goal, GOAL)
    assert 0.55 < 0.5 * 1.5  # (below the old gate)
    slow = (0.9 * cfg.intervene_speed * 1.5, 0.0, 0.0)
    t_slow = t + 0.1
    while t + 0.1 < t_slow + cfg.intervene_s - 0.05:  # slow for a moment: still the NMPC's
        t += 0.1
        f.set_view(0.0)
        assert _update(g, t, v=slow).mode == DIRECT
    for _ in range(3):  # stopped in front of it for intervene_s: the layer steps in
        t += 0.1
        f.set_view(0.0)
        ref = _update(g, t, v=slow)
    assert ref.mode != DIRECT
