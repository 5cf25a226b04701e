"""Compiled kernels and batch helpers of `planning.traffic`: one call over all robots, not one per robot.

The coordinator's update runs at the controller's rate (20 Hz in the simulator) for the whole fleet, so
per-robot Python calls are its cost (docs/traffic-rounds.md "Coordination CPU"). The kernels here run the same
float operations as the one-robot forms they batch (`planning.traffic.repairs._project_on`,
`planning.traffic.jams._route_left`, called from here), so every result is bit-identical:

- `PositionTable`: a positions dict (robot id -> (x, y) [m]) that also holds the positions as one
  (N, 2) array, so the coordinator never converts the dict back to an array;
- `pack`, `Packed`: several polylines as one flat array with offsets (the input of the batch kernels),
  kept between calls while the polylines are;
- `project_rows`: the same with each robot's window computed in the kernel (`Coordinator.update`);
- `project_many`: the route projection of `Repairs._project` for many robots, each looking first only
  at the segments that meet its window (`_project_window`, bit-identical to the full scan);
- `route_left_many`: `planning.traffic.jams.route_left` for many robots;
- the lane rule's batch helpers (`MouthCandidates`, `stood_still_rows`) live in
  `planning.traffic._lane_kernels` (`warm_kernels` compiles them too);
- `jam_blockers`, `jam_band`, `off_passages`, `pocket_pick`, `pocket_offsets`: the jam rule's kernels
  (`planning.traffic._jam_kernels`, re-exported here);

Everything is pure: numpy in, numpy out.

The kernels here compile `planning.traffic.repairs._project_on` and `planning.traffic.jams._route_left`
into themselves, and numba's on-disk cache (``cache=True``) keys them on this file's source stamp only:
after editing one of those two, touch this file (or delete its ``__pycache__/_kernels.*.nb[ic]``), or the
cached kernels keep running the old lines.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from planning.traffic._jam_kernels import (
    jam_band,
    jam_blockers,
    off_passages,
    pocket_offsets,
    pocket_pick,
    track_progress,
)
from planning.traffic.jams import _route_left
from planning.traffic.passages import compact_labels
from planning.traffic.repairs import _project_on

__all__ = ["Packed", "PositionTable", "goal_progress", "jam_band", "jam_blockers", "jam_rows", "off_passages",
           "pack", "pocket_offsets", "pocket_pick", "project_many", "project_rows", "route_left_many",
           "warm_kernels"]


class PositionTable(dict):
    """Robot id -> (x, y) [m] of one (N, 2) array ``xy`` (a dict, so every reader of a positions dict
    takes it as one: ``in``, iteration over the ids, ``[id]``, ``get``, ``items``, ``values``).

    The table copies the positions once (``xy``, C-contiguous float64: later changes to the caller's array
    do not reach it) and holds each robot's row number; ``[id]`` and ``get`` give the row of ``xy`` (a (2,)
    view). Building it costs one array copy and one dict copy (the id -> row table of the last ids
    given is kept), not a Python float per coordinate: the simulator builds one for every coordinator
    update, inside the timed call. Every reader takes ``np.asarray(value, float)``, the same numbers as
    from a list of floats. ``dict(table)`` gives the row numbers.

    Parameters
    ----------
    ids : sequence of str
        Robot ids, one per row of ``xy``.
    xy : ndarray (N, 2) or (N, >2)
        Positions [m] (only the first two columns are read).
    """

    __slots__ = ("ids", "xy")
    _rows_of: tuple = ((), {})    # the last ids given (a copy) and their id -> row table

    def __init__(self, ids, xy: np.ndarray) -> None:
        key = ids if isinstance(ids, list) else list(ids)
        xy = np.array(np.asarray(xy, float)[:, :2], dtype=np.float64, order="C")
        if len(key) != len(xy):
            raise ValueError(f"PositionTable: {len(key)} ids for {len(xy)} positions")
        last = PositionTable._rows_of
        if last[0] == key:
            rows = last[1]
        else:
            rows = {r: k for k, r in enumerate(key)}
            PositionTable._rows_of = (list(key), rows)
        super().__init__(rows)
        self.ids = list(key)
        self.xy = xy

    def __getitem__(self, robot: str) -> np.ndarray:
        return self.xy[dict.__getitem__(self, robot)]

    def get(self, robot: str, default=None):
        k = dict.get(self, robot)
        return default if k is None else self.xy[k]

    def values(self) -> list[np.ndarray]:
        xy = self.xy
        return [xy[k] for k in dict.values(self)]

    def items(self) -> list[tuple[str, np.ndarray]]:
        xy = self.xy
        return [(r, xy[k]) for r, k in dict.items(self)]


def pack(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Polylines (K_i, 2) as one (sum K_i, 2) float array and offsets (n + 1,) int64."""
    off = np.zeros(len(lines) + 1, np.int64)
    if lines:
        np.cumsum([len(w) for w in lines], out=off[1:])
        flat = np.ascontiguousarray(np.concatenate(lines).reshape(-1, 2), dtype=np.float64)
    else:
        flat = np.zeros((0, 2))
    return flat, off


