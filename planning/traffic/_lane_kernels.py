"""The lane rule's batch helpers (`planning.traffic.lanes.LaneRule`): one compiled pass over all robots.

- `MouthCandidates`: the robots in front of a mouth in use, with the lanes they are near
  (`MouthCandidates.near_lanes`, one compiled pass `_mouth_lanes`; `lanes_found` and `pick_both`: both of
  the lane rule's tests from one pass, `_mouth_lane_pairs_into`);
- `holder_entries`: the holders table's entries, kept while it is;
- `lane_hits`: the general path's lane test in plain floats;
- `stood_still_rows`: the lane rule's stood-still clocks of many robots (`_StillClocks`).

The same float operations as the one-robot forms they batch, so every result is bit-identical
(docs/traffic-rounds.md "Coordination CPU"). Pure: numpy in, numpy out.
`planning.traffic._kernels.warm_kernels` compiles them with the coordinator's other kernels.
"""

from __future__ import annotations

import math
from collections.abc import Container

import numba
import numpy as np

from planning.traffic.passages import compact_labels

__all__ = ["MouthCandidates", "holder_entries", "lane_hits", "stood_still_rows"]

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
