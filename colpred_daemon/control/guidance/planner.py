"""Planning off the control tick: the layer's path over its map, at the planner's own instants.

The control tick (:meth:`Guidance.update`) never plans. When it wants a path it puts a
:class:`PlanRequest` in its request slot: a frozen snapshot of the map's labels, the camera, the
goal, the leash and the last sub-goal. A planner step takes the newest request, computes a
:class:`PlanResult` from it alone (:func:`make_plan`, pure) and puts it in the plan slot, stamped
with the request's instant, no sooner than ``plan_latency_s`` after that instant. The tick reads
the newest plan and its age; a plan older than ``plan_max_age_s``, or one for an earlier goal,
is not used (the layer falls back to its ray selector or a scan, the NMPC's constraint
underneath, as when no path exists).

Who runs the planner step:
* the daemon: its own task (``Daemon._planner_task``), the computation on the clock's
  ``planner`` lane (its own thread on wall time; inline, zero simulated time, on a SimClock);
* everyone else (the simulator's direct engine, tests): :class:`LockstepPlanner`, advanced by
  :meth:`Guidance.update` itself at each tick.
Both publish a plan at ``max(request instant + plan_latency_s, when it is done)`` and then take
the newest request, so on simulated time the planner runs at defined instants and a seed gives
the same flight; on wall time the modelled latency is the floor of the real one (the layer sees
the plan ages the simulator showed it, later only when a plan takes longer).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np

from .config import GuidanceConfig
from .occupancy import BLOCKED, MapSnapshot, Plan, cost_to_go
from .sampling import FieldQuery, FieldSample, sample_field

T = TypeVar("T")
# A sub-goal this close to the camera is reached (m): no turn-back hysteresis on it, no refusal.
REACHED_M = 0.5
# A path whose end lies this far (m) to one side of the line from the leash's anchor to the goal
# goes round that side; with a side held, the other side's cells beyond it are shut for the
# search that keeps to the side held.
SIDE_MIN_M = 0.5


class StampedLike(Protocol[T]):  # runtime.slots.Stamped
    value: T
    stamp: float
    seq: int


class LatestSlot(Protocol[T]):
    """What the layer needs of a latest-value slot (:class:`colpred_daemon.runtime.slots.Slot`)."""

    def put(self, value: T, stamp: float) -> "StampedLike[T]": ...

    def latest(self) -> "StampedLike[T] | None": ...


@dataclass(frozen=True)
class PlanRequest:
    epoch: int  # the layer's goal count: a plan for an earlier goal is dropped
    t: float  # the instant the snapshot describes (s, the layer's clock)
    cam: np.ndarray  # camera position (W)
    goal: np.ndarray  # mission goal (W)
    leash: tuple[np.ndarray, float]  # (anchor W xy, radius m)
    previous_subgoal: np.ndarray | None  # the last sub-goal (turn-back hysteresis)
    snapshot: MapSnapshot
    side: float = 0.0  # the side held (+1 left of anchor -> goal, -1 right, 0 none)


@dataclass(frozen=True)
class Passage:
    """A narrow opening on the path: between two blocked cells on either side of it."""

    centre: np.ndarray  # W xy, the middle between the two sides
    axis: np.ndarray  # unit W xy through it, from the vehicle's side to the far one
    width_m: float  # between the two sides' cell centres


@dataclass(frozen=True)
class PlanResult:
    epoch: int
    t: float  # the request's instant: the plan's age is measured from it
    plan: Plan | None  # the cost-to-go field (None: no path within the widest leash)
    path: tuple[np.ndarray, ...]  # cell-centre waypoints (W xy) from the camera's cell
    leash: tuple[np.ndarray, float]  # the leash after widening (it only grows per goal)
    compute_ms: float  # wall time of make_plan
    passage: Passage | None = None  # the first narrow passage on the path ahead, if any
    side: float = 0.0  # the side the path goes round (see path_side)


def lookahead_point(cfg: GuidanceConfig, snapshot: MapSnapshot, cam: np.ndarray, goal: np.ndarray,
                    path: list[np.ndarray] | tuple[np.ndarray, ...]) -> np.ndarray:
    """The point ``path_lookahead_m`` along the path from the waypoint nearest to the camera,
    pulled back along it until no blocked cell lies between it and the camera; the goal itself
    where the path ends at it."""
    pts = np.vstack([cam[None, :2], np.asarray(path)])
    k0 = int(np.argmin(np.hypot(*(pts[1:] - cam[:2]).T))) + 1  # nearest waypoint
    pts = np.vstack([cam[None, :2], pts[k0:]])
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
    k = min(int(np.searchsorted(arc, cfg.path_lookahead_m)), len(pts) - 1)
    while k > 1 and snapshot.blocked_on_segment(cam, pts[k]):
        k -= 1
    dist_goal = float(np.hypot(*(goal[:2] - cam[:2])))
    if arc[-1] < cfg.path_lookahead_m and dist_goal <= arc[-1] + 2 * snapshot.cell_m:
        return np.asarray(goal, float).copy()  # the path ends at the goal itself
    return np.array([pts[k][0], pts[k][1], goal[2]])


def make_plan(cfg: GuidanceConfig, req: PlanRequest) -> PlanResult:
    """The path for one request, from the request alone (safe on another thread).

    With nothing reachable inside the leash it searches twice as wide, up to twice and never
    wider than ``leash_max_m`` (the side it went along is known out to the leash by then, so the
    other side comes first; the leash returned is the widest one searched). A path that
    turns back on the last sub-goal is replaced by the way via that sub-goal unless it is
    ``switch_margin_m`` cheaper (what the camera shows as it turns must not flip the vehicle
    from side to side), while no blocked cell lies between the camera and that sub-goal. A path
    round the other side of the line to the goal than the side held (``req.side``) is taken
    only if the best way round the side held is ``side_margin_m`` dearer."""
    t0 = time.perf_counter()
    cam, goal, leash = req.cam, req.goal, req.leash
    cells = int(3 * cfg.path_lookahead_m / cfg.map_cell_m) + 10
    field: Plan | None = None
    for _ in range(3):
        field = cost_to_go(req.snapshot, cam, goal, req.t, cfg.plan_radius_m, cfg.unknown_cost,
                           cfg.near_cost, cfg.near_band_m, leash)
        wider = min(2.0 * leash[1], cfg.leash_max_m)
        if field is not None or wider <= leash[1]:
            break
        leash = (leash[0], wider)
    path: list[np.ndarray] = [] if field is None else field.path_from(cam, cells)
    side = path_side(leash[0], goal, path)
    if field is not None and cfg.side_margin_m > 0 and req.side and side == -req.side:
        # The new path goes round the other side. With both ends of a long wall out of view
        # the unknown beyond each looks alike and the cheaper one changed with each view: the
        # plans flipped from end to end every few seconds (window 1004, 1013). The side held
        # is kept while its own best way is at most side_margin_m dearer.
        kept = cost_to_go(_shut_side(req.snapshot, leash[0], goal, -req.side), cam, goal,
                          req.t, cfg.plan_radius_m, cfg.unknown_cost, cfg.near_cost,
                          cfg.near_band_m, leash)
        if kept is not None and kept.cost_from(cam) <= field.cost_from(cam) + cfg.side_margin_m:
            field, path, side = kept, kept.path_from(cam, cells), req.side
    old = req.previous_subgoal
    if (field is not None and old is not None and path
            and float(np.hypot(*(old[:2] - cam[:2]))) > REACHED_M
            and not req.snapshot.blocked_on_segment(cam, old)):
        # (only while the last sub-goal is ahead and in sight. Reached, its bearing is noise:
        # held on one plan and not on the next, the sub-goal flipped, and the turn in place
        # with it, for seconds. Across a wall the map has found since, the straight way to it
        # is no way: held, it kept the vehicle pressed against the corner of a dead end)
        new_dir = lookahead_point(cfg, req.snapshot, cam, goal, path)[:2] - cam[:2]
        old_dir = old[:2] - cam[:2]
        if float(new_dir @ old_dir) < 0.0:  # the new way turns back on the last one
            via_old = field.cost_from(old) + float(np.hypot(*old_dir))
            if via_old <= field.cost_from(cam) + cfg.switch_margin_m:
                path = [old[:2].copy()] + field.path_from(old, cells)
    passage = find_passage(cfg, field, path, cam) if field is not None and path else None
    return PlanResult(req.epoch, req.t, field, tuple(path), leash,
                      (time.perf_counter() - t0) * 1e3, passage, side)


def _lateral(anchor: np.ndarray, goal: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Signed distance (m) of W xy points (..., 2) left of the line anchor -> goal."""
    d = np.asarray(goal, float)[:2] - np.asarray(anchor, float)[:2]
    u = d / max(float(np.hypot(*d)), 1e-9)
    rel = np.asarray(pts, float)[..., :2] - np.asarray(anchor, float)[:2]
    return u[0] * rel[..., 1] - u[1] * rel[..., 0]