class Packed:
    """`pack` of the same polylines kept between calls: packed again only when one of them is another
    array than last time (routes change at a new goal, a repair or a reroute, not every update)."""

    def __init__(self) -> None:
        self._key: tuple = ()
        self._keep: tuple = ()     # the arrays the key's ids belong to (alive while cached: ids unique)
        self._out: tuple = ()
        self._given: object = None  # the caller's key of the last `keyed` call

    def __call__(self, *columns: list[np.ndarray]) -> tuple:
        """For each list of arrays (all lists of one length, arrays of one list packed together): the
        packed array, then the offsets (of the first list)."""
        keep = tuple(a for col in columns for a in col)
        key = tuple(map(id, keep))
        if key != self._key:
            self._given = None
            flat, off = pack(columns[0])
            rest = [np.ascontiguousarray(np.concatenate(col), dtype=np.float64) if col else np.zeros(0)
                    for col in columns[1:]]
            self._key, self._keep, self._out = key, keep, (flat, *rest, off)
        return self._out

    def keyed(self, key: tuple, columns) -> tuple:
        """As a call on ``columns()`` (a function returning the lists of arrays), packed again only when
        ``key`` differs from the last call's: the caller's word that equal keys mean the same arrays (no
        per-array check; `planning.traffic.coordinator.Coordinator` keys on its robots and
        ``route_epoch``)."""
        if key != self._given:
            self._given = key
            return self(*columns())      # packed again only if some array is another one
        return self._out


@numba.njit(cache=True, nogil=True)
def project_many(wp, cum, off, pts, rows, s_prev, ahead):  # pragma: no cover - compiled
    """`planning.traffic.repairs._project_on` (as `_project_window`) for robot k on route
    ``wp[off[k]:off[k + 1]]`` (K >= 2) with cumulative lengths ``cum`` (packed the same way), point
    ``pts[rows[k]]`` [m], previous arc length ``s_prev[k]`` and window ``ahead[k]`` [m]: (s, d) arrays
    [m]."""
    n = rows.shape[0]
    s = np.empty(n)
    d = np.empty(n)
    for k in range(n):
        a, b = off[k], off[k + 1]
        q = rows[k]
        s[k], d[k] = _project_window(wp[a:b], cum[a:b], pts[q, 0], pts[q, 1], s_prev[k], ahead[k])
    return s, d


