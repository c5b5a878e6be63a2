"""The guidance layer: mission goal + state + the image's collision field -> the NMPC's reference.

Each control tick :meth:`Guidance.update` returns a :class:`Reference`; the daemon hands the NMPC
``set_goal(reference.goal, reference.speed)`` and the NMPC, with its network constraint, stays the
safety layer underneath. With ``reference.yaw_rate`` set the command is zero velocity plus that
yaw rate instead (a turn in place: translation-free, so safe without the NMPC).

Each new image's rays (the survey's and the map's) are asked for on a frozen copy of its field
and come back as a sample (:mod:`.sampling`: inside the tick, or off it in the daemon); the
selection runs on each sample.

Modes:
* ``direct``  the straight line to the goal is in view and free (and, once a detour toward it
              is on, not blocked in the map beyond the sensing range): the mission goal itself;
* ``detour``  it is not, and the vehicle has been below ``intervene_speed`` x speed for
              ``intervene_s`` (while it keeps a pace, or slows for a moment, the NMPC
              copes, e.g. with pillars): a sub-goal along the path
              over the local map (:mod:`.occupancy`; lined up with a narrow passage first,
              braking before a sharp turn, stopping every ``look_every_m`` to look toward a
              hidden goal), or without a path the best open heading (:mod:`.selector`),
              re-chosen at ``rate_hz`` with every new image;
* ``scan``    no ray in view is open up to the sensing range: turn in place (the camera sees
              +-45 deg), toward the goal first, the other way where memory says it is blocked,
              until a way no longer than the distance + ``scan_accept_m`` shows; after a whole
              turn without one, turn to the best way seen;
* ``align``   the reference is far off the heading and the vehicle nearly stopped, or the goal
              is near (``look_at_goal_m``) but out of view: turn toward it (the NMPC's velocity
              cost has no yaw gradient at v = 0, so it would hover; following the view's edge
              around a near goal would orbit it); a turn ends facing the heading it started
              for, whatever the plans say meanwhile;
* ``explore`` after a stall: up to ``explore_s`` (or ``explore_distance_m`` away from the
              stall) the goal weighs little in the choice, visited cells and blocked headings
              (:mod:`.memory`) as much as ever; no new stall is detected meanwhile.
A stall is no progress for ``stall_window_s`` (toward the goal, or down the plan's cost-to-go),
or at once a path's sub-goal that the vehicle crawls toward for ``refuse_s`` (the way refused).
Events (``stall``, ``escape``, mode changes) are returned with the reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...geometry import CameraMount
from ...runtime.slots import Slot
from ...geometry.frames import quat_to_euler, quat_to_rot
from .config import GuidanceConfig
from .facing import turn_rate
from .field import CollisionField, frozen
from .memory import Memory
from .occupancy import OccupancyMap
from .planner import (REACHED_M, LockstepPlanner, Passage, PlanRequest, PlanResult, lookahead_point,
                      plan_age)
from .progress import StallDetector
from .sampling import FieldQuery, FieldSample
from .selector import Survey, SurveyRays, score, wrap

DIRECT, DETOUR, SCAN, ALIGN, EXPLORE = "direct", "detour", "scan", "align", "explore"


@dataclass(frozen=True)
class GuidanceEvent:
    kind: str  # "stall" | "escape" | a mode entered: "scan" | "align" | "explore"
    detail: str


@dataclass(frozen=True)
class Reference:
    goal: np.ndarray  # sub-goal in the odometry/world frame (W)
    speed: float
    mode: str
    yaw_rate: float | None = None  # rad/s, ENU (counter-clockwise seen from above); None = NMPC
    events: tuple[GuidanceEvent, ...] = ()


@dataclass
class GuidanceStatus:
    mode: str = DIRECT
    stalls: int = 0
    escapes: int = 0
    scans: int = 0
    subgoal: list[float] | None = None
    plans: int = 0  # plans the tick has taken up (planner.py)
    stale_plans: int = 0  # times the newest plan was found too old to use (a fallback)
    plan_age_s: float | None = None  # age of the newest plan the tick has read

    def as_dict(self) -> dict:
        return {"mode": self.mode, "stalls": self.stalls, "escapes": self.escapes,
                "scans": self.scans, "subgoal": self.subgoal, "plans": self.plans,
                "stale_plans": self.stale_plans, "plan_age_s": self.plan_age_s}


@dataclass
class Guidance:
    cfg: GuidanceConfig
    field: CollisionField
    mount: CameraMount = field(default_factory=CameraMount)
    # True: update() advances the planner step itself at each tick (LockstepPlanner; the
    # simulator's direct engine, tests). False: someone else serves ``requests`` into ``plans``
    # (the daemon's planner task, on its own thread); the tick only reads the newest plan.
    run_planner: bool = True
    # True: update() samples the image's field rays itself, at once (the same instant as the
    # query). False: someone else serves ``queries`` into ``samples`` (the daemon's field task,
    # on the planner lane); the tick marks its map and selects when a sample lands.
    run_field: bool = True

    def __post_init__(self) -> None:
        self.cfg.validate()
        self.memory = Memory(self.cfg.cell_m, self.cfg.half_life_s)
        self.stall = StallDetector(self.cfg.stall_window_s, self.cfg.stall_progress_m,
                                   self.cfg.stall_travel_m)
        self.status = GuidanceStatus()
        self.map = OccupancyMap(self.cfg.map_cell_m, self.cfg.map_size_m, self.cfg.map_forget_s)
        # the only coupling with the planner: latest-value slots, a request out, a plan back
        self.requests: Slot[PlanRequest] = Slot("plan_request")
        self.plans: Slot[PlanResult] = Slot("plan")
        self.queries: Slot[FieldQuery] = Slot("field_query")
        self.samples: Slot[FieldSample] = Slot("field_sample")
        self.planner = LockstepPlanner(self.cfg, self.requests, self.plans, self.queries,
                                       self.samples)
        self._sample_seq = 0
        self._epoch = 0
        self.reset()

    def reset(self) -> None:
        """A new mission goal: forget the sub-goal and the progress record (memory stays); plans
        asked for before are dropped when they land (another epoch)."""
        self._epoch += 1
        self._plan: PlanResult | None = None  # the newest plan taken up for this goal
        self._plan_fresh = False
        self._first_request_t: float | None = None
        self.mode = DIRECT
        self._ref: Reference | None = None
        self._last_t: float | None = None
        self._next_select = -math.inf
        self._view = None
        self._explore_until = -math.inf
        self._stall_p = np.zeros(3)
        self._scan_dir = 1.0
        self._last_look = -math.inf
        self._turn_to: tuple[float, float] | None = None  # (world yaw, deadline) of a turn
        self._scan_turned = 0.0
        self._scan_best: tuple[float, float] | None = None  # (cost, yaw) seen during a scan
        self._chosen_yaw: float | None = None
        self._path: tuple[np.ndarray, ...] | None = None
        self._next_plan = -math.inf  # when the tick next asks for a plan
        self._sub: np.ndarray | None = None
        self._leash: tuple[np.ndarray, float] | None = None  # (anchor, radius) for this goal
        self._field = None  # the last cost-to-go field
        self._look_p = np.full(3, np.inf)  # where the goal was last in view (or looked at)
        self._slow_since: float | None = None  # below intervene_speed x speed since then
        self._paced = False  # at intervene_speed x speed once since the goal was set
        # a turn in place toward the reference: (world yaw it turns to, way round, deadline,
        # the reference it turns toward); after it, that reference held: (it, until)
        self._align_turn: tuple[float, float, float, np.ndarray] | None = None
        self._held: tuple[np.ndarray, float] | None = None
        self._progress_p: np.ndarray | None = None  # where progress along the path was last made
        self._refused_since: float | None = None  # slow on a path's sub-goal since then
        self._passage: tuple[Passage, float] | None = None  # the last passage a plan found, when
        self._side = 0.0  # the side of the line to the goal the plans go round (planner.py)
        self._through: np.ndarray | None = None  # the axis of the passage led through now
        self._closing: tuple[float, np.ndarray, np.ndarray] | None = None  # (since, where, axis)
        self.stall.reset(math.inf, 0.0)

    # -- the tick --------------------------------------------------------------------------
    def update(self, t: float, p: np.ndarray, q: np.ndarray, v: np.ndarray, goal: np.ndarray,
               speed: float) -> Reference:
        cfg = self.cfg
        p, goal = np.asarray(p, float), np.asarray(goal, float)
        events: list[GuidanceEvent] = []
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        if cfg.planner and self.run_planner:
            self.planner.advance(t)  # publishes a plan that is due (never computes one here
            # unless it was asked for at an earlier tick: see LockstepPlanner)
        self.memory.visit(p, t, dt)
        if cfg.planner:
            self.map.mark_free(p[None, :], t)  # where the vehicle is, it may be
        _, _, yaw = quat_to_euler(q)
        dist = float(np.hypot(*(goal[:2] - p[:2])))
        exploring = t < self._explore_until
        if self._path_progress(p):
            # Progress along the path is progress: backing out of a dead end lengthens the
            # straight distance while the way to the goal gets shorter (that was a stall, 6 s
            # into every way out of a U, and the exploration after it led back in).
            self.stall.restart(dist, t, p)
        if not exploring and self.stall.update(dist, t, p):
            self.status.stalls += 1
            self._explore_until = t + cfg.explore_s
            self._stall_p = p.copy()
            self._progress_p = None
            self._side = 0.0  # the way round that side stalled: either side again
            self._refused_since = None  # the way it was led is blocked below: a new window
            # what led here is blocked from this cell: the goal's heading and the current one
            gy = math.atan2(goal[1] - p[1], goal[0] - p[0])
            for y in (gy, yaw):
                self.memory.mark_blocked(p, y, t, 1.0)
            if cfg.planner:
                self._block_ahead(p, t)
            events.append(GuidanceEvent("stall", f"no {cfg.stall_progress_m:g} m of progress in "
                                        f"{cfg.stall_window_s:g} s at {dist:.2f} m from the goal "
                                        f"(mode {self.mode})"))
        if exploring and t >= self._explore_until:  # explored for explore_s: look for progress
            self.stall.restart(dist, t, p)
        if self.stall.escaped(dist):
            self.status.escapes += 1
            events.append(GuidanceEvent("escape", f"progress again: {dist:.2f} m from the goal"))
        if self.mode == SCAN and self._ref is not None and self._ref.yaw_rate is not None:
            self._scan_turned += abs(self._ref.yaw_rate) * dt
        view = self.field.view()
        if view is not None and view is not self._view and t >= self._next_select:
            # a new image: ask for its rays, on its field frozen (served off the tick by the
            # daemon's field task; by the lockstep planner right here, at this instant)
            self._view = view
            self._next_select = t + 1.0 / cfg.rate_hz
            cam = p + quat_to_rot(q) @ np.asarray(self.mount.position, float)
            self.queries.put(FieldQuery(self._epoch, t, cam, goal.copy(), frozen(self.field),
                                        view), t)
            if self.run_field:
                self.planner.sample()
        sample = self._take_sample(t)
        if self._ref is None or sample is not None:
            if cfg.planner and sample is not None and sample.survey is not None:
                self.map.observe(sample.survey.origin, sample.map_yaws, sample.map_ds,
                                 sample.map_ok, sample.t, cfg.map_fill_m)
            rays = None if sample is None else sample.survey
            cam = (p + quat_to_rot(q) @ np.asarray(self.mount.position, float)) if rays is None \
                else rays.origin
            self._ref = self._select(t, cam, goal, speed, yaw, float(np.hypot(*v[:2])), rays)
            if cfg.planner and self.run_planner:
                self.planner.advance(t)  # a request of this tick is taken at this instant,
                # as the daemon's planner task takes it right after the tick
        ref = self._align(t, self._ref, p, yaw, float(np.hypot(*v[:2])), speed)
        if self._refused(t, p, ref, float(np.hypot(*v[:2]))):
            self.status.stalls += 1
            self._block_ahead(p, t)
            self.stall.restart(dist, t, p)
            events.append(GuidanceEvent("stall", f"way refused: below {cfg.refuse_speed:g} m/s "
                                        f"for {cfg.refuse_s:g} s toward the sub-goal at "
                                        f"{dist:.2f} m from the goal (mode {ref.mode})"))
        if ref.mode != self.status.mode:
            if ref.mode in (SCAN, ALIGN, EXPLORE):  # direct <-> detour flips are status only
                events.append(GuidanceEvent(ref.mode, f"{self.status.mode}->{ref.mode} at "
                                            f"{dist:.2f} m from the goal"))
            if ref.mode == SCAN:
                self.status.scans += 1
            self.status.mode = ref.mode
        self.status.subgoal = [round(float(c), 3) for c in ref.goal]
        if int(t) != int(t - dt):
            self.memory.forget_old(t)
        return Reference(ref.goal, ref.speed, ref.mode, ref.yaw_rate, tuple(events))

    # -- choosing -----------------------------------------------------------------------------
    def _take_sample(self, t: float) -> FieldSample | None:
        """The newest field sample not used yet, for this goal and not older than
        ``plan_max_age_s`` (a stuck field task: no selection until one lands; the last reference
        and the NMPC's constraint meanwhile)."""
        item = self.samples.latest()
        if item is None or item.seq <= self._sample_seq:
            return None
        self._sample_seq = item.seq
        res = item.value
        if res.epoch != self._epoch or t - res.t > self.cfg.plan_max_age_s:
            return None
        return res

    def _select(self, t: float, cam: np.ndarray, goal: np.ndarray, speed: float, yaw: float,
                v_h: float, rays: SurveyRays | None) -> Reference:
        cfg = self.cfg
        exploring = t < self._explore_until
        if exploring and float(np.hypot(*(cam[:2] - self._stall_p[:2]))) > cfg.explore_distance_m:
            self._explore_until = -math.inf  # far enough from where it stalled: back to the goal
            self.stall.restart(float(np.hypot(*(goal[:2] - cam[:2]))), t, cam)
            exploring = False
        if cfg.planner and self._leash is not None:
            self._ask_plan(t, cam, goal)  # a detour is on: plan during turns in place too, so
            # that the path is fresh when the turn ends (a stale one fell back to the ray
            # selector for a tick, whose ray led back into the dead end it had turned from)
        if self._turn_to is not None:  # a turn in place toward a chosen heading goes on
            target, deadline = self._turn_to
            err = wrap(target - yaw)
            if abs(err) > 0.3 and t < deadline:
                return Reference(goal, speed, ALIGN, math.copysign(cfg.scan_yaw_rate, err))
            self._turn_to = None
        w_goal = cfg.explore_goal_weight if exploring else 1.0
        s: Survey | None = None if rays is None else score(
            rays, cfg, goal, self.memory, t, self.field.half_fov, w_goal, self._chosen_yaw)
        if s is None:  # no image (or no sample of one) yet: the NMPC holds anyway
            return Reference(goal, speed, DIRECT)
        if s.goal_in_view:
            self._look_p = cam.copy()  # look_every_m counts from the last view of the goal
        line_free = s.goal_line_free
        if line_free and cfg.planner and self._leash is not None:
            # the first look_ahead_m are free in view, but the map may know what lies beyond:
            # the closed end of the pocket it has just left (flown straight back into, again)
            line_free = not self.map.blocked_between(cam, goal, t, cfg.look_ahead_m)
        if line_free and not exploring:
            self._chosen_yaw = None
            return Reference(goal, speed, DIRECT)
        slow = v_h < cfg.intervene_speed * speed
        if not slow:
            self._slow_since = None
            self._paced = True
        elif self._slow_since is None:
            self._slow_since = t
        grace = cfg.intervene_s if self._paced else cfg.start_grace_s
        if (self.mode == DIRECT and not exploring and self._turn_to is None
                and (not slow or t - self._slow_since < grace)):
            # The line is blocked but the NMPC keeps its pace (a pillar it swerves around):
            # it copes; the layer steps in once it slows down in front of what blocks the way,
            # or, after a new goal, once it has not got going in start_grace_s.
            return Reference(goal, speed, DIRECT)
        dist = float(np.hypot(*(goal[:2] - cam[:2])))
        goal_yaw = math.atan2(goal[1] - cam[1], goal[0] - cam[0])
        if (not s.goal_in_view and dist < cfg.look_at_goal_m and not exploring
                and self.memory.blocked(cam, goal_yaw, t) < 0.5
                and t - self._last_look >= cfg.look_interval_s
                and not (cfg.planner and self.map.blocked_between(cam, goal, t))):
            # The goal near but out of view: following the view's edge would orbit (pure pursuit at a fixed bearing is a circle); stop
            # and turn to look, unless the goal was seen blocked from this cell already, was
            # looked at just now, or the map has a wall between (the closed end of the dead
            # end it is turning away from: the look showed it again, 2.5 s, dead end 1008).
            self._last_look = t
            return self._turn(t, goal_yaw, yaw, goal, speed)
        if (cfg.planner and cfg.look_every_m > 0 and not s.goal_in_view
                and self.mode in (DETOUR, EXPLORE)
                and abs(wrap(goal_yaw - yaw)) <= cfg.look_max_angle
                and float(np.hypot(*(cam[:2] - self._look_p[:2]))) >= cfg.look_every_m):
            # Along a wall the camera looks along the way, the wall (and an opening in it) only
            # at a grazing angle, where the network calls an opening blocked: every
            # look_every_m of detour with the goal out of view, stop and look toward the goal
            # (a turn in place; the map keeps what it shows). Not with the goal behind: on the
            # way out of a dead end that shows the closed end the vehicle has just turned from.
            # Nor when the map's first blocked cell toward the goal was hit head on along about
            # this bearing: the look would show what the map holds (the closed end of the dead
            # end, seen from inside it; three such looks cost dead end 1012 5 s).
            self._look_p = cam.copy()
            if not (cfg.look_known_angle > 0
                    and self.map.first_hit_along(cam, goal, t, cfg.look_known_angle)):
                return self._turn(t, goal_yaw, yaw, goal, speed)
        if cfg.planner:
            sub = self._plan_subgoal(t, cam, goal, yaw)
            if sub is not None:
                self._turn_to = None
                return Reference(sub, speed, EXPLORE if exploring else DETOUR)
            if (self._plan is None and self._first_request_t is not None
                    and t - self._first_request_t <= cfg.plan_max_age_s):
                # the first plan for this goal is on its way (plan_latency_s): meanwhile the
                # goal itself, the NMPC's constraint keeping the slowed vehicle off the obstacle
                # (the ray selector could start a scan for the few ticks until it lands)
                return Reference(goal, speed, EXPLORE if exploring else DETOUR)
        scanning = self.mode == SCAN
        if s.best is not None and scanning and s.best.cost > dist + cfg.scan_accept_m:
            # Looking around: a way much longer than the straight distance is only taken once
            # the whole turn has shown nothing better.
            if self._scan_best is None or s.best.cost < self._scan_best[0]:
                self._scan_best = (s.best.cost, s.best.yaw)
            if self._scan_turned < 2 * math.pi:
                return Reference(goal, speed, SCAN, self._scan_dir * cfg.scan_yaw_rate)
            best_yaw = self._scan_best[1]
            self._scan_best = None
            self.mode = ALIGN  # turn to the best way seen; the survey after it takes it
            return self._turn(t, best_yaw, yaw, goal, speed)
        if s.best is not None:
            self._chosen_yaw = s.best.yaw
            u = np.array([math.cos(s.best.yaw), math.sin(s.best.yaw), 0.0])
            sub = cam + u * max(s.best.free_m, cfg.carrot_m)
            sub[2] = goal[2]
            return Reference(sub, speed, EXPLORE if exploring else DETOUR)
        # Nothing visible is open: look around in place before moving.
        if not scanning:
            self._scan_turned = 0.0
            self._scan_best = None
            gy = math.atan2(goal[1] - cam[1], goal[0] - cam[0])
            d = 1.0 if wrap(gy - yaw) >= 0 else -1.0
            # toward the goal, unless memory says that side was found blocked from here
            side = [self.memory.blocked(cam, yaw + d * a, t) for a in (0.8, 1.6)]
            other = [self.memory.blocked(cam, yaw - d * a, t) for a in (0.8, 1.6)]
            self._scan_dir = -d if sum(side) > sum(other) + 0.5 else d
        self.mode = SCAN
        return Reference(goal, speed, SCAN, self._scan_dir * cfg.scan_yaw_rate)

    # -- the map and its path ----------------------------------------------------------------
    def _block_ahead(self, p: np.ndarray, t: float) -> None:
        """After a stall: the way the vehicle was led (toward the sub-goal) counts as blocked for
        ``stall_block_s`` (the NMPC would not take it: its constraint is the last word)."""
        cfg = self.cfg
        self._passage = None  # a held passage the NMPC would not take is not held any more
        target = self._sub if self._sub is not None else None
        if target is None:
            return
        d = target[:2] - p[:2]
        n = float(np.hypot(*d))
        if n < 1e-6:
            return
        u = d / n
        pts = p[None, :2] + np.arange(0.5, 1.01, 0.1)[:, None] * u[None, :]
        # stamped so that it fades after stall_block_s, not after the map's forget_s
        self.map.mark_blocked(pts, t - cfg.map_forget_s + cfg.stall_block_s)
        self._next_plan = -math.inf

    def _plan_subgoal(self, t: float, cam: np.ndarray, goal: np.ndarray,
                      yaw: float) -> np.ndarray | None:
        """The point ``path_lookahead_m`` along the newest plan's path from the waypoint nearest
        to the camera, pulled back along the path until no blocked cell lies between; None
        without a usable plan (none yet, none within the widest leash, or older than
        ``plan_max_age_s``: the caller falls back to the ray selector). (Following the path,
        not the farthest point in sight: a corner cut short lines the vehicle up badly with an
        opening.) Asks for a new plan at ``plan_rate_hz``; never waits for one."""
        cfg = self.cfg
        self._ask_plan(t, cam, goal)
        self._take_plan(t)
        self._through = None
        if not self._path:
            self._sub = None
            return None
        sub = self._lined_up(t, cam, goal, yaw) if cfg.lineup_m > 0 else None
        if sub is None:
            sub = self._lookahead(t, cam, goal, self._path)
        self._sub = sub
        return sub

    def _ask_plan(self, t: float, cam: np.ndarray, goal: np.ndarray) -> None:
        if t >= self._next_plan:
            self._next_plan = t + 1.0 / self.cfg.plan_rate_hz
            self._request(t, cam, goal)

    def _fresh_field(self):
        """The newest fresh plan's cost-to-go field, or None."""
        if self._plan is None or not self._plan_fresh:
            return None
        return self._plan.plan

    def _path_progress(self, p: np.ndarray) -> bool:
        """True when, on the newest plan's field, the cost-to-go from ``p`` is ``stall_progress_m``
        below that from where progress was last made (one field for both: what the map learns
        meanwhile, which changes the costs by metres, is not progress)."""
        field = self._fresh_field()
        if field is None:
            return False
        if self._progress_p is None:
            self._progress_p = p.copy()
            return False
        now, before = field.cost_from(p), field.cost_from(self._progress_p)
        if not math.isfinite(before):  # the old anchor is blocked or out of this window
            self._progress_p = p.copy()
            return False
        if now <= before - self.cfg.stall_progress_m:
            self._progress_p = p.copy()
            return True
        return False

    def _refused(self, t: float, p: np.ndarray, ref: Reference, v_h: float) -> bool:
        """True once the vehicle has crawled for ``refuse_s`` toward a path's sub-goal (not a
        turn in place, not braking, the sub-goal not reached)."""
        cfg = self.cfg
        following = (cfg.planner and ref.mode in (DETOUR, EXPLORE) and ref.yaw_rate is None
                     and ref.speed > cfg.brake_speed and self._sub is not None
                     and self._fresh_field() is not None
                     and float(np.hypot(*(ref.goal[:2] - p[:2]))) > REACHED_M)
        if self._crawls_through(t, p, following):
            self._refused_since = None
            return True
        if not following or v_h >= cfg.refuse_speed:
            self._refused_since = None
            return False
        if self._refused_since is None:
            self._refused_since = t
        if t - self._refused_since >= cfg.refuse_s:
            self._refused_since = None
            return True
        return False

    def _crawls_through(self, t: float, p: np.ndarray, following: bool) -> bool:
        """True once the vehicle, led through a lined-up passage, has moved less than
        ``refuse_through_speed`` x ``refuse_s`` along its axis in ``refuse_s`` (moving, yet
        not through: the NMPC's constraint edges toward a "passage" it will not take at
        0.2-0.45 m/s, above ``refuse_speed``; dead end 1003 for 4 s, 1014 for 3 s). Along the
        axis, not toward the through sub-goal: the passage's centre, and the sub-goal with it,
        moves by 0.2 m from plan to plan (and a held aim may stand in for it)."""
        cfg, axis = self.cfg, self._through
        if not following or cfg.refuse_through_speed <= 0 or axis is None:
            self._closing = None
            return False
        if self._closing is None or float(axis @ self._closing[2]) < math.cos(math.pi / 4):
            self._closing = (t, p[:2].copy(), axis.copy())  # (another passage: a new window)
            return False
        since, p0, _ = self._closing
        if t - since < cfg.refuse_s:
            return False
        self._closing = None
        return float((p[:2] - p0) @ axis) < cfg.refuse_through_speed * cfg.refuse_s

    def _request(self, t: float, cam: np.ndarray, goal: np.ndarray) -> None:
        """Put a plan request (the map frozen now) in the request slot."""
        snap = self.map.snapshot(t)
        if snap is None:
            return
        if self._leash is None:  # the first detour toward this goal anchors the leash
            self._leash = (cam[:2].copy(), self.cfg.leash_m)
        if self._first_request_t is None:
            self._first_request_t = t
        prev = None if self._sub is None else self._sub.copy()
        self.requests.put(PlanRequest(self._epoch, t, cam.copy(), np.asarray(goal, float).copy(),
                                      self._leash, prev, snap, self._side), t)

    def _take_plan(self, t: float) -> None:
        """Take up the newest plan for this goal, if it is fresh enough; else drop the path."""
        item = self.plans.latest()
        res = item.value if item is not None and item.value.epoch == self._epoch else None
        if res is not None and res is not self._plan:
            self._plan = res
            self.status.plans += 1
            if self._leash is None or res.leash[1] > self._leash[1]:
                self._leash = res.leash  # widened by the planner: it only grows per goal
            if res.side:
                self._side = res.side
        age = plan_age(self._plan, t)
        self.status.plan_age_s = None if self._plan is None else round(age, 3)
        fresh = self._plan is not None and age <= self.cfg.plan_max_age_s
        if self._plan is not None and self._plan_fresh and not fresh:
            self.status.stale_plans += 1
        self._plan_fresh = fresh
        if fresh:
            assert self._plan is not None
            self._field, self._path = self._plan.plan, self._plan.path
        else:
            self._field, self._path = None, None

    def _held_passage(self, t: float, cam: np.ndarray, yaw: float) -> Passage | None:
        """The newest plan's narrow passage; without one, the last passage a plan found, for
        ``passage_hold_s`` after it was last found, while the vehicle is within ``gap_ahead_m``
        of it and it lies within ``passage_hold_angle`` of the heading. (Close in front of a
        slot the network sees its far edges at a slant: the map's one-cell channel through it
        closed for a view and opened again at the next, and each closed view sent the plan
        round the wall's other end: window 1004.) Not once it lies behind the vehicle: a held "passage" between a wall's end and
        the network's stray blocked cells, behind the vehicle as it left a dead end, turned it
        round and sent it back across the mouth (dead end 1072). A stall or a refused way
        forgets it (:meth:`_block_ahead`)."""
        plan = self._plan
        if plan is not None and plan.passage is not None:
            self._passage = (plan.passage, t)
            return plan.passage
        if self._passage is None:
            return None
        passage, seen = self._passage
        rel = passage.centre - cam[:2]
        if (t - seen > self.cfg.passage_hold_s
                or float(np.hypot(*rel)) > self.cfg.gap_ahead_m
                or abs(wrap(math.atan2(rel[1], rel[0]) - yaw)) > self.cfg.passage_hold_angle):
            self._passage = None
            return None
        return passage

    def _lined_up(self, t: float, cam: np.ndarray, goal: np.ndarray,
                  yaw: float) -> np.ndarray | None:
        """A narrow passage on the path ahead (found by the planner, off the tick; held a while,
        see :meth:`_held_passage`): the NMPC's network sees an opening as free only from in
        front of it, and it will not turn into it from alongside; so first a point lineup_m in
        front of its centre on its axis, and once there (within lineup_tol_m of the axis, or
        that point reached: the NMPC brings the vehicle no nearer to a point within
        ``REACHED_M``, it hovered 0.28 m from it for 6 s, window 1014), through it. None if
        there is no passage, its way through leads away from the goal, or the vehicle is in it
        or through (then the path)."""
        cfg, plan = self.cfg, self._plan
        if plan is None or plan.plan is None:
            return None
        passage = self._held_passage(t, cam, yaw)
        if passage is None or float((goal[:2] - passage.centre) @ passage.axis) <= 0.0:
            # (through it away from the goal: not an opening toward it but blocked cells on
            # either side of a wall's end, the axis along the wall; with the vehicle at it,
            # "lined up" sent it 2 m back along the wall: behind_wall 1006)
            return None
        centre, axis = passage.centre, passage.axis
        rel = cam[:2] - centre
        along = float(rel @ axis)  # < 0: in front of the passage
        lateral = abs(float(rel[0] * axis[1] - rel[1] * axis[0]))
        if along > -0.2:
            return None  # in it or through: follow the path
        lineup = centre - axis * cfg.lineup_m
        if along > -cfg.lineup_m:
            # nearer than the lineup point: onto the axis ahead (at 45 deg), not back to it (a
            # turn about to it and one back: 5 s, window 1004); abeam if there is no room
            lineup = centre + axis * min(along + lateral, max(along, -0.4))
        if (lateral <= cfg.lineup_tol_m
                or along > -cfg.lineup_m + 0.4 and lateral <= 2 * cfg.lineup_tol_m
                or float(np.hypot(*(lineup - cam[:2]))) <= REACHED_M):
            target = centre + axis * cfg.path_lookahead_m  # lined up: through it
            self._through = axis.copy()
        else:
            target = lineup
            if plan.plan.clearance(target) <= 0.0:
                return None
        return np.array([target[0], target[1], goal[2]])

    def _lookahead(self, t: float, cam: np.ndarray, goal: np.ndarray,
                   path: tuple[np.ndarray, ...]) -> np.ndarray:
        snap = self.map.snapshot(t)
        assert snap is not None  # a plan exists, so the map does
        return lookahead_point(self.cfg, snap, cam, goal, path)

    def _turn(self, t: float, target: float, yaw: float, goal: np.ndarray,
              speed: float) -> Reference:
        """Start a turn in place to the world heading ``target`` (kept up until it faces it, at
        most the time a half turn takes, twice)."""
        cfg = self.cfg
        self._turn_to = (target, t + 2.0 * math.pi / cfg.scan_yaw_rate)
        return Reference(goal, speed, ALIGN, math.copysign(cfg.scan_yaw_rate, wrap(target - yaw)))

    def _align(self, t: float, ref: Reference, p: np.ndarray, yaw: float, v_h: float,
               speed: float) -> Reference:
        """Turn in place toward a reference far off the heading while (nearly) stopped.

        A turn, once started, goes on toward the heading it started for, the way round it
        started, until it faces that heading (within half ``align_angle``) or the time a whole
        turn takes has passed; the references that come meanwhile (a new plan's sub-goal every
        0.2 s) are taken up once it ends. (Re-aimed at each plan, with the sub-goal flipping
        between ahead and behind as the map changed with the view between two pillars, the
        turn kept its way round toward each new aim and spun full circles: corridor 1004.)"""
        cfg = self.cfg
        self.mode = ref.mode
        if ref.yaw_rate is not None:
            self._align_turn = None
            return ref
        if self._align_turn is not None and self.status.mode == ALIGN:
            target, sign, deadline, aim = self._align_turn
            err = wrap(target - yaw)
            if abs(err) > 0.5 * cfg.align_angle and t < deadline:
                return Reference(ref.goal, speed, ALIGN, math.copysign(turn_rate(cfg, err), sign))
            # it faces what it turned for: it goes there for hold_s, unless a newer sub-goal
            # is in front as well (turned toward each plan's sub-goal in turn, it turned back
            # and forth at the mouth of a dead end for 8 s: dead end 1000)
            self._held = (aim, t + cfg.hold_s)
        self._align_turn = None
        if self._held is not None:
            aim, until = self._held
            if (t < until and ref.mode in (DETOUR, EXPLORE)
                    and float(np.hypot(*(aim[:2] - p[:2]))) > REACHED_M
                    and not (self.cfg.planner and self.map.blocked_between(p, aim, t))):
                # (not across a wall the map has found since the turn: the turn shows what
                # lies that way, and a held aim behind the wall's end kept the vehicle
                # crawling toward it until a stall, whose block then shut the way out:
                # dead end 1072)
                off = wrap(math.atan2(ref.goal[1] - p[1], ref.goal[0] - p[0]) - yaw)
                if abs(off) > cfg.align_angle:
                    ref = Reference(aim, ref.speed, ref.mode)
            else:
                self._held = None
        rel = ref.goal[:2] - p[:2]
        if float(np.hypot(*rel)) <= REACHED_M:
            return ref  # a reference this close is reached: its bearing is noise, no turn for it
        bearing = wrap(math.atan2(rel[1], rel[0]) - yaw)
        if abs(bearing) > cfg.align_angle and v_h < cfg.align_speed:
            sign = math.copysign(1.0, bearing)
            self._align_turn = (wrap(yaw + bearing), sign, t + 2.0 * math.pi / cfg.scan_yaw_rate,
                                ref.goal.copy())
            return Reference(ref.goal, speed, ALIGN, turn_rate(cfg, bearing))
        if abs(bearing) > cfg.align_angle and ref.mode in (DETOUR, EXPLORE):
            # a sharp turn of the path (into an opening beside it) at speed: brake first, then
            # turn in place; in a wide turn the network sees the opening only at an angle,
            # blocked, and the NMPC flies past it
            return Reference(ref.goal, cfg.brake_speed, ref.mode)
        return ref
