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
- `MouthCandidates`: the intrusion rule's robots in front of a mouth in use, with the lanes they are
  near (`MouthCandidates.near_lanes`, one compiled pass `_mouth_lanes`);
- `stood_still_rows`: the lane rule's stood-still clocks of many robots (`_StillClocks`);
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
from collections.abc import Container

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

__all__ = ["MouthCandidates", "Packed", "PositionTable", "goal_progress", "holder_entries", "jam_band",
           "jam_blockers", "jam_rows", "lane_hits", "off_passages", "pack", "pocket_offsets",
           "pocket_pick", "project_many", "project_rows", "route_left_many", "warm_kernels"]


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


_NO_POINTS = np.zeros((0, 2))
_NO_POINTS.flags.writeable = False


class MouthCandidates:
    """The robots of `planning.traffic.lanes.LaneRule._clear_mouths`: outside every passage, not
    holding (the rule skips those), within ``goal_m`` of their goal and closer than ``reach`` to some
    mouth (`PassageMap.near_mouths`' cell mask), found in one compiled pass over this update's positions
    with the goals kept as an array while the robots stay the same (`Coordinator.version`). The same
    robots, in the same (the coordinator's) order, as a pass over every robot."""

    def __init__(self) -> None:
        self._key = -1              # the coordinator's robot version the goals are of
        self._keep: dict = {}       # the row table (robot -> row) they are in
        self._goals = np.zeros((0, 2))
        self._names_of: dict | None = None   # the row table ``_names`` lists, and the robots' ranks
        self._names: list[str] = []
        self._rank_of = -1
        self._rank: dict[str, int] = {}
        self._zone_of: tuple = ()            # (reach, passage map) of ``_zone``, and the grid's geometry
        self._zone = np.zeros((0, 0), np.int64)
        self._geo = (0.0, 0.0, 1.0)
        self._centres = np.zeros((0, 2))
        self._lane_mouths: list[int] = []    # the mouths of the last call's lanes, and their centres
        self._lane_list: list[int] | None = None   # the list given for them at the last call
        self._lane_centres = np.zeros((0, 2))
        self._buf_rows = np.zeros(0, np.int64)          # `_mouth_lanes_into`'s outputs, kept between calls
        self._buf_hit = np.zeros((0, 0), np.bool_)
        self._buf_near = np.zeros(0, np.bool_)
        self._buf_dend = np.zeros(0)
        self._buf_pq = np.zeros(0, np.int64)             # `_mouth_lane_pairs_into`'s (row, lane) pairs
        self._buf_pl = np.zeros(0, np.int64)
        self._ends_key, self._ends_ver = -1, -1          # route_epoch, version of ``_ends``, and its rows
        self._ends_of: dict | None = None
        self._ends = np.zeros((0, 2))                    # the end of each row's route [m] (NaN: none)
        self._routes: list = []                          # each row's route (the arrays ``_ends`` is of)

    def __call__(self, co, positions: dict, reach: float, goal_m: float,
                 exclude: dict) -> tuple[list[str], np.ndarray]:
        """(ids, positions (M, 2) [m]) of the candidates, in ``co._robots`` order, ``exclude`` left out."""
        src, row, pts = co._points          # this update's positions (`TurnTable._track_intruders`)
        if src is not positions or not len(pts) or len(co._lab_arr) != len(pts):
            return self._slow(co, positions, reach, goal_m, exclude)
        robots = co._robots
        if row is not self._keep or co.version != self._key:   # robots (goals) or rows changed
            self._key, self._keep = co.version, row
            self._goals = np.asarray([robots[r].goal for r in row], np.float64).reshape(-1, 2)
        pm, g = co.pm, co.grid
        zone = pm.mouth_zone(reach)
        ok = _mouth_mask(np.ascontiguousarray(pts, np.float64), self._goals, co._lab_arr, zone,
                         float(g.origin[0]), float(g.origin[1]), float(g.resolution), float(goal_m))
        hit = np.flatnonzero(ok).tolist()
        if not hit:
            return [], np.zeros((0, 2))
        if self._names_of is not row:
            self._names_of, self._names = row, list(row)
        names = self._names
        got = {names[k]: k for k in hit if names[k] not in exclude and not robots[names[k]].hold}
        if not got:
            return [], np.zeros((0, 2))
        ids = self._in_order(co, got)
        return ids, pts[[got[r] for r in ids]]

    def _in_order(self, co, got: dict) -> list[str]:
        """The robot ids of ``got`` in the coordinator's order of robots."""
        if len(got) == 1:
            return list(got)
        if self._rank_of != co.version:
            self._rank_of, self._rank = co.version, {r: k for k, r in enumerate(co._robots)}
        return sorted(got, key=self._rank.__getitem__)

    def near_lanes(self, co, positions: dict, reach: float, goal_m: float, exclude: dict,
                   mouths: list[int], held_ok: Container[str] = (),
                   ) -> tuple[list[str], np.ndarray, list[tuple[int, list[int]]]]:
        """The candidates (as a call) that are closer than ``reach`` [m] to the centre of some lane's mouth
        (ids ``mouths``, `PassageMap.mouth_centre`), their positions (M, 2) [m], and `lane_hits` over them:
        the same lanes, in order, and the same robots per lane, in the coordinator's order, found in one
        compiled pass (the candidates no lane is near are left out: nothing is done with them)."""
        src, row, pts = co._points
        if src is not positions or not len(pts) or len(co._lab_arr) != len(pts):
            ids, P = self._slow(co, positions, reach, goal_m, exclude, held_ok)
            return ids, P, (lane_hits([co.pm.mouth_centre(m) for m in mouths], P, reach) if ids else [])
        robots = co._robots
        if row is not self._keep or co.version != self._key:   # robots (goals) or rows changed
            self._key, self._keep = co.version, row
            self._goals = np.asarray([robots[r].goal for r in row], np.float64).reshape(-1, 2)
        self._lane_setup(co, reach, mouths)
        C = self._lane_centres
        ox, oy, res = self._geo
        n, nl = len(pts), len(C)
        if self._buf_rows.shape[0] < n or self._buf_hit.shape != (max(n, self._buf_rows.shape[0]), nl):
            self._buf_rows = np.zeros(max(n, self._buf_rows.shape[0]), np.int64)
            self._buf_hit = np.zeros((self._buf_rows.shape[0], nl), np.bool_)
        m = _mouth_lanes_into(pts if pts.flags.c_contiguous else np.ascontiguousarray(pts, np.float64),
                              self._goals, co._lab_arr, self._zone, ox, oy, res, float(goal_m), C,
                              float(reach), self._buf_rows, self._buf_hit)
        if not m:
            return [], np.zeros((0, 2)), []
        lanes_of = [[li for li, h in enumerate(hit) if h] for hit in self._buf_hit[:m].tolist()]
        return self.pick(co, (pts, self._buf_rows[:m].tolist(), lanes_of, (), (), row), exclude, False,
                         held_ok)

    def lanes_found(self, co, positions: dict, reach: float, near_m: float,
                    mouths: list[int]) -> tuple | None:
        """The compiled pass of `near_lanes` at any distance from the goal (``goal_m`` = inf), once for both
        of the lane rule's tests, with each row's goal test at ``near_m`` [m] (the comparison `_mouth_mask`
        makes) and its distance to its route's end: (positions (N, 2), rows (M,) list, the lanes each row
        is near (M,) list: a lane index each when every row is near one lane, else a list of them each,
        near (M,) list, the distances to the routes' ends (M,) list [m] (NaN: no route), the row table),
        read by `pick` and `pick_both`; None when this update's positions are not the tracked array (then
        `near_lanes` takes its general path). The rows within ``near_m`` are those a pass at ``goal_m`` =
        ``near_m`` finds (a finite distance below ``near_m`` is below inf), with the same hits."""
        src, row, pts = co._points
        if src is not positions or not len(pts) or len(co._lab_arr) != len(pts):
            return None
        robots = co._robots
        if row is not self._keep or co.version != self._key:   # robots (goals) or rows changed
            self._key, self._keep = co.version, row
            self._goals = np.asarray([robots[r].goal for r in row], np.float64).reshape(-1, 2)
        if self._ends_key != co.route_epoch or self._ends_ver != co.version or self._ends_of is not row:
            self._route_ends(co, row)
        self._lane_setup(co, reach, mouths)
        ox, oy, res = self._geo
        n, nl = len(pts), len(self._lane_centres)
        if self._buf_rows.shape[0] < n or self._buf_pl.shape[0] < n * nl:
            self._buf_rows = np.zeros(max(n, self._buf_rows.shape[0]), np.int64)
            self._buf_near = np.zeros(self._buf_rows.shape[0], np.bool_)
            self._buf_dend = np.zeros(self._buf_rows.shape[0])
            self._buf_pq = np.zeros(max(n * nl, 1), np.int64)
            self._buf_pl = np.zeros(max(n * nl, 1), np.int64)
        if not pts.flags.c_contiguous:
            pts = np.ascontiguousarray(pts, np.float64)
        m, npair = _mouth_lane_pairs_into(pts, self._goals, self._ends, co._lab_arr, self._zone, ox, oy, res,
                                          float(near_m), self._lane_centres, float(reach), self._buf_rows,
                                          self._buf_near, self._buf_dend, self._buf_pq, self._buf_pl)
        if not m:
            return pts, [], [], [], [], row
        if npair == m:        # one lane each (the usual case): pair q is row q's
            lanes_of = self._buf_pl[:m].tolist()
        else:
            lanes_of = [[] for _q in range(m)]
            for q, li in zip(self._buf_pq[:npair].tolist(), self._buf_pl[:npair].tolist(), strict=True):
                lanes_of[q].append(li)
        return (pts, self._buf_rows[:m].tolist(), lanes_of, self._buf_near[:m].tolist(),
                self._buf_dend[:m].tolist(), row)

    def _route_ends(self, co, row: dict) -> None:
        """``_ends``: the end of the route of the robot of each row of ``row`` [m] (NaN: no route), kept
        while ``co.route_epoch`` and ``co.version`` are (a route changes only by `Coordinator._set_route`
        or with a new robot record) and the row table is the same object; at a new route epoch only the
        rows whose route is another array are read again."""
        robots = co._robots
        if self._ends_ver == co.version and self._ends_of is row:
            routes = self._routes
            for k, r in enumerate(row):
                wp = robots[r].route
                if wp is not routes[k]:
                    routes[k] = wp
                    self._ends[k] = wp[-1] if len(wp) else np.nan
        else:
            self._routes = [robots[r].route for r in row]
            self._ends = np.asarray([wp[-1] if len(wp) else (np.nan, np.nan) for wp in self._routes],
                                    np.float64).reshape(-1, 2)
        self._ends_key, self._ends_ver, self._ends_of = co.route_epoch, co.version, row

    def pick(self, co, found: tuple, exclude: dict, near_only: bool,
             held_ok=()) -> tuple[list[str], np.ndarray, list[tuple[int, list[int]]]]:
        """`near_lanes`' answer from a pass of `lanes_found`: at ``goal_m`` = its ``near_m`` when
        ``near_only``, else at any distance; ``exclude`` and robots holding (but those in ``held_ok``) left
        out as they are now."""
        pts, found_rows, lanes_of, near, _dend, row = found
        if near_only:
            qs = [q for q, nr in enumerate(near) if nr]
            if not qs:
                return [], np.zeros((0, 2)), []
        else:
            qs = range(len(found_rows))
        if self._names_of is not row:
            self._names_of, self._names = row, list(row)
        names, robots = self._names, co._robots
        got = {}                  # robot -> its row of ``found``, in the rows' order
        for q in qs:
            r = names[found_rows[q]]
            if r not in exclude and (not robots[r].hold or r in held_ok):
                got[r] = q
        if not got:
            return [], np.zeros((0, 2)), []
        ids = self._in_order(co, got)
        return ids, pts[[found_rows[got[r]] for r in ids]], self._by_lane(ids, got, lanes_of)

    def pick_both(self, co, found: tuple, exclude: dict, held_ok) -> tuple[tuple, tuple, list[float]]:
        """`pick` with ``near_only`` (no ``held_ok``) and without (with ``held_ok``) at once, the same
        answers: one pass over the rows and one sort (the first answer's robots are those of the second
        within ``near_m`` of their goal and not holding, in its order), and the second's robots'
        distances to their routes' ends [m] (`lanes_found`)."""
        pts, found_rows, lanes_of, near, dend, row = found
        if self._names_of is not row:
            self._names_of, self._names = row, list(row)
        names, robots = self._names, co._robots
        got = {}                  # robot -> its row of ``found``, in the rows' order
        near_got = {}             # those of the near-only answer
        for q, k in enumerate(found_rows):
            r = names[k]
            if r in exclude:
                continue
            if not robots[r].hold:
                got[r] = q
                if near[q]:
                    near_got[r] = q
            elif r in held_ok:
                got[r] = q
        none = ([], _NO_POINTS, [])
        if not got:
            return none, none, []
        ids = self._in_order(co, got)
        rows = [found_rows[got[r]] for r in ids]
        both = (ids, pts[rows], self._by_lane(ids, got, lanes_of))
        if not near_got:
            return none, both, [dend[got[r]] for r in ids]
        nids = [r for r in ids if r in near_got] if len(near_got) < len(got) else ids
        near_ans = (nids, pts[[found_rows[near_got[r]] for r in nids]],
                    self._by_lane(nids, near_got, lanes_of))
        return near_ans, both, [dend[got[r]] for r in ids]

    @staticmethod
    def _by_lane(ids: list[str], got: dict, lanes_of: list) -> list[tuple[int, list[int]]]:
        """(lane, the indices into ``ids`` of the robots near it, ascending), lanes ascending (`lane_hits`'
        form); ``got``: robot -> its row of `lanes_found`'s ``lanes_of``."""
        lanes: dict[int, list[int]] = {}     # lane -> the robots (indices into ``ids``) it is near
        if lanes_of and isinstance(lanes_of[0], int):
            for k, r in enumerate(ids):
                lanes.setdefault(lanes_of[got[r]], []).append(k)
        else:
            for k, r in enumerate(ids):
                for li in lanes_of[got[r]]:
                    lanes.setdefault(li, []).append(k)
        return sorted(lanes.items())

    def _lane_setup(self, co, reach: float, mouths: list[int]) -> None:
        """The mouth zone at ``reach``, the grid's geometry, the mouth centres and the lanes' centres."""
        if not self._zone_of or self._zone_of[0] != reach or self._zone_of[1] is not co.pm:
            g = co.grid
            self._zone_of, self._zone = (reach, co.pm), compact_labels(co.pm.mouth_zone(reach))
            self._geo = (float(g.origin[0]), float(g.origin[1]), float(g.resolution))
            self._centres = np.zeros((max(co.pm.mouth_passage, default=0) + 1, 2))   # mouth id -> centre
            for m in co.pm.mouth_passage:
                self._centres[m] = co.pm.mouth_centre(m)
            self._lane_mouths = []
        if mouths is not self._lane_list and mouths != self._lane_mouths:   # (the lanes in use change with
            self._lane_mouths, self._lane_centres = list(mouths), self._centres[mouths]   # grants, releases)
        self._lane_list = mouths     # (`LaneRule`'s kept lanes' list of mouths: never changed in place)

    @staticmethod
    def _slow(co, positions: dict, reach: float, goal_m: float,
              exclude: dict, held_ok: Container[str] = ()) -> tuple[list[str], np.ndarray]:
        ids = [r for r in co._robots if r in positions and r not in exclude
               and (not co._robots[r].hold or r in held_ok)]
        if not ids:
            return [], np.zeros((0, 2))
        P = co.points(positions, ids)
        G = np.asarray([co._robots[r].goal for r in ids], np.float64).reshape(-1, 2)
        labels = co._labels
        lab = (np.asarray([labels[r] for r in ids]) if all(r in labels for r in ids)
               else co.pm.cell_label(P))
        rows = np.flatnonzero(co.pm.near_mouths(P, reach) & (lab == 0) & (np.hypot(*(P - G).T) < goal_m))
        return [ids[k] for k in rows.tolist()], P[rows]