def path_side(anchor: np.ndarray, goal: np.ndarray,
              path: list[np.ndarray] | tuple[np.ndarray, ...], skip: int = 5) -> float:
    """+1 / -1: the path's point farthest off the line from the leash's anchor (where the detour
    began) to the goal lies more than SIDE_MIN_M left / right of it; 0 otherwise (no path, or
    along the line). The first ``skip`` waypoints do not count (they say where the vehicle
    is, not where the path goes round; the path ends at the goal, on the line)."""
    pts = np.asarray(path, float)[skip:] if len(path) > skip else np.asarray(path, float)
    if not len(pts):
        return 0.0
    lat = _lateral(anchor, goal, pts)
    far = float(lat[int(np.argmax(np.abs(lat)))])
    return 0.0 if abs(far) < SIDE_MIN_M else math.copysign(1.0, far)


def _shut_side(snap: MapSnapshot, anchor: np.ndarray, goal: np.ndarray,
               side: float) -> MapSnapshot:
    """The snapshot with the cells more than SIDE_MIN_M to ``side`` of the line blocked."""
    idx = (np.arange(snap.n) + 0.5) * snap.cell_m
    centres = np.stack(np.meshgrid(snap.origin[0] + idx, snap.origin[1] + idx), axis=-1)
    shut = side * _lateral(anchor, goal, centres) > SIDE_MIN_M  # (row = y, col = x)
    return MapSnapshot(snap.origin, snap.cell_m, snap.n,
                       np.where(shut, np.int8(BLOCKED), snap.frozen).astype(np.int8))


