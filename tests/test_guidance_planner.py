"""The guidance layer's planner off the control tick (issue 12): requests and plans through
latest-value slots, a modelled latency on simulated time, a stale plan falls back, the tick
never waits for a plan, and lockstep runs stay deterministic."""
from __future__ import annotations

import asyncio
import os
import threading
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from colpred_daemon.control.guidance import DETOUR, Guidance  # noqa: E402
from colpred_daemon.control.guidance import planner as planner_mod  # noqa: E402
from colpred_daemon.control.guidance.planner import LockstepPlanner, make_plan  # noqa: E402
from colpred_daemon.geometry import quat_from_euler  # noqa: E402
from colpred_daemon.runtime.clock import SimClock, WallClock  # noqa: E402
from colpred_daemon.runtime.daemon import Daemon  # noqa: E402
from colpred_daemon.runtime.slots import Slot  # noqa: E402
from colpred_daemon.runtime.stats import RunStats  # noqa: E402

from test_guidance import MOUNT, BoxField, stopped  # noqa: E402

Z = 1.5
GOAL = np.array([8.0, 0.0, Z])
P0 = np.array([0.0, 0.0, Z])
WALL = [(2.0, 2.3, -3.0, 0.6)]  # 2 m ahead, its near end 0.6 m left of the line


def _tick(g, f, t, yaw=0.0):
    f.set_view(yaw)  # a new image every tick
    return g.update(t, P0, quat_from_euler(0.0, 0.0, yaw), np.zeros(3), GOAL, 1.5)


def test_a_plan_lands_after_the_modelled_latency_and_the_newest_request_wins():
    cfg = stopped(plan_latency_s=0.1)
    f = BoxField(WALL)
    g = Guidance(cfg, f, MOUNT, run_planner=False)  # nobody serves: we drive the planner
    _tick(g, f, 0.0)
    assert g.requests.latest() is not None and g.requests.latest().value.t == 0.0
    reqs, plans = g.requests, Slot("plan")
    lp = LockstepPlanner(cfg, reqs, plans)
    lp.advance(0.0)  # taken (computed) now, published at 0.1
    assert plans.latest() is None
    lp.advance(0.05)
    assert plans.latest() is None
    g._next_plan = -1.0
    _tick(g, f, 0.1)  # a newer request: taken once the one in hand is out (no queue)
    assert g.requests.seq == 2
    lp.advance(0.1)
    item = plans.latest()
    assert item is not None and item.stamp == 0.0 and item.value.t == 0.0 and item.value.path
    lp.advance(0.15)
    assert plans.latest().stamp == 0.0
    lp.advance(0.2)
    assert plans.latest().stamp == 0.1 and plans.seq == 2