def holder_entries(co) -> list[tuple[int, str, tuple[int, int]]]:
    """Every (passage, robot, direction) of coordinator ``co``'s holders table (``co._holders``), in its
    iteration order, kept while ``co.holders_epoch`` is (grants, releases and drops count it,
    `planning.traffic.turns`): the intrusion rule's lanes read them every update, and the table has an
    entry, mostly empty, for every passage ever asked about (a walk over it touched them all)."""
    kept = co._holder_entries
    if kept[0] != co.holders_epoch:
        kept = co._holder_entries = (co.holders_epoch, [(p, o, d) for p, held in co._holders.items()
                                                        for o, d in held.items()])
    return kept[1]


def lane_hits(centres: list[np.ndarray], pts: np.ndarray, reach: float) -> list[tuple[int, list[int]]]:
    """For each mouth centre (2,) [m] that some point of ``pts`` (M, 2) [m] is closer than ``reach`` [m]
    to: (its index, the indices of those points, ascending). Few lanes and few points: plain floats
    (``math.hypot`` is the C ``hypot`` that ``numpy.hypot`` calls, so the same comparisons)."""
    Q = np.asarray(pts, np.float64).reshape(-1, 2).tolist()
    out = []
    for li, c in enumerate(centres):
        cx, cy = float(c[0]), float(c[1])
        near = [k for k, (qx, qy) in enumerate(Q) if math.hypot(qx - cx, qy - cy) < reach]
        if near:
            out.append((li, near))
    return out


