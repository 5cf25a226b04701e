"""Congestion-aware routing: a robot whose next passage is busy takes another way when that is quicker.

Warehouse people call it *dynamic rerouting*. The cost of a route is its **travel time with waits**:
driving at the nominal speed v, plus, at every passage it enters, the wait until that passage is free for
a robot entering by that mouth. The waits come from the coordinator's reservation table
(`planning.traffic.coordinator`): robots inside the passage the other way and robots already queued on
the other side (first come, first served: they go first). So the edge costs are **time-dependent**:
entering a passage at time a costs ``max(a, T_m) - a`` of waiting, where T_m is when the passage becomes
free for robots entering by mouth m. A time-dependent shortest path with waiting allowed obeys the FIFO
property (arriving later never lets a robot leave earlier), so a label-setting search stays exact
(Dreyfus 1969; Kaufman and Smith, "Fastest paths in time-dependent networks", 1993); the same idea is the
time-dependent routing of fleet traffic managers (ter Mors, Witteveen et al., "Context-aware route
planning", MATES 2010, who reserve lanes of a graph in time windows) and the congestion-aware costs of
Cap, Novak et al.'s prioritized planning. We search the **inflated occupancy grid itself** (8-connected
A*, sqrt(2) diagonals, no corner cutting, the Euclidean heuristic divided by v: admissible) and add the
wait on every move from an open cell into a mouth cell: the time is ``g`` of the search, so
``g' = max(g + step / v, T_m)``. The route is then pruned by line of sight (`planning.prune`) like every
global path.

**Crowds on the open floor** (`CrowdField`): a wide aisle that every route crosses fills up (the narrow
map's middle cross aisle held 10.5 robots on average, up to 20), and robots there slow each other down,
stand in each other's way and block each other's wait points, which no wait at a mouth accounts for. So
open cells also cost the time a crowd adds: a move of length l into an open cell c costs
``l / v * (1 + w * rho(c))``, where rho(c) [robots/m^2] is the density of robots around c (their
positions, counted on 0.5 m cells and averaged over a 2.5 m square of free floor) and w [m^2] the
weight: the travel time in a crowd of density rho is that at speed ``v / (1 + w rho)``, the linear
speed-density law of traffic flow (Greenshields 1935) written as a time factor. The added cost is
non-negative and constant during a search, so the Euclidean time heuristic stays admissible and the
search exact. It is the congestion-avoiding guide path of lifelong MAPF (Chen, Harabor, Li and Stuckey,
"Traffic flow optimisation for lifelong multi-agent path finding", AAAI 2024: edge costs grow with the
agents using them) and the multiplicative per-vertex congestion penalty of Kato, Okumura et al.
("Congestion mitigation path planning for large-scale multi-agent navigation in dense environments",
RA-L 2025), taken from the robots' positions and charged on the grid's open cells. Narrow cells keep
their exact waits and no crowd term.

`Router.route` answers one query in a few milliseconds on a 40 x 25 m map at 0.1 m (numba-compiled
search); the coordinator asks it only for robots whose next passage is busy (`route_time` of their
current route includes a wait, or its new route a crowd), so an empty open floor never pays for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from planning.traffic.passages import Crossing, PassageMap

__all__ = ["CrowdField", "Route", "Router", "route_time"]

#: The searched wait for a passage held without end (a robot parked at its goal inside it) [s].
CLOSED_S = 1e6

#: Landmarks of the bound that cuts searches with a limit (`Router.landmarks`).
LANDMARKS = 4

#: Taken off a landmark bound [cells] to cover the float32 rounding of the stored distances (< 1e-4).
LM_MARGIN = 1e-3


@dataclass(frozen=True)
class Route:
    """A route found by `Router.route`.

    Attributes
    ----------
    waypoints : ndarray (K, 2)   world (x, y) [m], exact start .. exact goal
    time_s : float               expected travel time with waits [s] from now
    """

    waypoints: np.ndarray
    time_s: float


def route_time(crossings: list[Crossing], s_now: float, length: float, free_at: np.ndarray,
               speed: float) -> float:
    """Expected time [s] to drive a route from arc length ``s_now`` to its end ``length`` [m] at ``speed``
    [m/s], waiting at each passage ahead until it is free for its entry mouth (``free_at[mouth]`` [s from
    now]); the same cost `Router.route` minimises. Crossings the robot is already in cost no wait."""
    t = 0.0
    s = s_now
    for c in crossings:
        if c.s_in < s_now:          # already inside
            continue
        t += max(c.s_in - s, 0.0) / speed
        s = c.s_in
        if c.mouth_in > 0:
            t = max(t, float(free_at[c.mouth_in]))
    return t + max(length - s, 0.0) / speed


class Router:
    """Time-dependent fastest routes on a map's inflated grid (see the module docstring).

    Parameters
    ----------
    pm : PassageMap
        The map's passages (its grid, radius and mouths).
    clearance : float
        Added to the radius when searching (the controller's path clearance [m]); where no route is
        that wide the bare radius is used, as `planning.guidance.plan_with_clearance` does.
    """

    def __init__(self, pm: PassageMap, clearance: float = 0.1) -> None:
        self.pm = pm
        self.grid = pm.grid
        self.radii = (pm.radius + max(float(clearance), 0.0), pm.radius)
        self.narrow = pm.label > 0
        self.mouth = pm.mouth.astype(np.int32)
        self.n_mouths = (max(pm.mouth_passage) if pm.mouth_passage else 0) + 1
        self._no_crowd: np.ndarray | None = None   # zeros (H, W), made at the first search
        self._no_mask: np.ndarray | None = None    # False (H, W): no cell without a crowd term
        self._buf: tuple = ()         # the search's per-cell arrays, kept clean between searches
        self._packed: dict = {}       # (id(blocked), id(cmask)) -> (blocked, cmask, `_pack_cells`)
        self._clean = False
        self._lm: np.ndarray | None = None   # (H * W, L) landmark distances [cells] at the first radius
        self.pruned_searches = 0      # searches given the landmark bound (a limit at the first radius)
        self.skipped = 0              # of them, answered None by the bound at the start (no search)
        self.landmarks()              # a table of the map's, made with it (not in the first limited search)

    def bound(self, a: int, b: int, speed: float) -> float:
        """A lower bound [s] on the time from cell ``a`` to cell ``b`` (flat indices j * W + i) at the first
        radius: the larger of the straight line's and the landmarks' (`landmarks`, less `LM_MARGIN`)
        driving time at ``speed`` [m/s], less 1e-7 s (what `_search` uses to cut; waits and crowds only
        add)."""
        lm = self.landmarks()
        w = self.mouth.shape[1]
        d = math.hypot(a % w - b % w, a // w - b // w)
        if len(lm):
            x, y = lm[a], lm[b]
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.any():
                d = max(d, float(np.abs(x[ok].astype(float) - y[ok]).max()) - LM_MARGIN)
        return d * float(self.grid.resolution) / float(speed) - 1e-7

    def landmarks(self) -> np.ndarray:
        """(H * W, L) path lengths [cells] (float32: 1.6 MB on a 40 x 25 m map at 0.1 m; exact, then rounded
        by less than `LM_MARGIN`) from `LANDMARKS` cells to every cell on the grid inflated
        by the first radius (inf where unreachable), landmarks chosen farthest first in the largest
        component, as `planning.prepare` does; made when the router is (a Dijkstra over the map per
        landmark, ~40 ms on a 40 x 25 m map at 0.1 m: with the passage map, once per map, not in the first
        update that searches with a limit) and kept. They give the ALT bound |d(L, c) - d(L, goal)| on the
        driving left from c (Goldberg and Harrelson, SODA 2005), with which `_search` drops the labels
        that cannot reach the goal within the caller's limit."""
        if self._lm is None:
            from planning import _jps
            g, r = self.grid, self.radii[0]
            h, w = self.mouth.shape
            free = _jps.pad_free(g.inflated(r))
            comp = g.components(r)
            counts = np.bincount(comp.ravel())
            counts[0] = 0
            rows = []
            if counts.max(initial=0) >= 2:
                jj, ii = np.nonzero(comp == int(np.argmax(counts)))
                far = _jps.distances(free, w + 2, (jj[0] + 1) * (w + 2) + ii[0] + 1)
                nearest = np.where(np.isfinite(far), far, -1.0)
                for _ in range(LANDMARKS):
                    d = _jps.distances(free, w + 2, int(np.argmax(nearest)))
                    rows.append(d.reshape(h + 2, w + 2)[1:-1, 1:-1].ravel())
                    nearest = np.minimum(nearest, np.where(np.isfinite(d), d, -1.0))
            self._lm = np.ascontiguousarray(np.asarray(rows, np.float32).reshape(len(rows), h * w).T)
        return self._lm

    def _cells(self, blocked: np.ndarray, cmask: np.ndarray) -> np.ndarray:
        """The grid's cells for `_search_cells` (`_pack_cells` of ``blocked``, the mouths, the narrow cells
        and ``cmask``), kept per (``blocked``, ``cmask``) object (the grid's cached inflation at each
        radius, the crowd field's mask or none): made once, not per search."""
        got = self._packed.get((id(blocked), id(cmask)))
        if got is None or got[0] is not blocked or got[1] is not cmask:
            if len(self._packed) >= 8:
                self._packed.clear()
            got = (blocked, cmask, _pack_cells(blocked, self.mouth, self.narrow, cmask))
            self._packed[(id(blocked), id(cmask))] = got
        return got[2]

    def _buffers(self, n: int) -> tuple:
        """The search's per-cell work arrays, (n,) each: cost [s] = inf, parent = -1, done = False, heap
        position = -1, and the heap's keys, cells and the touched cells (contents unused); `_search`
        leaves the first four so (it resets the cells it touched), so they are allocated once, not per
        search (7 x n elements)."""
        if not self._clean or not self._buf or len(self._buf[0]) != n:
            self._buf = (np.full(n, np.inf), np.full(n, -1, np.int64), np.zeros(n, np.bool_),
                         np.full(n, -1, np.int64), np.empty(n), np.empty(n, np.int64), np.empty(n, np.int64))
        return self._buf

    def route(self, start, goal, free_at: np.ndarray, speed: float, *,
              limit: float = math.inf, crowd: np.ndarray | CrowdField | None = None) -> Route | None:
        """The fastest route from world ``start`` to ``goal`` [m] at ``speed`` [m/s], waiting where needed.

        ``free_at`` (mouths + 1,) holds, for each mouth id, the time [s from now] at which a robot may enter
        the passage by it (0 when free; `CLOSED_S` or more when it never will be). Returns None when the
        start or the goal is blocked or no route exists, and when the route it would return takes longer
        than ``limit`` [s]: the search then stops as soon as every open label exceeds it (A* pops labels in
        order of cost plus an admissible, consistent heuristic), which a caller that would reject a slower
        route need not wait for. The limit is applied where it cannot change which radius answers: the
        start and goal connected at the first radius and no mouth closed for good. ``crowd`` (H, W), the
        grid's shape: the time factor w * rho of `CrowdField.factor` per cell (a move into cell c costs
        ``(1 + crowd[c])`` times its driving time; None: no crowd), or the `CrowdField` itself: the same
        costs read from its coarse squares (no full-resolution array is made).
        """
        from planning.prune import prune_arrays
        from planning.waypoints import waypoints_from_cells

        g = self.grid
        s_ij, g_ij = g.world_to_cell(*map(float, start[:2])), g.world_to_cell(*map(float, goal[:2]))
        if not (g.in_bounds(*s_ij) and g.in_bounds(*g_ij)):
            return None
        fa = np.asarray(free_at, np.float64)
        if self._no_crowd is None:
            self._no_crowd = np.zeros(self.mouth.shape, np.float64)
            self._no_mask = np.zeros(self.mouth.shape, np.bool_)
            self._ident = tuple(np.arange(n, dtype=np.int64) for n in self.mouth.shape)
        (rows, cols), cmask = self._ident, self._no_mask
        if crowd is None:
            crowd = self._no_crowd
        elif isinstance(crowd, CrowdField):
            if crowd.factor_shape != self.mouth.shape:
                raise ValueError(f"crowd field of shape {crowd.factor_shape}, the grid's is "
                                 f"{self.mouth.shape}")
            crowd, (rows, cols), cmask = crowd.coarse_factor, crowd.square_of, crowd.narrow
        elif np.shape(crowd) != self.mouth.shape or np.asarray(crowd).dtype != np.float64:
            raise ValueError(f"crowd must be a float64 array of the grid's shape {self.mouth.shape}, got "
                             f"{np.asarray(crowd).dtype} {np.shape(crowd)}")
        for k, r in enumerate(self.radii):
            blocked = g.inflated(r)
            si, sj = _nearest_free(blocked, *s_ij)
            gi, gj = _nearest_free(blocked, *g_ij)
            if si < 0 or gi < 0:
                continue
            cut = math.inf
            if k == 0 and math.isfinite(limit) and float(fa.max(initial=0.0)) < CLOSED_S / 2:
                comp = g.components(r)
                if comp[sj, si] == comp[gj, gi] != 0:
                    # a route exists at this radius and costs below CLOSED_S (waits < CLOSED_S / 2, driving
                    # far less): the answer is this radius's, so a search cut at the limit decides it
                    cut = float(limit) * (1.0 + 1e-9) + 1e-6   # above any rounding of the labels
            work = self._buffers(blocked.size)
            lm = _NO_LM
            if math.isfinite(cut):
                lm = self.landmarks()
                self.pruned_searches += 1
                if self.bound(si + sj * blocked.shape[1], gi + gj * blocked.shape[1], speed) > cut:
                    self.skipped += 1            # even the driving time alone exceeds the limit: the
                    return None                  # search would push nothing (`_search`'s cut)
            self._clean = False           # (a search that did not return leaves them dirty)
            cost, ii, jj = _search_cells(self._cells(blocked, cmask), *blocked.shape, fa, crowd, rows, cols,
                                         float(speed), float(g.resolution), si, sj, gi, gj, cut, lm, *work)
            self._clean = True
            if math.isfinite(cut) and not np.isfinite(cost):
                return None                      # slower than the limit
            if not np.isfinite(cost) or cost >= CLOSED_S:
                continue
            cells = prune_arrays(blocked, ii, jj)     # `prune` of the search's on-grid cells
            wp = waypoints_from_cells(g, cells, tuple(start[:2]), tuple(goal[:2]), robot_radius=r)
            return Route(np.asarray(wp.waypoints, float), float(cost))
        return None


class CrowdField:
    """The density of robots on a map's open floor as a travel-time factor per cell (module docstring).

    ``factor`` (H, W) holds w * rho [1] per grid cell: rho [robots/m^2] is the number of robots counted on
    ``cell``-sized squares, summed over a square of ``window`` x ``window`` of them around the cell and
    divided by the free floor in that square; 0 in narrow cells (passages keep their waits instead) and
    wherever no robot is near. Rebuilt from the positions at most every ``period`` [s] (`update`): about
    1 ms for 60 robots on a 40 x 25 m map at 0.1 m.

    Parameters
    ----------
    pm : PassageMap
        The map's passages (its grid and narrow cells).
    weight : float
        w [m^2]: a crowd of rho robots/m^2 multiplies the driving time by 1 + w rho (> 0).
    cell : float
        The squares robots are counted on [m] (rounded to whole grid cells).
    window : int
        The side of the averaging square, in squares (odd; 5 x 0.5 m: a 2.5 m cross aisle's width).
    period : float
        The least time [s] between two rebuilds.
    """

    def __init__(self, pm: PassageMap, weight: float = 2.0, cell: float = 0.5, window: int = 5,
                 period: float = 1.0) -> None:
        if not (weight > 0 and math.isfinite(weight)):
            raise ValueError(f"crowd weight must be a finite number > 0 [m^2], got {weight!r}")
        if window < 1 or window % 2 == 0:
            raise ValueError(f"crowd window must be an odd number of squares >= 1, got {window!r}")
        g = pm.grid
        self.grid, self.weight, self.window, self.period = g, float(weight), int(window), float(period)
        self.k = max(1, int(round(cell / g.resolution)))
        h, w = pm.label.shape
        self.coarse = (-(-h // self.k), -(-w // self.k))
        free = np.zeros((self.coarse[0] * self.k, self.coarse[1] * self.k))
        free[:h, :w] = ~np.asarray(g.occupied, bool)
        area = free.reshape(self.coarse[0], self.k, self.coarse[1], self.k).sum(axis=(1, 3))
        area = _box(area * g.resolution ** 2, self.window)
        self._inv_area = self.weight / np.maximum(area, (self.k * g.resolution) ** 2)   # w / free m^2
        self._open = ~(pm.label > 0)
        self.narrow = np.ascontiguousarray(pm.label > 0)
        self.factor_shape = (h, w)
        #: the counting square's row of each grid row (H,) and column of each grid column (W,)
        self.square_of = (np.arange(h, dtype=np.int64) // self.k, np.arange(w, dtype=np.int64) // self.k)
        #: w * rho [1] per counting square (coarse (H', W')); a grid cell's factor is its square's, 0 where
        #: narrow (`factor`)
        self.coarse_factor = np.zeros(self.coarse)
        self._factor: np.ndarray | None = None
        self.t = -math.inf

    @property
    def factor(self) -> np.ndarray:
        """(H, W) w * rho [1] per grid cell: its counting square's `coarse_factor`, 0 in narrow cells;
        made from the squares when asked for (the router and `along` read the squares directly)."""
        if self._factor is None:
            h, w = self.factor_shape
            k = self.k
            self._factor = np.repeat(np.repeat(self.coarse_factor, k, axis=0), k, axis=1)[:h, :w] * self._open
        return self._factor

    def update(self, t: float, positions) -> bool:
        """Rebuild ``factor`` from robots' positions (id -> (x, y) [m], or a `PositionTable`) unless the
        last rebuild is less than ``period`` old at time ``t`` [s]; True when it was rebuilt."""
        if t - self.t < self.period:
            return False
        self.t = t
        xy = getattr(positions, "xy", None)
        if xy is None:     # (values may carry a heading after x, y)
            xy = np.asarray([np.asarray(v, float)[:2] for v in positions.values()]).reshape(-1, 2)
        g, (ch, cw), k = self.grid, self.coarse, self.k
        c = np.floor((np.asarray(xy, float)[:, :2] - np.asarray(g.origin)) / (g.resolution * k))
        ok = np.isfinite(c).all(axis=1)
        c = c[ok].astype(np.int64)
        ok = (c[:, 0] >= 0) & (c[:, 0] < cw) & (c[:, 1] >= 0) & (c[:, 1] < ch)
        counts = np.bincount(c[ok, 1] * cw + c[ok, 0], minlength=ch * cw).reshape(ch, cw).astype(float)
        self.coarse_factor = _box(counts, self.window) * self._inv_area
        self._factor = None
        return True

    def along(self, route: np.ndarray, cum: np.ndarray, s_now: float, speed: float) -> float:
        """The time [s] the crowd adds to driving ``route`` (K, 2) [m] (arc lengths ``cum`` (K,) [m]) from
        ``s_now`` to its end at ``speed`` [m/s]: the factor sampled every grid cell along it (the cost
        `Router.route` charges its cells, on the polyline)."""
        length = float(cum[-1]) if len(cum) else 0.0
        res = self.grid.resolution
        if length - s_now <= 0.0:
            return 0.0
        s = np.arange(max(s_now, 0.0) + 0.5 * res, length, res)
        if len(s) == 0:
            return 0.0
        x = np.interp(s, cum, route[:, 0])
        y = np.interp(s, cum, route[:, 1])
        i = np.floor((x - self.grid.origin[0]) / res).astype(np.int64)
        j = np.floor((y - self.grid.origin[1]) / res).astype(np.int64)
        h, w = self.factor_shape
        np.clip(i, 0, w - 1, out=i)
        np.clip(j, 0, h - 1, out=j)
        k = self.k
        # factor[j, i] without the full array: the square's value, 0.0 where narrow (f * 1.0, f * 0.0)
        f = np.where(self._open[j, i], self.coarse_factor[j // k, i // k], 0.0)
        return float(f.sum()) * res / speed


def _box(a: np.ndarray, n: int) -> np.ndarray:
    """The sums of ``a`` (H, W) over n x n squares centred on each element (zeros outside), (H, W)."""
    r = n // 2
    c = np.zeros((a.shape[0] + 2 * r + 1, a.shape[1] + 2 * r + 1))
    c[r + 1:r + 1 + a.shape[0], r + 1:r + 1 + a.shape[1]] = a
    c = c.cumsum(axis=0).cumsum(axis=1)
    return c[n:, n:] - c[:-n, n:] - c[n:, :-n] + c[:-n, :-n]


def _nearest_free(blocked: np.ndarray, i: int, j: int, reach: int = 3) -> tuple[int, int]:
    """The free cell nearest (i, j) within ``reach`` cells, or (-1, -1) (a robot a little too close to a
    wall still gets a route)."""
    if not blocked[j, i]:
        return i, j
    h, w = blocked.shape
    best, bd = (-1, -1), math.inf
    for dj in range(-reach, reach + 1):
        for di in range(-reach, reach + 1):
            a, b = i + di, j + dj
            if 0 <= a < w and 0 <= b < h and not blocked[b, a] and di * di + dj * dj < bd:
                best, bd = (a, b), di * di + dj * dj
    return best


_DI = np.array([1, -1, 0, 0, 1, 1, -1, -1], np.int64)
_BLOCKED, _NARROW, _NO_CROWD, _MOUTH_SHIFT = 1, 2, 4, 3     # `_pack_cells`' bits
_NO_LM = np.zeros((1, 0), np.float32)
_DJ = np.array([0, 0, 1, -1, 1, -1, 1, -1], np.int64)


@numba.njit(cache=True, nogil=True, inline="always")
def _before(fa, va, fb, vb):  # pragma: no cover - compiled
    """(fa, va) < (fb, vb), lexicographic: the order `heapq` gives ``(key, cell)`` tuples."""
    return fa < fb or (fa == fb and va < vb)


@numba.njit(cache=True, nogil=True)
def _sift_up(hf, hv, hpos, k):  # pragma: no cover - compiled
    """Move heap entry ``k`` (key ``hf[k]``, cell ``hv[k]``) up to its place; ``hpos`` [cell] follows."""
    f, v = hf[k], hv[k]
    while k > 0:
        p = (k - 1) >> 1
        if not _before(f, v, hf[p], hv[p]):
            break
        hf[k], hv[k] = hf[p], hv[p]
        hpos[hv[k]] = k
        k = p
    hf[k], hv[k] = f, v
    hpos[v] = k


@numba.njit(cache=True, nogil=True)
def _sift_down(hf, hv, hpos, k, n):  # pragma: no cover - compiled
    """Move heap entry ``k`` down to its place in a heap of ``n`` entries; ``hpos`` [cell] follows."""
    f, v = hf[k], hv[k]
    while True:
        c = 2 * k + 1
        if c >= n:
            break
        if c + 1 < n and _before(hf[c + 1], hv[c + 1], hf[c], hv[c]):
            c += 1
        if not _before(hf[c], hv[c], f, v):
            break
        hf[k], hv[k] = hf[c], hv[c]
        hpos[hv[k]] = k
        k = c
    hf[k], hv[k] = f, v
    hpos[v] = k


@numba.njit(cache=True, nogil=True)
def _search(blocked, mouth, narrow, free_at, crowd, rows, cols, cmask, speed, res, si, sj, gi, gj, limit,
            lm, gs, parent, done, hpos, hf, hv, touched):  # pragma: no cover - compiled
    """A* over cells with time costs [s]: a move into cell c = (i, j) costs its length / speed x
    (1 + crowd[rows[j], cols[i]]), or its length / speed where ``cmask[j, i]`` (crowd >= 0); a move
    from an open cell into a mouth cell m waits until ``free_at[m]``. Returns (time to the goal, cell
    path i, cell path j), or (inf, empty, empty) when there is none or the smallest open label exceeds
    ``limit`` [s] (inf: no limit; the heuristic, straight-line time, is consistent, so the goal would
    cost more).

    ``lm`` (H * W, L): landmark path lengths [cells] (`Router.landmarks`; L = 0: none), used only when
    ``limit`` is finite: a move whose label plus the ALT bound on the driving left (less `LM_MARGIN`)
    exceeds ``limit`` is not made. That changes nothing the search returns: every cell of a route within
    the limit, and every cell that gives one of them its label first, and so on back, has label + bound
    <= the route's time <= limit (the bound is admissible, every move costs at least its driving time),
    and those cells are popped in the same order (the heap's key, label + Euclidean heuristic, is
    untouched), so the same labels and parents come out; a route over the limit is not returned either
    way.

    The open list is a binary heap on arrays with one entry per cell, its key lowered in place when the
    cell's label improves (``hpos``: a cell's entry, -1 none), ordered by (key, cell) as `heapq` orders
    the ``(key, cell)`` tuples of a heap with an entry per label: the entries that are not stale come out
    in the same order (each cell's is its smallest key), so the labels, parents and route are those of
    the lazy-deletion form, at about 0.6 of its time (no tuple per push, no stale pops). A label lowered
    for a cell already expanded (a rounding of the labels: the heuristic is consistent) is recorded, as
    in that form, but not queued (there it is pushed and popped stale).

    ``gs``, ``parent``, ``done``, ``hpos`` (H * W,): per-cell work arrays, given as inf, -1, False, -1
    and left so (the cells it touched are reset before it returns; `Router._buffers`); ``hf``, ``hv``,
    ``touched`` (H * W,): the heap's keys and cells and the cells given a label (contents unused).

    This form packs the four cell arrays (`_pack_cells`) and runs `_search_cells`; `Router.route` keeps the
    packed cells per map and calls that directly."""
    h, w = blocked.shape
    return _search_cells(_pack_cells(blocked, mouth, narrow, cmask), h, w, free_at, crowd, rows, cols, speed,
                         res, si, sj, gi, gj, limit, lm, gs, parent, done, hpos, hf, hv, touched)


@numba.njit(cache=True, nogil=True)
def _pack_cells(blocked, mouth, narrow, cmask):  # pragma: no cover - compiled
    """The four (H, W) cell arrays `_search` reads, packed into one (H * W,) int32 per cell: `_BLOCKED`,
    `_NARROW`, `_NO_CROWD` (``cmask``) bits and the mouth id from bit `_MOUTH_SHIFT` (one memory read per
    neighbour instead of four)."""
    h, w = blocked.shape
    out = np.empty(h * w, np.int32)
    for j in range(h):
        for i in range(w):
            out[j * w + i] = ((_BLOCKED if blocked[j, i] else 0) | (_NARROW if narrow[j, i] else 0)
                              | (_NO_CROWD if cmask[j, i] else 0) | (np.int32(mouth[j, i]) << _MOUTH_SHIFT))
    return out


@numba.njit(cache=True, nogil=True)
def _search_cells(cells, h, w, free_at, crowd, rows, cols, speed, res, si, sj, gi, gj, limit,
                  lm, gs, parent, done, hpos, hf, hv, touched):  # pragma: no cover - compiled
    """`_search` on the grid's cells packed by `_pack_cells` (``cells`` (H * W,), the grid H x W): the same
    operations in the same order, each neighbour's blocked, narrow, crowd-mask and mouth read from one
    int32."""
    start, target = sj * w + si, gj * w + gi
    inv = 1.0 / speed
    n_lm = lm.shape[1] if limit < np.inf else 0
    lm_t = np.empty(n_lm)
    for q in range(n_lm):
        lm_t[q] = lm[target, q]
    lm_scale = res * inv
    touched[0] = start
    nt = 1
    gs[start] = 0.0
    hf[0], hv[0], hpos[start] = math.hypot(gi - si, gj - sj) * res * inv, start, 0
    n = 1
    diag = math.sqrt(2.0) * res * inv
    orth = res * inv
    while n > 0:
        if hf[0] > limit:
            break
        u = hv[0]
        hpos[u] = -1
        n -= 1
        if n > 0:
            hf[0], hv[0] = hf[n], hv[n]
            _sift_down(hf, hv, hpos, 0, n)
        done[u] = True
        if u == target:
            break
        ui, uj = u % w, u // w
        gu = gs[u]
        from_open = (cells[u] & _NARROW) == 0
        for k in range(8):
            vi, vj = ui + _DI[k], uj + _DJ[k]
            if vi < 0 or vj < 0 or vi >= w or vj >= h:
                continue
            v = vj * w + vi
            cv = cells[v]
            if cv & _BLOCKED:
                continue
            if k >= 4:
                if (cells[uj * w + vi] & _BLOCKED) or (cells[vj * w + ui] & _BLOCKED):
                    continue
                ng = gu + diag * (1.0 + (0.0 if cv & _NO_CROWD else crowd[rows[vj], cols[vi]]))
            else:
                ng = gu + orth * (1.0 + (0.0 if cv & _NO_CROWD else crowd[rows[vj], cols[vi]]))
            m = cv >> _MOUTH_SHIFT
            if m > 0 and from_open and free_at[m] > ng:
                ng = free_at[m]
            if not ng < gs[v]:
                continue
            if n_lm > 0:
                hb = 0.0
                for q in range(n_lm):
                    a, b = np.float64(lm[v, q]), lm_t[q]
                    if a < np.inf and b < np.inf and abs(a - b) > hb:
                        hb = abs(a - b)
                if ng + (hb - 1e-3) * lm_scale - 1e-7 > limit:   # (LM_MARGIN)
                    continue
            if gs[v] == np.inf:
                touched[nt] = v
                nt += 1
            gs[v] = ng
            parent[v] = u
            if done[v]:
                continue
            fv = ng + math.hypot(gi - vi, gj - vj) * res * inv
            kv = hpos[v]
            if kv < 0:
                hf[n], hv[n] = fv, v
                n += 1
                _sift_up(hf, hv, hpos, n - 1)
            else:
                hf[kv] = fv        # lower: only up
                _sift_up(hf, hv, hpos, kv)
    for q in range(n):
        hpos[hv[q]] = -1
    cost = gs[target] if done[target] else np.inf
    k = 0
    if done[target]:
        u = target
        while u >= 0:
            k += 1
            u = parent[u]
    ii = np.empty(k, np.int64)
    jj = np.empty(k, np.int64)
    u = target
    for q in range(k - 1, -1, -1):
        ii[q], jj[q] = u % w, u // w
        u = parent[u]
    for q in range(nt):
        x = touched[q]
        gs[x] = np.inf
        parent[x] = -1
        done[x] = False
    return cost, ii, jj
