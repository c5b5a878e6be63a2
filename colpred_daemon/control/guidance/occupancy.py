"""A local map of where the camera may be, built from the collision field, and a path over it.

The field answers "is a camera at this point free" (the clearance is in it already), so the map
is a configuration-space map at flight altitude: each image's horizontal rays mark their samples
free up to the first blocked one, that one blocked, nothing beyond (hidden). It lives in the
odometry frame on ``cell_m`` cells; a cell's label is the latest image's (an obstacle that moves
or a mislabel is overwritten when seen again) and fades back to unknown after ``forget_s``, so
odometry drift blurs old knowledge instead of walling the vehicle in.

:func:`plan` is a Dijkstra wavefront from the goal over the cells within ``radius_m`` of the
vehicle (numpy, vectorised): blocked cells are impassable, unknown ones are optimistic (a bit
dearer than seen-free ones: the vehicle explores along what it knows), and cells next to blocked
ones cost more (the path keeps to the middle of an opening). A goal outside the window seeds the
window's edge with its straight distance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

UNKNOWN, FREE, BLOCKED = 0, 1, 2
# Blocked cells remember the headings of the rays that hit them head on (a bit per sector of
# world heading): whether a look along a bearing would show more than the map holds.
VIEW_SECTORS = 32
# (row, col) steps of the 8-neighbourhood and their lengths in cells
_STEPS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))
_LEN = tuple(math.hypot(a, b) for a, b in _STEPS)


class OccupancyMap:
    def __init__(self, cell_m: float, size_m: float, forget_s: float) -> None:
        self.cell_m = float(cell_m)
        self.n = int(math.ceil(size_m / cell_m))
        self.forget_s = float(forget_s)
        self.state = np.zeros((self.n, self.n), np.int8)
        self.stamp = np.full((self.n, self.n), -np.inf)
        # bit k: a ray heading into sector k had its first blocked sample in the cell (hit it
        # head on along that heading) since it was last free
        self.hits = np.zeros((self.n, self.n), np.uint32)
        self.origin: np.ndarray | None = None  # W xy of cell (0, 0)'s corner

    def clear(self) -> None:
        self.state[:] = UNKNOWN
        self.stamp[:] = -np.inf
        self.hits[:] = 0
        self.origin = None

    def _anchor(self, p: np.ndarray) -> None:
        if self.origin is None:  # the first point seen sits in the middle of the grid
            self.origin = np.asarray(p[:2], float) - 0.5 * self.n * self.cell_m

    def index(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row = y, col = x) cells of W points (K, >=2) and a mask of those inside the grid."""
        assert self.origin is not None
        return _cells(self.origin, self.cell_m, self.n, pts)

    def snapshot(self, t: float) -> "MapSnapshot | None":
        """The labels now, frozen (a copy), for a planner on another thread; None before
        anything is mapped."""
        if self.origin is None:
            return None
        return MapSnapshot(self.origin.copy(), self.cell_m, self.n, self.labels(t))

    def _set(self, pts: np.ndarray, label: int, t: float, keep: np.ndarray | None = None) -> None:
        if len(pts) == 0:
            return
        r, c, ok = self.index(pts)
        r, c = r[ok], c[ok]
        if keep is not None:  # cells this image saw free stay free (see observe)
            sel = ~keep[r, c]
            r, c = r[sel], c[sel]
        if label != BLOCKED:
            self.hits[r, c] = 0
        self.state[r, c] = label
        self.stamp[r, c] = t

    def mark_free(self, pts: np.ndarray, t: float) -> None:
        self._anchor(np.asarray(pts, float).reshape(-1, np.shape(pts)[-1])[0])
        self._set(pts, FREE, t)

    def mark_blocked(self, pts: np.ndarray, t: float) -> None:
        self._anchor(np.asarray(pts, float).reshape(-1, np.shape(pts)[-1])[0])
        self._set(pts, BLOCKED, t)

    def observe(self, origin: np.ndarray, yaws: np.ndarray, ds: np.ndarray, ok: np.ndarray,
                t: float, fill_m: float, occlude_m: float = 0.4) -> None:
        """One image's rays from ``origin`` at world ``yaws`` (H,), samples at depths ``ds`` (S,),
        ``ok`` (H, S) free. A ray is followed until it has run through ``occlude_m`` of blocked
        samples in a row (inside an obstacle: beyond it is hidden); a shorter blocked run is the
        clearance disc of an edge it grazes (an opening seen at an angle: no ray through it is
        free with the clearance all along, yet the positions in it are seen free). Every
        followed sample marks its cell free or blocked; within an image a cell with a blocked
        sample is blocked (the cells that hold the deepest samples of the occluding run lie
        wholly in blocked space, so another image's ray that passes a border cell free cannot
        open a hole); across images the latest wins. Two neighbouring rays' first hits closer
        than ``fill_m`` are joined (a wall seen at a grazing angle has no holes; never across a
        gap wider)."""
        origin = np.asarray(origin, float)
        self._anchor(origin)
        h, n = ok.shape
        u = np.stack([np.cos(yaws), np.sin(yaws)], axis=1)
        pts = origin[None, None, :2] + ds[None, :, None] * u[:, None, :]  # (H, S, 2)
        step = float(ds[1] - ds[0]) if n > 1 else 1.0
        run_max = max(1, int(round(occlude_m / step)))
        followed = np.ones((h, n), bool)
        run = np.zeros(h, int)
        for j in range(n):  # blocked runs, all rays at once
            run = np.where(ok[:, j], 0, run + 1)
            if j + 1 < n:
                followed[:, j + 1] = followed[:, j] & (run < run_max)
        self._set(np.vstack([pts[followed & ok], origin[None, :2]]), FREE, t)
        hit = ~ok.all(axis=1)
        first = np.argmin(ok, axis=1)
        hits = pts[np.arange(h), first]  # (H, 2)
        blocked = [pts[followed & ~ok]]
        pair = hit[:-1] & hit[1:] & (np.linalg.norm(hits[1:] - hits[:-1], axis=1) <= fill_m)
        for f in (0.25, 0.5, 0.75):
            blocked.append(hits[:-1][pair] * (1 - f) + hits[1:][pair] * f)
        self._set(np.vstack(blocked), BLOCKED, t)
        self._note_hits(hits[hit], yaws[hit], t)

    def _note_hits(self, pts: np.ndarray, yaws: np.ndarray, t: float) -> None:
        """Add the sectors of the rays (world ``yaws``) whose first blocked sample is in
        ``pts`` to those cells' hits (cells that are not blocked now are skipped)."""
        if len(pts) == 0:
            return
        r, c, ok = self.index(pts)
        r, c, yaws = r[ok], c[ok], np.asarray(yaws, float)[ok]
        sel = self.state[r, c] == BLOCKED
        r, c, yaws = r[sel], c[sel], yaws[sel]
        np.bitwise_or.at(self.hits, (r, c), _sector_bits(yaws))

    def first_hit_along(self, a: np.ndarray, b: np.ndarray, t: float, angle: float) -> bool:
        """Was the first blocked cell on the segment a-b hit head on by a ray heading within
        ``angle`` of the segment's bearing? (What a look from ``a`` toward ``b`` would show is
        in the map already.) False without a blocked cell on it."""
        if self.origin is None:
            return False
        d = np.asarray(b, float)[:2] - np.asarray(a, float)[:2]
        n = float(np.hypot(*d))
        if n < 1e-6:
            return False
        s = np.arange(0.0, n, 0.5 * self.cell_m)
        r, c, inside = self.index(np.asarray(a, float)[None, :2] + (s / n)[:, None] * d[None, :])
        r, c = r[inside], c[inside]
        blocked = (self.state[r, c] == BLOCKED) & (t - self.stamp[r, c] <= self.forget_s)
        if not blocked.any():
            return False
        k = int(np.argmax(blocked))
        return bool(self.hits[r[k], c[k]] & _sector_mask(math.atan2(d[1], d[0]), angle))

    def labels(self, t: float) -> np.ndarray:
        """The grid's labels now (observations older than forget_s are unknown again)."""
        return np.where(t - self.stamp <= self.forget_s, self.state, UNKNOWN).astype(np.int8)

    def blocked_on_segment(self, a: np.ndarray, b: np.ndarray, labels: np.ndarray) -> bool:
        return _blocked_on_segment(self.index, self.cell_m, a, b, labels)

    def blocked_between(self, a: np.ndarray, b: np.ndarray, t: float, skip_m: float = 0.0) -> bool:
        """Is a cell on the segment a-b, beyond its first ``skip_m``, blocked now (only the
        segment's cells are read, not the whole grid's labels)."""
        if self.origin is None:
            return False
        d = b[:2] - a[:2]
        n = float(np.hypot(*d))
        if n <= skip_m:
            return False
        s = np.arange(skip_m, n, 0.5 * self.cell_m)
        r, c, inside = self.index(a[None, :2] + (s / n)[:, None] * d[None, :])
        r, c = r[inside], c[inside]
        return bool(((self.state[r, c] == BLOCKED) & (t - self.stamp[r, c] <= self.forget_s)).any())