@numba.njit(cache=True, nogil=True)
def project_rows(wp, cum, lo, hi, clo, pts, rows, s_prev, t_s, speed, t, out):  # pragma: no cover - compiled
    """`project_many` for robot k on route ``wp[lo[k]:hi[k]]`` (K >= 2) with arc lengths ``cum[clo[k]:clo[k]
    + K]`` (`Coordinator.routes_packed`: every robot's route, the robots' slices of it), with each robot's
    window computed here as `Coordinator._project_all` does in Python, the same float operations: ``3.0 +
    1.5 * speed[k] * max(t - t_s[k], 0)`` [m] (``t_s[k]``: when robot k was last projected [s], -inf for
    never; ``speed[k]`` [m/s]). Writes (s, d) [m] of robot k into ``out[k]`` ((n, 2): no array returned,
    none boxed)."""
    n = rows.shape[0]
    for k in range(n):
        a, b = lo[k], hi[k]
        c = clo[k]
        q = rows[k]
        dt = t - t_s[k]
        ahead = 3.0 + 1.5 * speed[k] * (0.0 if dt < 0.0 else dt)
        out[k, 0], out[k, 1] = _project_window(wp[a:b], cum[c:c + (b - a)], pts[q, 0], pts[q, 1], s_prev[k],
                                               ahead)
    return n


_WINDOW_MARGIN = 1e-6   # [m] far above the rounding of a segment's arc lengths (ulps of metres)


@numba.njit(cache=True, nogil=True)
def _project_window(wp, cum, px, py, s_prev, ahead):  # pragma: no cover - compiled
    """`planning.traffic.repairs._project_on`, bit for bit, looking first only at the segments whose arc
    lengths [cum[k], cum[k + 1]] meet the window [s_prev - 1, s_prev + ahead] (widened by
    ``_WINDOW_MARGIN``: a segment's projection lies within its arc lengths, so no other can be the
    window's), in the same order with the same float operations; the whole route only when none
    qualifies (then the nearest point of all, as `_project_on`)."""
    lo, hi = s_prev - 1.0 - _WINDOW_MARGIN, s_prev + ahead + _WINDOW_MARGIN
    best_w, k_w = math.inf, -1
    s_best_w = 0.0
    for k in range(wp.shape[0] - 1):
        if cum[k + 1] < lo:
            continue
        if cum[k] > hi:
            break
        ax, ay = wp[k, 0], wp[k, 1]
        ex, ey = wp[k + 1, 0] - ax, wp[k + 1, 1] - ay
        ee = ex * ex + ey * ey
        f = ((px - ax) * ex + (py - ay) * ey) / (ee if ee > 0 else 1.0)
        f = min(max(f, 0.0), 1.0)
        d = math.hypot(ax + f * ex - px, ay + f * ey - py)
        s = cum[k] + f * math.sqrt(ee)
        if s >= s_prev - 1.0 and s <= s_prev + ahead and d < best_w:
            best_w, k_w, s_best_w = d, k, s
    if k_w >= 0:
        return max(s_best_w, 0.0), best_w
    return _project_on(wp, cum, px, py, s_prev, ahead)


@numba.njit(cache=True, nogil=True)
def _route_left_many(wp, off, pts):  # pragma: no cover - compiled
    n = pts.shape[0]
    out = np.empty(n)
    for k in range(n):
        a, b = off[k], off[k + 1]
        out[k] = np.inf if b == a else _route_left(wp[a:b], pts[k, 0], pts[k, 1])
    return out


@numba.njit(cache=True, nogil=True)
def _route_left_rows(wp, lo, hi, pts):  # pragma: no cover - compiled
    """`_route_left_many` on the slices ``wp[lo[k]:hi[k]]`` of one packed array (inf for an empty one)."""
    n = pts.shape[0]
    out = np.empty(n)
    for k in range(n):
        a, b = lo[k], hi[k]
        out[k] = np.inf if b == a else _route_left(wp[a:b], pts[k, 0], pts[k, 1])
    return out