def test_the_tick_never_plans_when_the_planner_runs_elsewhere(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("planned inside the control tick")

    monkeypatch.setattr(planner_mod, "cost_to_go", boom)
    f = BoxField(WALL)
    g = Guidance(stopped(), f, MOUNT, run_planner=False)
    refs = [_tick(g, f, 0.01 * k) for k in range(50)]  # 0.5 s, no plan ever served
    assert g.requests.seq >= 2  # it asked, at plan_rate_hz
    assert all(r.mode == DETOUR for r in refs)
    assert all(np.allclose(r.goal, GOAL) for r in refs)  # no plan yet: the goal, NMPC beneath


def test_a_stale_plan_falls_back_to_the_ray_selector():
    cfg = stopped()
    f = BoxField(WALL)
    g = Guidance(cfg, f, MOUNT, run_planner=False)
    lp = LockstepPlanner(cfg, g.requests, g.plans)
    t, ref = 0.0, None
    while t < 0.5:  # served: the path's sub-goal
        lp.advance(t)
        ref = _tick(g, f, t)
        lp.advance(t)
        t = round(t + 0.1, 6)
    assert g.status.plans >= 1 and g._path and g.status.stale_plans == 0
    planned = ref.goal.copy()
    # the planner stops (a crash, a stuck thread): the tick goes on without waiting
    while t < 0.5 + cfg.plan_max_age_s + 0.3:
        ref = _tick(g, f, t)
        t = round(t + 0.1, 6)
    assert g.status.stale_plans == 1 and g._path is None
    assert g.status.plan_age_s > cfg.plan_max_age_s
    # the selector's choice: a ray's carrot toward the wall's free end, not the path point
    assert ref.mode == DETOUR and ref.yaw_rate is None and ref.goal[1] > 0.5
    assert not np.allclose(ref.goal, planned)
    assert g.status.as_dict()["stale_plans"] == 1


def test_a_plan_for_an_earlier_goal_is_dropped():
    cfg = stopped()
    f = BoxField(WALL)
    g = Guidance(cfg, f, MOUNT, run_planner=False)
    _tick(g, f, 0.0)
    res = make_plan(cfg, g.requests.latest().value)
    g.reset()  # a new goal
    g.plans.put(res, res.t)
    _tick(g, f, 0.05)
    assert g.status.plans == 0 and g._path is None


def test_planner_task_on_simulated_time_publishes_at_the_modelled_instant():
    cfg = stopped(plan_latency_s=0.1)
    f = BoxField(WALL)
    g = Guidance(cfg, f, MOUNT, run_planner=False)

    async def main():
        clock = SimClock()
        host = SimpleNamespace(clock=clock, stats=RunStats(nominal_period=0.01))
        task = asyncio.get_running_loop().create_task(Daemon._planner_task(host, g))
        landed = []
        for k in range(40):
            t = 0.01 * k
            await clock.advance_to(t)
            _tick(g, f, t)
            item = g.plans.latest()
            if item is not None and (not landed or landed[-1][1] != item.stamp):
                landed.append((t, item.stamp))
        task.cancel()
        return landed, host.stats

    landed, stats = asyncio.run(main())
    assert landed and landed[0] == (pytest.approx(0.1), 0.0)
    # each plan: request instant + 0.1 s, on the grid of the tick that reads it
    assert all(abs(t - (s + 0.1)) < 0.011 for t, s in landed)
    assert len(stats.plan_ms) >= 1 and max(stats.plan_wait_ms.tail(100)) == pytest.approx(100.0)


def test_on_wall_time_the_tick_goes_on_while_a_slow_plan_runs(monkeypatch):
    """The planner on its own thread (WallClock lane "planner"): a plan that takes 0.3 s does not
    hold the 100 Hz tick (each update stays short), and it lands when done."""
    slow = threading.Event()
    real = planner_mod.cost_to_go

    def slow_cost_to_go(*a, **k):
        slow.set()
        time.sleep(0.3)  # GIL released, as in the wavefront's numpy calls
        return real(*a, **k)

    monkeypatch.setattr(planner_mod, "cost_to_go", slow_cost_to_go)
    cfg = stopped()
    f = BoxField(WALL)
    g = Guidance(cfg, f, MOUNT, run_planner=False)
    worst, first_plan, _ = _ticks_on_wall_time(g, f, Daemon._planner_task, 0.8,
                                               lambda ref: g.status.plans > 0)
    assert slow.is_set()
    assert worst < 0.1  # never the 0.3 s of the plan
    assert first_plan is not None and first_plan >= 0.3


def _ticks_on_wall_time(g, f, serve, seconds, landed):
    """100 Hz ticks on a WallClock for ``seconds`` with the daemon task ``serve`` (its
    _planner_task or _field_task) running: (the longest tick s, when ``landed(ref)`` first held
    s after the start or None, the run's stats)."""
    async def main():
        clock = WallClock()
        host = SimpleNamespace(clock=clock, stats=RunStats(nominal_period=0.01))
        task = asyncio.get_running_loop().create_task(serve(host, g))
        t0 = clock.now()
        worst, first = 0.0, None
        try:
            while clock.now() - t0 < seconds:
                c0 = time.perf_counter()
                ref = _tick(g, f, clock.now())  # the daemon's tick passes the clock's time
                worst = max(worst, time.perf_counter() - c0)
                if first is None and landed(ref):
                    first = clock.now() - t0
                await clock.sleep(0.01)
        finally:
            task.cancel()
            clock.close()
        return worst, first, host.stats

    return asyncio.run(main())


def _positions(res):
    return np.asarray(res.log.p).tobytes(), [(e["t"], e["kind"]) for e in res.events]


@pytest.mark.parametrize("engine", ["daemon", "direct"])
def test_two_lockstep_runs_with_the_planner_are_identical(engine):
    from test_guidance_closed_loop import SPEC, small_behind_wall

    from tools.sim.episode import simulate

    spec = replace(SPEC, engine=engine, max_time=14.0)
    a, b = simulate(spec, small_behind_wall()), simulate(spec, small_behind_wall())
    assert a.outcome == b.outcome and a.t_end == b.t_end
    assert _positions(a) == _positions(b)
    assert any(e["kind"] in ("stall", "align", "scan", "explore") for e in a.events) or \
        np.abs(np.asarray(a.log.p)[:, 1]).max() > 1.0  # the layer did step in


def test_the_tick_never_queries_the_field_when_the_field_task_serves_it(monkeypatch):
    # run_field=False (the daemon): the tick only asks (a frozen field in the query slot) and
    # selects once a sample lands; the 75 rays through the head run where the query is served
    from colpred_daemon.control.guidance.sampling import sample_field

    f = BoxField(WALL)
    g = Guidance(stopped(), f, MOUNT, run_planner=False, run_field=False)
    real_free = f.free
    monkeypatch.setattr(f, "free", lambda pts: (_ for _ in ()).throw(
        AssertionError("field queried inside the control tick")))
    refs = [_tick(g, f, 0.01 * k) for k in range(20)]
    assert g.queries.seq >= 2 and g.samples.latest() is None
    assert all(r.mode == "direct" and np.allclose(r.goal, GOAL) for r in refs)  # nothing known yet
    monkeypatch.setattr(f, "free", real_free)
    q = g.queries.latest().value
    g.samples.put(sample_field(g.cfg, q), q.t)  # served elsewhere (the daemon's field task)
    monkeypatch.setattr(f, "free", lambda pts: (_ for _ in ()).throw(AssertionError("in tick")))
    ref = g.update(0.2, P0, quat_from_euler(0.0, 0.0, 0.0), np.zeros(3), GOAL, 1.5)
    assert ref.mode == DETOUR  # the wall in the sample: the line is blocked
    r, c, _ = g.map.index(np.array([[1.0, 0.0]]))
    assert g.map.state[r[0], c[0]] == 1  # and the map marked from it (FREE before the wall)


def test_on_wall_time_the_tick_goes_on_while_slow_field_rays_run():
    """The field task on the planner lane (its own thread): rays that take 0.2 s per image do not
    hold the tick, and the selection follows when the sample lands."""
    f = BoxField(WALL)
    slow_free = f.free

    def slow(pts):
        time.sleep(0.2)
        return slow_free(pts)

    f.free = slow
    g = Guidance(stopped(), f, MOUNT, run_planner=False, run_field=False)
    worst, first, stats = _ticks_on_wall_time(g, f, Daemon._field_task, 0.9,
                                              lambda ref: ref.mode == DETOUR)
    assert worst < 0.1  # never the 0.2 s (x2 queries) of the rays
    assert first is not None and first >= 0.2
    assert len(stats.field_ms) >= 1 and stats.field_ms.tail(10)[0] >= 200.0


def test_a_frozen_network_field_answers_for_its_image():
    from colpred_daemon.control.controller import ImageField
    from colpred_daemon.control.guidance import NetworkField
    from colpred_daemon.geometry import Pose

    class DepthHead:  # logit = depth in the image's camera frame - theta[0]
        def logit_np(self, p_c0, c0_pos, c0_rot, theta):
            return p_c0[:, 2] - theta[0]

    class Ctrl:
        free_logit = 0.0
        head = None

        def __init__(self):
            self.set(2.0)

        def set(self, reach):  # a new image: free up to `reach` m ahead (camera looks along x)
            rot = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
            self.img = ImageField(DepthHead(), np.array([reach]), Pose.identity(), rot, 0.0)

        def image_field(self):
            return self.img

        def collision_logits(self, pts):
            return self.img.logits(pts)

    ctrl = Ctrl()
    live = NetworkField(ctrl)
    frozen = live.frozen()
    pts = np.array([[1.5, 0.0, 0.0], [2.5, 0.0, 0.0]])
    assert live.free(pts).tolist() == [True, False] == frozen.free(pts).tolist()
    ctrl.set(3.0)  # the next image arrives
    assert live.free(pts).tolist() == [True, True]
    assert frozen.free(pts).tolist() == [True, False]  # still the image it was frozen with


def test_the_leash_widens_to_its_cap_and_no_further_when_plans_keep_failing():
    # the goal walled in on every side: no path at any leash. Each failed plan widened the
    # leash eightfold, and the layer kept the widest: 1e47 m after a while in a corridor
    from colpred_daemon.control.guidance.occupancy import OccupancyMap
    from colpred_daemon.control.guidance.planner import PlanRequest

    cfg = stopped()
    m = OccupancyMap(0.2, 40.0, 60.0)
    xs, ys = np.meshgrid(np.arange(-1.0, 7.01, 0.1), np.arange(-4.0, 4.01, 0.1))
    m.mark_free(np.stack([xs.ravel(), ys.ravel()], axis=1), 0.0)
    ring = [(5.0, 7.0, -1.0, -0.6), (5.0, 7.0, 0.6, 1.0), (5.0, 5.4, -1.0, 1.0),
            (6.6, 7.0, -1.0, 1.0)]  # a closed box around the goal at (6, 0)
    for x0, x1, y0, y1 in ring:
        xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, 0.1), np.arange(y0, y1 + 1e-9, 0.1))
        m.mark_blocked(np.stack([xs.ravel(), ys.ravel()], axis=1), 0.0)
    goal = np.array([6.0, 0.0, Z])
    leash = (P0[:2].copy(), cfg.leash_m)
    widths = []
    for k in range(6):
        res = make_plan(cfg, PlanRequest(1, 0.1 * k, P0.copy(), goal, leash, None,
                                         m.snapshot(0.0)))
        assert res.plan is None and not res.path  # nothing reachable: no path
        leash = res.leash  # what the layer keeps for the next request
        widths.append(leash[1])
    assert widths[0] == 4 * cfg.leash_m  # doubled twice within one plan, as before ...
    assert max(widths) == cfg.leash_max_m  # ... but bounded
    assert widths[-1] == widths[1]