@numba.njit(cache=True, nogil=True)
def _mouth_mask(pts, goals, lab, zone, ox, oy, res, goal_m):  # pragma: no cover - compiled
    """(N,) bool: point k outside every passage (``lab[k] == 0``), in the cell mask ``zone`` (off the grid:
    True, as `PassageMap.near_mouths`) and closer than ``goal_m`` [m] to ``goals[k]``."""
    h, w = zone.shape
    out = np.zeros(pts.shape[0], np.bool_)
    for k in range(pts.shape[0]):
        if lab[k] != 0:
            continue
        if not math.hypot(pts[k, 0] - goals[k, 0], pts[k, 1] - goals[k, 1]) < goal_m:
            continue
        ci = (pts[k, 0] - ox) / res
        cj = (pts[k, 1] - oy) / res
        z = True
        if math.isfinite(ci) and math.isfinite(cj) and abs(ci) <= 2.0**62 and abs(cj) <= 2.0**62:
            i, j = math.floor(ci), math.floor(cj)
            if 0 <= i < w and 0 <= j < h:
                z = zone[j, i] > 0
        out[k] = z
    return out


@numba.njit(cache=True, nogil=True)
def _mouth_lanes(pts, goals, lab, zone, ox, oy, res, goal_m, centres, reach):  # pragma: no cover
    """The rows k (M,) of the points that pass `_mouth_mask` and are closer than ``reach`` [m] to some
    centre (L, 2) [m], ascending, and (M, L) bool: closer to centre l (the distance `lane_hits` compares)."""
    n, nl = pts.shape[0], centres.shape[0]
    hit = np.zeros((n, nl), np.bool_)
    rows = np.zeros(n, np.int64)
    m = _mouth_lanes_into(pts, goals, lab, zone, ox, oy, res, goal_m, centres, reach, rows, hit)
    return rows[:m], hit[:m]