def find_passage(cfg: GuidanceConfig, field: Plan, path: list[np.ndarray],
                 cam: np.ndarray, reach_m: float = 1.5, band_m: float = 0.6) -> Passage | None:
    """The first narrow passage on the path within ``gap_ahead_m``: around the path point of
    least clearance (below ``gap_clear_m``) in the first narrow stretch, the blocked cells
    within ``reach_m``. Their principal direction is the line of what the passage cuts through
    (a wall, or the two posts of a gap); the axis is perpendicular to it. Across, the nearest
    blocked cell on either side along that line (within ``band_m`` of it) bound the opening,
    and the centre is their middle. (The path enters an opening seen late at an angle hugging
    its near edge; aimed along the path, the sub-goal sat on that edge, and the NMPC, whose
    network sees the opening free only from in front, stopped there. The two nearest blocked
    cells alone gave a skewed axis: the network's blocked band is 0.5-1 m thick and ragged.)
    None without one, or with blocked cells on one side only (a path along a wall)."""
    pts = np.vstack([cam[None, :2], np.asarray(path)])
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
    clear = np.array([field.clearance(w) for w in pts])
    ahead = (arc <= cfg.gap_ahead_m) & (arc >= 0.3)
    narrow = np.flatnonzero(ahead & (clear < cfg.gap_clear_m) & (clear > 0.0))
    if len(narrow) == 0:
        return None
    stretch = narrow[arc[narrow] <= arc[narrow[0]] + 1.0]
    c = pts[int(stretch[np.argmin(clear[stretch])])]
    near = field.centres[field.blocked]
    near = near[np.hypot(*(near - c).T) <= reach_m]
    if len(near) < 3:
        return None
    rel = near - near.mean(axis=0)
    _, vecs = np.linalg.eigh(rel.T @ rel)
    line = vecs[:, -1]  # the principal direction of the blocked cells
    axis = np.array([-line[1], line[0]])
    off = near - c
    band = np.abs(off @ axis) <= band_m
    s_along = off[band] @ line
    below, above = s_along[s_along < 0.0], s_along[s_along > 0.0]
    if len(below) == 0 or len(above) == 0:
        return None
    lo, hi = float(below.max()), float(above.min())
    centre = c + line * 0.5 * (lo + hi)
    if field.clearance(centre) <= 0.0:
        return None
    if float(axis @ (centre - cam[:2])) < 0.0:
        axis = -axis  # from the vehicle's side through to the far one
    return Passage(centre, axis, hi - lo)


class LockstepPlanner(Generic[T]):
    """The planner step on the caller's clock: :meth:`advance` at every tick. One plan at a
    time: the newest request is computed at the first ``advance`` that sees it, and published
    at the first ``advance`` at or after ``max(its instant + latency_s, when it was taken)``;
    requests put meanwhile are superseded by the newest (latest-value slots, no queue)."""

    def __init__(self, cfg: GuidanceConfig, requests: LatestSlot[PlanRequest],
                 plans: LatestSlot[PlanResult], queries: "LatestSlot[FieldQuery] | None" = None,
                 samples: "LatestSlot[FieldSample] | None" = None) -> None:
        self.cfg = cfg
        self.requests = requests
        self.plans = plans
        self.queries = queries
        self.samples = samples
        self._served = 0  # seq of the last request taken
        self._sampled = 0  # seq of the last field query taken
        self._pending: tuple[float, PlanResult] | None = None  # (publish at, result)

    def sample(self) -> None:
        """Serve the newest field query now (the rays cost no modelled time: as in the tick)."""
        if self.queries is None or self.samples is None:
            return
        item = self.queries.latest()
        if item is None or item.seq <= self._sampled:
            return
        self._sampled = item.seq
        self.samples.put(sample_field(self.cfg, item.value, self.cfg.planner), item.value.t)

    def advance(self, t: float) -> None:
        if self._pending is not None and t >= self._pending[0] - 1e-9:
            self.plans.put(self._pending[1], self._pending[1].t)
            self._pending = None
        if self._pending is not None:
            return
        item = self.requests.latest()
        if item is None or item.seq <= self._served:
            return
        self._served = item.seq
        res = make_plan(self.cfg, item.value)
        ready = max(item.value.t + self.cfg.plan_latency_s, t)
        if t >= ready - 1e-9:
            self.plans.put(res, res.t)
        else:
            self._pending = (ready, res)


def plan_age(plan: PlanResult | None, t: float) -> float:
    """Seconds since the plan's request instant (inf without one)."""
    return math.inf if plan is None else t - plan.t