def test_the_leash_cap_is_validated():
    with pytest.raises(ValueError, match="leash_max_m"):
        stopped(leash_m=4.5, leash_max_m=4.0).validate()


def _wall_map(y_right: float, y_left: float):
    """A seen wall across x 2.0-2.6 from y_right to y_left, the space in front of it free, the
    rest unknown (optimistic)."""
    from colpred_daemon.control.guidance.occupancy import OccupancyMap
    m = OccupancyMap(0.2, 40.0, 60.0)
    xs, ys = np.meshgrid(np.arange(0.0, 1.95, 0.1), np.arange(-3.0, 3.01, 0.1))
    m.mark_free(np.stack([xs.ravel(), ys.ravel()], axis=1), 0.0)
    xs, ys = np.meshgrid(np.arange(2.0, 2.61, 0.1), np.arange(y_right, y_left + 1e-9, 0.1))
    m.mark_blocked(np.stack([xs.ravel(), ys.ravel()], axis=1), 0.0)
    return m.snapshot(0.0)


def test_a_path_round_the_other_side_must_be_side_margin_cheaper():
    from colpred_daemon.control.guidance.planner import PlanRequest, path_side
    cam, goal = np.array([1.0, 0.0, Z]), np.array([6.0, 0.0, Z])
    leash = (cam[:2].copy(), 4.5)

    def side(snap, held, margin=3.0):
        req = PlanRequest(1, 0.0, cam, goal, leash, None, snap, held)
        res = make_plan(stopped(side_margin_m=margin), req)
        assert res.path and res.side == path_side(leash[0], goal, res.path)
        return res.side

    near_right = _wall_map(-1.0, 1.6)  # the right end 0.6 m nearer: right is cheaper
    assert side(near_right, 0.0) == -1.0  # nothing held: the cheaper side
    assert side(near_right, 1.0) == 1.0  # left held, left at most 3 m dearer: kept
    assert side(near_right, 1.0, margin=0.0) == -1.0  # the rule off
    far_left = _wall_map(-1.0, 4.0)  # left 3 m farther round: much dearer
    assert side(far_left, 1.0) == -1.0