@numba.njit(cache=True, nogil=True)
def _mouth_lanes_into(pts, goals, lab, zone, ox, oy, res, goal_m, centres, reach, rows,
                      hit):  # pragma: no cover - compiled
    """`_mouth_lanes` written into ``rows`` (>= N,) and ``hit`` (>= N, L) (their first M rows; the rest
    left as it was); returns M. No array is returned, so a call boxes none (numba's boxing of a returned
    array costs a microsecond or more, several calls an update)."""
    ok = _mouth_mask(pts, goals, lab, zone, ox, oy, res, goal_m)
    n, nl = pts.shape[0], centres.shape[0]
    m = 0
    for k in range(n):
        if ok[k]:
            anyhit = False
            for li in range(nl):
                h = math.hypot(pts[k, 0] - centres[li, 0], pts[k, 1] - centres[li, 1]) < reach
                hit[m, li] = h
                anyhit = anyhit or h
            if anyhit:
                rows[m] = k
                m += 1
    return m


@numba.njit(cache=True, nogil=True)
def _mouth_lane_pairs_into(pts, goals, ends, lab, zone, ox, oy, res, near_m, centres, reach, rows, near,
                           dend, pair_q, pair_l):  # pragma: no cover - compiled
    """`_mouth_lanes_into` at ``goal_m`` = inf with its hits as (row, lane) pairs: ``rows[q]`` the rows
    (ascending), ``near[q]``: row ``rows[q]`` closer than ``near_m`` [m] to its goal (`_mouth_mask`'s
    comparison), ``dend[q]`` its distance [m] to ``ends[rows[q]]`` (the end of its route; NaN there: none,
    and the distance is NaN), and ``pair_q[j]``, ``pair_l[j]`` the lanes each row is closer than ``reach``
    to (rows ascending, lanes ascending within a row; ``pair_q`` indexes ``rows``). The same float
    operations as the forms it replaces (``hypot`` of the differences). Returns (M, the pairs' count)."""
    ok = _mouth_mask(pts, goals, lab, zone, ox, oy, res, np.inf)
    n, nl = pts.shape[0], centres.shape[0]
    m, j = 0, 0
    for k in range(n):
        if ok[k]:
            j0 = j
            for li in range(nl):
                if math.hypot(pts[k, 0] - centres[li, 0], pts[k, 1] - centres[li, 1]) < reach:
                    pair_q[j] = m
                    pair_l[j] = li
                    j += 1
            if j > j0:
                rows[m] = k
                near[m] = math.hypot(pts[k, 0] - goals[k, 0], pts[k, 1] - goals[k, 1]) < near_m
                dend[m] = np.hypot(pts[k, 0] - ends[k, 0], pts[k, 1] - ends[k, 1])
                m += 1
    return m, j


