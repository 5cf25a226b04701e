"""The passage reservation table of `planning.traffic.coordinator`: requests, grants, releases.

Each passage is a resource reserved by robots over a time interval (the reservation table of prioritized
planning on a graph of passages; the resource view of safe-interval planning: Phillips and Likhachev,
"SIPP: Safe interval path planning for dynamic environments", ICRA 2011), executed in order (Hoenig et
al., "Persistent and robust execution of MAPF schedules in warehouses", RA-L 2019): a robot *requests* its
next passage within ``grant_distance`` of the mouth; requests are granted first come, first served, to
convoys going one way (same entry and exit mouths); robots found inside a passage they hold no grant for
count as holders going every way. It also predicts, for dynamic rerouting, when each mouth will be free
(`TurnTable._free_at`) and, for the timed plans, when the robots ahead will be through.

`TurnTable` is a mixin of `planning.traffic.coordinator.Coordinator` (it holds no state of its own: the
tables ``_holders``, ``_requests``, ``_slots`` and ``_intruders`` are the coordinator's, which
`planning.traffic.intrusions` and `planning.traffic.jams` read too).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planning.traffic._kernels import PositionTable
from planning.traffic.passages import Crossing
from planning.traffic.routing import CLOSED_S

if TYPE_CHECKING:
    from planning.traffic.coordinator import TrafficParams, _Robot
    from planning.traffic.passages import PassageMap
    from planning.traffic.routing import Router

__all__ = ["TurnTable", "positions_array"]

# the empty positions and labels of ``_points`` and ``_lab_arr`` between updates (read only: shared, so
# that no update allocates them)
NO_POINTS = np.zeros((0, 2))
NO_POINTS.flags.writeable = False
NO_LABELS = np.zeros(0, np.int64)
NO_LABELS.flags.writeable = False


class TurnTable:
    """Requests, grants and releases of passages (a mixin of `Coordinator`; see the module docstring)."""

    params: TrafficParams
    pm: PassageMap
    router: Router | None
    clear_distance: float
    _robots: dict[str, _Robot]
    _holders: dict[int, dict[str, tuple[int, int]]]
    _requests: dict[int, dict[str, float]]
    _slots: dict[int, dict[str, int]]
    _intruders: dict[str, int]
    _mouths: dict[int, list[int]]
    _length: dict[int, float]
    _labels: dict[str, int]
    _points: tuple[dict, dict[str, int], np.ndarray]
    _lab_arr: np.ndarray
    _row_ids: list[str] | None
    _row: dict[str, int]
    _row_src: tuple
    _lab_keys: list[str] | None
    _lab_dict: dict[str, int]
    _lab_list: list[int] | None
    version: int
    holders_epoch: int
    _intruders_kept: tuple

    def _request_if_near(self, rb: _Robot, t: float) -> None:
        c = rb.pending
        if c is None or rb.granted or rb.t_req is not None:
            return
        if c.s_in - rb.s <= self.params.grant_distance:
            rb.t_req = t
            self._requests.setdefault(c.passage, {})[rb.id] = t

    @staticmethod
    def _compatible(a: tuple[int, int], b: tuple[int, int]) -> bool:
        return a == b and 0 not in a

    def _conflicting_requests(self, rb: _Robot, c: Crossing) -> bool:
        for other in self._requests.get(c.passage, {}):
            o = self._robots[other].pending
            if other != rb.id and o is not None and not self._compatible(o.direction, c.direction):
                return True
        return False

    def _grant(self, rb: _Robot, t: float) -> None:
        c = rb.pending
        assert c is not None
        self._requests.get(c.passage, {}).pop(rb.id, None)
        holders = self._holders.setdefault(c.passage, {})
        # robots granted before it and not yet in enter first, one spacing (2 r + 0.5 m) apart
        ahead = sum(1 for o in holders
                    if (oc := self._robots[o].pending) is not None and self._robots[o].s < oc.s_in)
        holders[rb.id] = c.direction
        self.holders_epoch += 1
        rb.granted, rb.t_req, rb.t_grant = True, None, t
        rb.s_progress, rb.t_progress = rb.s, t
        v = max(rb.speed * self.params.speed_factor, 1e-3)
        rb.eta_grant = (max(c.s_in - rb.s, 0.0) + ahead * (2 * rb.radius + 0.5)) / v
        if rb.slot is not None:
            self._slots.get(rb.slot[0], {}).pop(rb.id, None)
            rb.slot = None

    def _release(self, rb: _Robot) -> None:
        c = rb.pending
        if c is not None:
            self._holders.get(c.passage, {}).pop(rb.id, None)
            self.holders_epoch += 1
        rb.granted = False

    def _drop(self, rb: _Robot, keep_slot: bool = False) -> None:
        self._intruders.pop(rb.id, None)
        for d in self._holders.values():
            d.pop(rb.id, None)
        self.holders_epoch += 1
        for d in self._requests.values():
            d.pop(rb.id, None)
        if not keep_slot:
            for d in self._slots.values():
                d.pop(rb.id, None)
            rb.slot = None

    def _serve(self, t: float) -> list[_Robot]:
        """Grant requests first come, first served per passage; returns the robots just granted."""
        out = []
        for p, req in self._requests.items():
            if not req:
                continue
            holders = self._held(p)
            queue = sorted(req.items(), key=lambda kv: (kv[1], kv[0]))
            if not holders.keys() - {queue[0][0]}:
                # the passage is free (or held only by its earliest requester: a robot asking from inside,
                # where it was pushed or backed out to, counts as going every way and must not wait for
                # itself): its earliest request opens a turn for every robot waiting to go the same way (a
                # convoy); later arrivals queue behind the other side's waiting robots
                head = self._robots[queue[0][0]].pending
                d = head.direction if head is not None else None
                for rid, _tq in queue:
                    rb = self._robots[rid]
                    c = rb.pending
                    same = d is not None and c is not None and self._compatible(c.direction, d)
                    if c is not None and (rid == queue[0][0] or same):
                        self._grant(rb, t)
                        self._dirty.add(rid)
                        out.append(rb)
                continue
            # held: robots going the convoy's way join it, but once a robot of another way has asked,
            # only for `follow_window` more seconds (the convoy's bounded share); then it is that robot's turn
            first_other = None
            for rid, tq in queue:
                rb = self._robots[rid]
                c = rb.pending
                if c is None:
                    continue
                if not all(self._compatible(d, c.direction) for o, d in holders.items() if o != rid):
                    first_other = tq if first_other is None else first_other
                elif first_other is None or t - first_other < self.params.follow_window:
                    self._grant(rb, t)
                    self._dirty.add(rid)
                    out.append(rb)
        return out

    def _held(self, p: int) -> dict[str, tuple[int, int]]:
        """The robots in passage ``p`` or granted it, with their directions; a robot inside without a
        grant (pushed in, or driven there by a controller replan) counts as going every way, (0, 0)."""
        held = self._holders.setdefault(p, {})
        if p not in self._intruders.values():
            return held
        return {**held, **{o: (0, 0) for o, q in self._intruders.items() if q == p}}

    def _free_inside(self, rb: _Robot, c: Crossing) -> bool:
        """True when every other robot holding ``c``'s passage or inside it leaves by ``c``'s exit mouth (a
        robot starting inside may then take it at once; otherwise `planning.traffic.intrusions` reserves
        it or backs the robot out)."""
        return all(o == rb.id or (d[1] == c.mouth_out != 0) for o, d in self._held(c.passage).items())

    def _track_intruders(self, positions: dict[str, np.ndarray]) -> None:
        """Note robots whose centre is in a passage they do not hold (a safety net: nobody is granted a
        passage against them until they are out). Keeps, for the rest of the update, each robot's
        passage id in ``_labels`` (robot -> id, 0 outside passages) and its position in ``_points``
        (`TurnTable.points`)."""
        self._labels = {}
        self._points = (positions, {}, NO_POINTS)
        self._lab_arr = NO_LABELS                 # ``_labels`` as an array, in the rows of ``_points``
        if not self.pm.passages or not positions:
            return
        src = positions.ids if isinstance(positions, PositionTable) else None
        if src is not None and self._row_ids is not None and self._row_src == (src, self.version):
            ids = self._row_ids           # the same robots as last update, and the same positions' rows
        else:
            ids = [rid for rid in positions if rid in self._robots]
            self._row_src = ()
        if not ids:
            return
        pts = positions_array(positions, ids)
        if ids != self._row_ids:          # the same robots as last update: the same row table
            self._row_ids, self._row = ids, {r: k for k, r in enumerate(ids)}
        if src is not None and not self._row_src:
            self._row_src = (list(src), self.version)
        self._points = (positions, self._row, pts)
        lab_arr = self.pm.cell_label(pts)
        self._lab_arr = lab_arr
        labs = lab_arr.tolist()
        if self._lab_keys is not self._row_ids:    # a dict of these robots, its values set every update
            self._lab_keys, self._lab_dict = self._row_ids, dict.fromkeys(self._row_ids, 0)
            self._lab_list = None
        if labs != self._lab_list:                 # (robots seldom cross a passage's edge: mostly equal)
            self._lab_dict.update(zip(ids, labs, strict=True))
            self._lab_list = labs
        self._labels = self._lab_dict
        # the intruders as this pass left them, with the same labels, robots, routes, next crossings and
        # grants (``version``, ``epoch``, ``holders_epoch``): the pass would change nothing
        key = (self.version, self.epoch, self.holders_epoch)
        kept = self._intruders_kept
        if (kept and kept[0] == key and kept[1] is self._row and kept[2] is self._lab_list
                and kept[3] == self._intruders):
            return
        for rid in [r for r in self._intruders if not self._labels.get(r, 1)]:
            del self._intruders[rid]             # out of every passage
        robots, intruders = self._robots, self._intruders
        self._intruders_kept = (key, self._row, self._lab_list, None)
        for k in np.flatnonzero(lab_arr).tolist():
            rid, lab = ids[k], labs[k]
            rb = robots[rid]
            # granted the passage it is in (`_Robot.pending`, inlined: read only for granted robots)
            if rb.granted and rb.nxt < len(rb.crossings) and rb.crossings[rb.nxt].passage == lab:
                intruders.pop(rid, None)
            else:
                intruders[rid] = lab
        self._intruders_kept = self._intruders_kept[:3] + (dict(intruders),)

    def points(self, positions: dict[str, np.ndarray], ids: list[str]) -> np.ndarray:
        """The (x, y) [m] of robots ``ids`` (N, 2), from this update's array when ``positions`` is the
        update's (no second conversion of the dict)."""
        src, row, pts = self._points
        if src is positions:
            if ids == self._row_ids and len(pts) == len(ids):
                return pts.copy()         # every robot, in the rows' order
            try:
                return pts[[row[r] for r in ids]]
            except KeyError:              # a robot not in this update's rows
                pass
        return positions_array(positions, ids)

    def _left(self, robot: str) -> float:
        """Seconds until ``robot`` is clear of its current passage at its nominal speed."""
        o = self._robots[robot]
        oc = o.pending
        if oc is None:
            return 0.0
        if oc.mouth_out == 0:
            return CLOSED_S
        return max(oc.s_out + self.clear_distance - o.s, 0.0) / max(o.speed * self.params.speed_factor, 1e-3)

    def _free_at(self, rb: _Robot) -> np.ndarray:
        """For each mouth id, in how many seconds ``rb`` could enter its passage by it (0: now): after the
        robots inside that entered by another mouth are through, and after the robots queued on the other
        side before ``rb`` (first come, first served) have had their turn; `CLOSED_S` while one holds it
        without end (its goal is inside)."""
        fa = np.zeros(self.router.n_mouths if self.router else 1)
        v = max(rb.speed * self.params.speed_factor, 1e-3)
        # passages somebody holds, asked for or is in (each writes only its own mouths: any order)
        busy = {p for p, h in self._holders.items() if h}
        busy.update(p for p, q in self._requests.items() if q)
        inside = set(self._intruders.values())
        busy.update(inside)
        for p in busy:
            held = self._holders.get(p, {})
            req = self._requests.get(p, {})
            hold = [(d, self._left(o)) for o, d in held.items() if o != rb.id]
            if p in inside:
                hold += [((0, 0), self._length[p] / v) for o, q in self._intruders.items()
                         if q == p and o != rb.id]
            if not hold and not req:
                continue
            own = req.get(rb.id)
            queued = [(self._robots[o].pending, self._left(o)) for o, tq in req.items()
                      if o != rb.id and (own is None or (tq, o) < (own, rb.id))]
            ahead_of: dict[tuple[int, int], float] = {}   # direction -> the longest hold against it
            for m in self._mouths.get(p, ()):
                wait = max((left for d, left in hold if d[0] != m or 0 in d), default=0.0)
                for oc, left in queued:
                    if oc is not None and oc.mouth_in != m:
                        way = oc.direction
                        ahead = ahead_of.get(way)
                        if ahead is None:     # (`_compatible`, inlined)
                            ahead = ahead_of[way] = max(
                                (lh for d, lh in hold if not (d == way and 0 not in d)), default=0.0)
                        wait = max(wait, ahead + left)
                fa[m] = wait
        return fa

    def _release_estimate(self, rb: _Robot, c: Crossing, t: float) -> float:
        """When the robots ahead of ``rb`` in passage ``c.passage`` should be through [s]."""
        end = t
        for other, d in self._holders.get(c.passage, {}).items():
            o = self._robots[other]
            oc = o.pending
            if oc is None or self._compatible(d, c.direction):
                continue
            v = max(o.speed * self.params.speed_factor, 1e-3)
            end = max(end, t + max(oc.s_out + self.clear_distance - o.s, 0.0) / v)
        for other, tq in self._requests.get(c.passage, {}).items():
            if other == rb.id or rb.t_req is None or (tq, other) >= (rb.t_req, rb.id):
                continue
            o = self._robots[other]
            oc = o.pending
            if oc is not None:
                v = max(o.speed * self.params.speed_factor, 1e-3)
                end = max(end, t + (oc.s_out + self.clear_distance - o.s) / v)
        return end


def positions_array(positions: dict[str, np.ndarray], ids: list[str]) -> np.ndarray:
    """The (x, y) [m] of robots ``ids`` from ``positions`` (id -> (x, y[, ...])) as one (N, 2) array (no
    conversion when ``positions`` is a `planning.traffic._kernels.PositionTable` of exactly ``ids``)."""
    if isinstance(positions, PositionTable) and len(ids) == len(positions.ids) and ids == positions.ids:
        return positions.xy
    try:
        return np.asarray([positions[r] for r in ids], float)[:, :2]
    except ValueError:      # rows of different lengths
        return np.asarray([np.asarray(positions[r], float)[:2] for r in ids])