def route_left_many(routes: list[np.ndarray], pts: np.ndarray, packed: Packed | None = None) -> np.ndarray:
    """`planning.traffic.jams.route_left` of each route (K_i, 2) [m] from point ``pts[i]`` [m], (N,);
    ``packed`` keeps the packed routes between calls."""
    if not routes:
        return np.zeros(0)
    routes = [r if r.dtype == np.float64 and r.ndim == 2 else np.asarray(r, np.float64).reshape(-1, 2)
              for r in routes]
    flat, off = (packed or Packed())(routes)
    return _route_left_many(flat, off, np.asarray(pts, np.float64).reshape(-1, 2))


def goal_progress(co, positions: dict) -> tuple[list[str], np.ndarray, list[float], list[float]]:
    """The jam rule's per-robot measures (`planning.traffic.jams.JamRule.step`) for every robot of
    coordinator ``co`` in ``positions``, at once: (ids, positions (N, 2) [m] (a copy), straight distance to
    the goal [m], `planning.traffic.jams.route_left` [m]). Whether a robot's goal is still its track's is
    the jam rule's own test (`planning.traffic.jam_tracks.ProgressTracks`, `track_progress`)."""
    robots = co._robots
    # the robots, their records and goals stay while the robots and the positions' rows do (goals change
    # only with a new goal: `Coordinator.version`)
    src = positions.ids if isinstance(positions, PositionTable) else None
    cache = co._progress
    if src is not None and cache and cache[0] == (co.version, src):
        ids, rbs, G = cache[1:4]
    else:
        ids = [rid for rid in robots if rid in positions]
        rbs = [robots[r] for r in ids]
        G = np.asarray([rb.goal for rb in rbs], np.float64).reshape(-1, 2)
        R = np.asarray([rb.radius for rb in rbs], np.float64)
        co._progress = ((co.version, list(src)), ids, rbs, G, R) if src is not None else ()
    if not ids:
        return ids, np.zeros((0, 2)), [], []
    P = np.array(co.points(positions, ids), dtype=np.float64)
    D = np.hypot(P[:, 0] - G[:, 0], P[:, 1] - G[:, 1]).tolist()
    # every robot's route packed once per route change (`Coordinator.routes_packed`), these robots' slices
    flat, off, _cum, _coff, at = co.routes_packed()
    kept = co._progress_off
    if not kept or kept[0] != co._allp_key or kept[1] is not ids:
        ks = np.asarray([at[r] for r in ids], np.int64)
        kept = co._progress_off = (co._allp_key, ids, off[ks], off[ks + 1])
    L = _route_left_rows(flat, kept[2], kept[3], P).tolist()
    return ids, P, D, L