@numba.njit(cache=True, nogil=True)
def stood_still_rows(pts, prow, slot, at, since, on, t, moved_m, stuck_s, out):  # pragma: no cover
    """`planning.traffic.lanes._stood_still` for robots at rows ``prow`` of ``pts`` (N, 2) [m] whose
    clocks are at ``slot`` of ``at`` (where, (M, 2) [m]), ``since`` [s] and ``on`` (the clock runs):
    ``out[k]`` True when robot k has moved less than ``moved_m`` for ``stuck_s``; a robot without a
    clock, or that has moved that far, starts its clock at ``t``; afterwards only these robots' clocks
    run. The same float operations as the one-robot form (the distance by ``hypot``)."""
    runs = np.zeros(len(on), np.bool_)
    for k in range(len(prow)):
        r, j = prow[k], slot[k]
        x, y = pts[r, 0], pts[r, 1]
        if not on[j] or np.hypot(x - at[j, 0], y - at[j, 1]) >= moved_m:
            at[j, 0], at[j, 1], since[j] = x, y, t
            out[k] = False
        else:
            out[k] = t - since[j] >= stuck_s
        runs[j] = True
    on[:] = runs


def warm_kernels() -> None:
    """Compile (or load from numba's on-disk cache) every kernel of the coordinator's update on tiny
    inputs, so that no compile lands in a tick (`service.commands.warmup`)."""
    from planning.grid import OccupancyGrid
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