def test_the_layer_holds_the_side_its_plans_went_round_for_this_goal():
    f = BoxField(WALL)  # its near end 0.6 m left of the line: the plans go left
    g = Guidance(stopped(), f, MOUNT)
    for k in range(5):
        _tick(g, f, 0.1 * k)
    assert g._side == 1.0 and g.requests.latest().value.side == 1.0
    g.reset()  # a new goal: no side held
    assert g._side == 0.0


@pytest.mark.parametrize("map_depth_m, seen", [(0.0, False), (4.5, True)])
def test_map_rays_reach_map_depth_m_and_show_an_opening_seen_from_afar(map_depth_m, seen):
    # A wall 3.5 m ahead with an opening 2 m off the line: on the approach the camera sees
    # through it, but only rays deeper than 3.5 m (the default look_ahead_m is 3) reach it
    from colpred_daemon.control.guidance.sampling import FieldQuery, sample_field

    cfg = stopped(map_depth_m=map_depth_m)
    assert cfg.map_depth == (map_depth_m or cfg.look_ahead_m)
    f = BoxField([(3.5, 3.7, -9.0, 1.5), (3.5, 3.7, 2.7, 9.0)])
    cam = f.view().p
    s = sample_field(cfg, FieldQuery(1, 0.0, cam, GOAL, f, f.view()))
    assert s.map_ds[-1] == pytest.approx(cfg.map_depth, abs=cfg.map_step_m)
    g = Guidance(cfg, f, MOUNT)
    g.map.observe(cam, s.map_yaws, s.map_ds, s.map_ok, 0.0, cfg.map_fill_m)
    r, c, _ = g.map.index(np.array([[3.6, 2.1], [3.6, 0.0]]))  # in the opening; in the wall
    through, wall = g.map.state[r, c]
    assert bool(through == 1) is seen  # FREE through the opening only with the deeper rays
    assert wall == (2 if seen else 0)  # the wall BLOCKED; beyond 3 m rays, not reached


def test_map_depth_m_is_validated():
    with pytest.raises(ValueError, match="map_depth_m"):
        stopped(map_depth_m=-1.0).validate()