def jam_rows(co, ids: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Goals (N, 2) [m] and radii (N,) [m] of robots ``ids`` of coordinator ``co`` (the jam rule's
    `JamRule._resolve`): `goal_progress`'s arrays of this step when they are of the same robots and
    robot version (goals and radii change only with `Coordinator.set_goal`), else built afresh."""
    cache = co._progress
    if cache and cache[0][0] == co.version and cache[1] == ids:
        return cache[3], cache[4]
    robots = co._robots
    return (np.asarray([robots[r].goal for r in ids], np.float64).reshape(-1, 2),
            np.asarray([robots[r].radius for r in ids], np.float64))



def warm_kernels() -> None:
    """Compile (or load from numba's on-disk cache) every kernel of the coordinator's update on tiny
    inputs, so that no compile lands in a tick (`service.commands.warmup`)."""
    from planning.grid import OccupancyGrid
    from planning.traffic._lane_kernels import (
        _mouth_lane_pairs_into,
        _mouth_lanes,
        _mouth_lanes_into,
        _mouth_mask,
        stood_still_rows,
    )
    from planning.traffic.passages import _labels_at, _zone_fill, segments_clear

    wp = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    cum = np.array([0.0, 1.0, 2.0])
    flat, off = pack([wp])
    pts = np.array([[0.5, 0.1]])
    project_many(flat, cum, off, pts, np.zeros(1, np.int64), np.zeros(1), np.ones(1))
    project_rows(flat, cum, off[:1], off[1:], off[:1], pts, np.zeros(1, np.int64), np.zeros(1),
                 np.full(1, -np.inf), np.ones(1), 0.5, np.zeros((1, 2)))
    _project_on(wp, cum, 0.5, 0.1, 0.0, 1.0)        # one robot's (`Repairs._project`, controller replans)
    _route_left_many(flat, off, pts)
    _route_left_rows(flat, off[:1], off[1:], pts)
    two, still = np.vstack([pts, pts]), np.ones(2, np.bool_)
    jam_blockers(two, np.ones(2), np.zeros((2, 2)), still, wp, 0, 0.15, 0.05)       # a band, one point
    jam_blockers(two, np.ones(2), np.zeros((2, 2)), still, wp[:1], 0, 0.15, 0.05)
    free = np.full((4, 4), np.inf)
    off_passages(free, 0.0, 0.0, 0.1, pts, 0.6)
    jam_band(wp, 0.5, 0.1, 2.0)
    offs = pocket_offsets((0.6,))                    # read-only, as `JamRule._pocket` passes it
    pocket_pick(offs, two, np.ones(2), 0, 1, wp, np.zeros((0, 2)), free, free, np.zeros((4, 4), np.bool_),
                0.0, 0.0, 0.1, 0.15, 0.6, 0.15, np.zeros(0))
    pocket_pick(offs, two, np.ones(2), 0, 1, wp[:1], wp, free, free, np.zeros((4, 4), np.bool_),
                0.0, 0.0, 0.1, 0.15, 0.6, 0.15, np.ones(len(offs)))
    one, no = np.zeros(1, np.int64), np.zeros(1, np.bool_)
    f1, f2 = np.zeros(1), np.zeros((1, 2))
    track_progress(one, no, f2, f1, f1, f1, f1, f1, f2, f2, pts, pts, f1, f1, no, False, 0.0, 0.5, 0.5,
                   np.zeros((1, 2)), np.zeros(1, np.bool_))     # (the jam rule's progress on its tracks)
    zone = np.zeros((4, 4), np.int64)
    _zone_fill(zone, np.array([[0.2, 0.2]]), np.zeros((1, 2), np.int64), 2, 0.0, 0.0, 0.1, 0.3)
    _labels_at(zone, 0.0, 0.0, 0.1, pts, 1)
    _mouth_mask(pts, pts, np.zeros(1, np.int64), zone, 0.0, 0.0, 0.1, 1.0)
    _mouth_lanes(pts, pts, np.zeros(1, np.int64), zone, 0.0, 0.0, 0.1, 1.0, pts, 1.0)
    small = compact_labels(zone)                      # the per-update lookups' int8 grids
    _labels_at(small, 0.0, 0.0, 0.1, pts, 0)
    _mouth_lanes(pts, pts, np.zeros(1, np.int64), small, 0.0, 0.0, 0.1, 1.0, pts, 1.0)
    _mouth_lanes_into(pts, pts, np.zeros(1, np.int64), small, 0.0, 0.0, 0.1, 1.0, pts, 1.0,
                      np.zeros(1, np.int64), np.zeros((1, 1), np.bool_))
    _mouth_lane_pairs_into(pts, pts, pts, np.zeros(1, np.int64), small, 0.0, 0.0, 0.1, 1.0, pts, 1.0,
                           np.zeros(1, np.int64), np.zeros(1, np.bool_), np.zeros(1), np.zeros(1, np.int64),
                           np.zeros(1, np.int64))
    stood_still_rows(pts, np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros((1, 2)), np.zeros(1),
                     np.zeros(1, np.bool_), 0.0, 0.3, 3.0, np.zeros(1, np.bool_))
    grid = OccupancyGrid(np.zeros((4, 4), bool), resolution=0.1)
    segments_clear(grid, (0.05, 0.05), np.array([[0.35, 0.35]]), np.zeros((4, 4), bool))