def _sector_bits(yaws: np.ndarray) -> np.ndarray:
    """The VIEW_SECTORS bit of each world heading (rad)."""
    k = np.floor(np.mod(yaws, 2 * math.pi) / (2 * math.pi) * VIEW_SECTORS).astype(np.int64)
    return np.uint32(1) << (k % VIEW_SECTORS).astype(np.uint32)


def _sector_mask(heading: float, angle: float) -> np.uint32:
    """The bits of the sectors whose middle lies within ``angle`` of ``heading`` (at least the
    nearest one)."""
    k = np.arange(VIEW_SECTORS)
    mid = (k + 0.5) * 2 * math.pi / VIEW_SECTORS
    off = np.abs(np.mod(mid - heading + math.pi, 2 * math.pi) - math.pi)
    return np.uint32(int(sum(1 << int(i) for i in k[off <= max(angle, math.pi / VIEW_SECTORS)])))


def _cells(origin: np.ndarray, cell_m: float, n: int,
           pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = np.asarray(pts, float).reshape(-1, np.shape(pts)[-1])
    ij = np.floor((pts[:, :2] - origin) / cell_m).astype(int)
    inside = (ij >= 0).all(axis=1) & (ij < n).all(axis=1)
    return ij[:, 1], ij[:, 0], inside


def _blocked_on_segment(index, cell_m: float, a: np.ndarray, b: np.ndarray,
                        labels: np.ndarray) -> bool:
    n = max(2, int(math.ceil(float(np.hypot(*(b[:2] - a[:2]))) / (0.5 * cell_m))) + 1)
    f = np.linspace(0.0, 1.0, n)[:, None]
    r, c, inside = index(a[None, :2] * (1 - f) + b[None, :2] * f)
    return bool((labels[r[inside], c[inside]] == BLOCKED).any())


@dataclass(frozen=True)
class MapSnapshot:
    """The map's labels at one instant (a copy): what a plan is computed from, off the tick.
    Quacks like the map for :func:`cost_to_go` (``origin``, ``cell_m``, ``n``, ``index``,
    ``labels``)."""

    origin: np.ndarray
    cell_m: float
    n: int
    frozen: np.ndarray  # (n, n) int8 labels

    def index(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _cells(self.origin, self.cell_m, self.n, pts)

    def labels(self, t: float | None = None) -> np.ndarray:
        """The frozen labels (``t`` is ignored: a snapshot does not age)."""
        return self.frozen

    def blocked_on_segment(self, a: np.ndarray, b: np.ndarray,
                           labels: np.ndarray | None = None) -> bool:
        return _blocked_on_segment(self.index, self.cell_m, a, b,
                                   self.frozen if labels is None else labels)


@dataclass
class Plan:
    """The cost-to-go field over the planning window (cell lengths x cost)."""

    m: "OccupancyMap | MapSnapshot"
    dist: np.ndarray
    blocked: np.ndarray
    centres: np.ndarray
    r0: int
    c0: int
    clear: np.ndarray  # distance (m) of each cell to the nearest blocked one

    def clearance(self, xy: np.ndarray) -> float:
        rc = self._cell(xy)
        return 0.0 if rc is None else float(self.clear[rc])

    def _cell(self, xy: np.ndarray) -> tuple[int, int] | None:
        r, c, inside = self.m.index(np.asarray(xy, float)[None, :2])
        r, c = int(r[0]) - self.r0, int(c[0]) - self.c0
        h, w = self.dist.shape
        return (r, c) if inside[0] and 0 <= r < h and 0 <= c < w else None

    def cost_from(self, xy: np.ndarray) -> float:
        """Cost-to-go (m) from the cell of xy; inf if blocked, cut off or outside the window."""
        rc = self._cell(xy)
        return math.inf if rc is None else float(self.dist[rc]) * self.m.cell_m

    def path_from(self, xy: np.ndarray, max_cells: int = 80) -> list[np.ndarray]:
        """Cell-centre waypoints (W xy) down the cost-to-go from xy's cell, at most max_cells."""
        rc = self._cell(xy)
        if rc is None or not math.isfinite(self.dist[rc]):
            return []
        dist, blocked = self.dist, self.blocked
        h, w = dist.shape
        path, (r, c) = [], rc
        for _ in range(max_cells):
            if dist[r, c] == 0.0 or r in (0, h - 1) or c in (0, w - 1):
                break
            best = None
            for dr, dc in _STEPS:
                rr, cc = r + dr, c + dc
                if not (0 <= rr < h and 0 <= cc < w):
                    continue
                if dr and dc and (blocked[r + dr, c] or blocked[r, c + dc]):
                    continue
                if best is None or dist[rr, cc] < best[0]:
                    best = (dist[rr, cc], rr, cc)
            if best is None or best[0] >= dist[r, c]:
                break
            _, r, c = best
            path.append(self.centres[r, c].copy())
        return path


def plan(m: "OccupancyMap | MapSnapshot", start: np.ndarray, goal: np.ndarray, t: float, radius_m: float,
         unknown_cost: float, near_cost: float, band_m: float = 0.8,
         max_cells: int = 80, leash: tuple[np.ndarray, float] | None = None
         ) -> list[np.ndarray] | None:
    """Cell-centre waypoints (W xy) from the start's cell toward the goal, at most ``max_cells``
    long; None if the goal cannot be reached inside the window (or nothing is mapped yet)."""
    p = cost_to_go(m, start, goal, t, radius_m, unknown_cost, near_cost, band_m, leash)
    return None if p is None else p.path_from(start, max_cells)


def cost_to_go(m: "OccupancyMap | MapSnapshot", start: np.ndarray, goal: np.ndarray, t: float, radius_m: float,
               unknown_cost: float, near_cost: float, band_m: float = 0.8,
               leash: tuple[np.ndarray, float] | None = None) -> Plan | None:
    """The cost-to-go field toward the goal over the cells within radius_m of the start; None
    if the start's cell cannot reach the goal inside the window (or nothing is mapped yet).
    ``leash`` = (anchor W xy, radius): cells farther than radius from the segment anchor -> goal
    count as blocked (the caller widens it when that leaves no path: along a long wall the
    optimistic unknown beyond the end in view looks as good on either side, so without it the
    vehicle follows the wall it started along for ever)."""
    if m.origin is None:
        return None
    labels = m.labels(t)
    rs, cs, inside = m.index(np.asarray(start, float)[None, :2])
    if not inside[0]:
        return None
    rs, cs = int(rs[0]), int(cs[0])
    k = int(math.ceil(radius_m / m.cell_m))
    r0, r1 = max(rs - k, 0), min(rs + k + 1, m.n)
    c0, c1 = max(cs - k, 0), min(cs + k + 1, m.n)
    lab = labels[r0:r1, c0:c1]
    blocked = lab == BLOCKED
    yy, xx = np.mgrid[r0:r1, c0:c1]
    centres = m.origin + (np.stack([xx, yy], axis=-1) + 0.5) * m.cell_m  # (h, w, 2) as (x, y)
    if leash is not None:
        blocked |= _segment_distance(centres, np.asarray(leash[0], float)[:2],
                                     np.asarray(goal, float)[:2]) > leash[1]
    blocked[rs - r0, cs - c0] = False  # the vehicle is where it is
    # cost of entering a cell, per cell length: dearer in unknown cells, and within band_m of a
    # blocked one (quadratic in the lack of clearance: the path keeps to the middle of an
    # opening and crosses the band in front of a wall square on, lined up with the opening)
    clear = cv2.distanceTransform((~blocked).astype(np.uint8), cv2.DIST_L2, 5) * m.cell_m
    near = np.clip(1.0 - clear / band_m, 0.0, 1.0) ** 2
    cost = 1.0 + unknown_cost * (lab == UNKNOWN) + near_cost * near
    cost[blocked] = np.inf
    h, w = blocked.shape
    dist = np.full((h, w), np.inf)
    rg, cg, gin = m.index(np.asarray(goal, float)[None, :2])
    if gin[0] and r0 <= rg[0] < r1 and c0 <= cg[0] < c1:
        dist[rg[0] - r0, cg[0] - c0] = 0.0
    else:  # beyond the window: its edge, at the straight distance
        edge = np.zeros((h, w), bool)
        edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
        d_edge = np.hypot(*(centres - np.asarray(goal, float)[:2]).transpose(2, 0, 1)) / m.cell_m
        dist[edge] = d_edge[edge]
    dist[blocked] = np.inf
    # the cost of each step into a cell; a diagonal step needs both cells beside it open
    steps = []
    for (dr, dc), ln in zip(_STEPS, _LEN):
        lc = ln * cost
        if dr and dc:
            lc = np.where(_shift(blocked, dr, 0, True) | _shift(blocked, 0, dc, True), np.inf, lc)
        dst = (slice(max(dr, 0), h + min(dr, 0)), slice(max(dc, 0), w + min(dc, 0)))
        src = (slice(max(-dr, 0), h + min(-dr, 0)), slice(max(-dc, 0), w + min(-dc, 0)))
        steps.append((dst, src, lc[dst]))
    for _ in range(4 * (h + w)):
        before = dist.copy()
        for dst, src, lc in steps:  # in place: what improves spreads within the sweep
            np.minimum(dist[dst], dist[src] + lc, out=dist[dst])
        if np.array_equal(before, dist):
            break
    if not math.isfinite(dist[rs - r0, cs - c0]):
        return None
    return Plan(m, dist, blocked, centres, r0, c0, clear)


def _segment_distance(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points (..., 2) to the segment a-b."""
    ab = b - a
    den = float(ab @ ab)
    f = np.clip(((pts - a) @ ab) / den, 0.0, 1.0) if den > 1e-12 else np.zeros(pts.shape[:-1])
    return np.linalg.norm(pts - (a + f[..., None] * ab), axis=-1)


def _shift(a: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    """out[r, c] = a[r - dr, c - dc] (what lies one step back along (dr, dc)), ``fill`` outside."""
    out = np.full_like(a, fill)
    h, w = a.shape
    rs = slice(max(dr, 0), h + min(dr, 0))
    rd = slice(max(-dr, 0), h + min(-dr, 0))
    cs = slice(max(dc, 0), w + min(dc, 0))
    cd = slice(max(-dc, 0), w + min(-dc, 0))
    out[rs, cs] = a[rd, cd]
    return out
