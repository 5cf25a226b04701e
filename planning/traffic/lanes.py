"""Robots in the lane in front of a mouth in use step aside to a wait point beside it (issue 10).

The *lane* of a passage's mouth is the disc of ``2 r + 0.3`` m round its centre, where the robots
granted the passage go by; it is *in use* while one of them is about to leave by that mouth (it is
inside) or to enter by it (it is not yet). A robot standing there blocks them: parked at a goal in the
lane or arriving at one, the local layer pushes it into the passage ahead of them; stopped there, it
waits for them while they wait for it. The jam rule (`planning.traffic.jams`) neither moves nor re-plans
a robot that near a passage, so this rule does, run by `Coordinator.update` right after the intrusion
rule (`planning.traffic.intrusions`). A robot it sends aside is held and released by the intrusion rule's
table of robots backing out (`IntrusionRule.aside`): it holds at the wait point while a robot still has
to pass that mouth (at most ``BACKOUT_HOLD_S``), then its route is re-planned from where it is.

- **in front of a mouth**: a robot standing within ``2 r + 0.3`` m of a mouth by which a robot granted
  the passage is about to leave it (it is inside) or enter it (it is not yet), while it is within
  ``MOUTH_GOAL_M`` of its own goal and that goal lies in the lane too (within ``2 r + 0.3`` m plus its
  radius of the mouth: parked at a goal beside the mouth, or arriving there: the case where the local
  layer pushes it in, and one the jam rule leaves alone so near a passage), steps aside to a wait point
  beside that mouth (`IntrusionRule.aside`). A robot whose goal lies beyond the lane drives on out of
  it; one within ``ARRIVING_M`` of its goal is arriving and steps aside only once it has been there
  ``PARKED_S`` without a break; so does one that reaches its goal before any robot using the mouth
  reaches the mouth (first come, first served at the lane as at a passage), after the time it needs to
  drive there. It is sent only to a wait point whose straight way passes no holder of the passage
  (`_slot_clear_of`); while there is none it stays where it is going.
- **stuck in front of a mouth**: any other robot in such a lane (not holding, not queued, granted
  nothing; or held near a goal another robot has, `planning.traffic.goals`, pushed off its wait spot into
  the lane; or on its way to the wait point of a passage it has not asked for yet) that has moved less
  than ``LANE_MOVED_M`` for ``LANE_STUCK_S`` steps aside the same way,
  wherever its goal is: it stands where the passage's holders must go by and has stopped, so they wait
  for it while it waits for them to clear its way (the jam rule neither moves nor re-plans a robot that
  near a passage), a cycle of waits outside every passage. Robots driving through a lane are left alone,
  and a robot is sent only to a wait point whose way there passes no holder of the passage (a holder
  pressed against it, both still, blocks only the ways that close in on it: `_slot_clear_of`).

So the waits-for relation keeps pointing only at robots that hold a passage and are inside it, moving out
(the coordinator's no-deadlock argument; `planning.traffic.intrusions` for robots inside a passage).

Pure and single-threaded, like the coordinator.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planning.traffic._lane_kernels import MouthCandidates, holder_entries, stood_still_rows

if TYPE_CHECKING:
    from planning.traffic.coordinator import Coordinator, PathChange, _Robot
    from planning.traffic.intrusions import IntrusionRule

__all__ = ["ARRIVED_M", "ARRIVING_M", "LANE_MOVED_M", "LANE_STUCK_S", "MOUTH_GOAL_M", "PARKED_S",
           "LaneRule"]

#: Robots this near their goal [m] standing in front of a mouth step aside for robots leaving by it.
MOUTH_GOAL_M = 1.0
#: A robot this near its goal [m] is parked at it (`_clear_mouths`: it may step aside again).
ARRIVED_M = 0.3
#: ... once it has stood there this long [s]: a robot that has just come within `ARRIVED_M` is still
#: arriving (its controller says "reached" at 0.1 m). Cleared again the moment it came within 0.3 m, a
#: robot whose goal lies in a busy mouth's lane never arrived (measured: narrow map, 60 robots, seed 1,
#: r048 sent aside 8 times in 115 s, 120 s without a task).
PARKED_S = 2.0
#: A robot this near its goal [m] that has not stepped aside for it yet is arriving: like one that has, it
#: is cleared off a mouth's lane only once it has stood there `PARKED_S` (measured: narrow map, 60 robots,
#: seed 2, r020 cleared 0.43 m and r046 0.1-0.3 m short of their goals drove past them to wait points:
#: 34 and 35 s without a task).
ARRIVING_M = 0.5
#: A robot in the lane in front of a mouth in use that has moved less than `LANE_MOVED_M` [m] for this
#: long [s] steps aside, whatever its goal (measured: narrow map, 60 robots, 30 min, seed 1, r016 leaving
#: aisle 30 for a goal south of it stood 0.3 m in front of the east mouth of aisle 26 from 1446 to 1476
#: s while r006 and r049, granted aisle 26, stood 0.4-0.8 m behind it waiting to enter; r016 was boxed in
#: by them and by r002, whose goal r049 stood on: 34-41 s without a task for r002, r006 and r049).
#: Shorter than the jam rule's ``jam_time`` (6 s), longer than a robot's pause in a crossing stream.
LANE_STUCK_S = 3.0
#: ... moved less than this [m] since it was first seen stopped in the lane (`LANE_STUCK_S`).
LANE_MOVED_M = 0.3


class _OnTheWay:
    """The robots with a hold path `LaneRule._clear_stuck` still looks at: held near a goal another
    robot has (``at_goal``, `GoalRule._wait`), or on their way to the wait point of a passage they have
    not asked for yet (a hold path, no request, no grant, not in a jam pocket). Such a robot stopped in
    the lane of another passage's mouth blocks its holders like any (measured: narrow map, 60 robots, 30
    min, seed 2, main 68c1d12, r057 16 s in front of the east mouth of aisle 28, on its way to a wait point
    of aisle 21, with r007 and r027 granted aisle 28 behind it: 42 and 32 s without progress)."""

    __slots__ = ("at_goal", "co")

    def __init__(self, co: Coordinator, at_goal) -> None:
        self.co, self.at_goal = co, at_goal

    def __contains__(self, rid: object) -> bool:
        if rid in self.at_goal:
            return True
        rb = self.co._robots.get(rid)
        jams = self.co.jams
        return (rb is not None and rb.hold and rb.t_req is None and not rb.granted
                and (jams is None or jams.aside(rid) is None))


#: `_stood_still`: a move whose ``|dx| + |dy|`` (in floats) is below this [m] is surely shorter than
#: `LANE_MOVED_M` (``hypot`` is at most the sum, and this leaves the floats' rounding a wide margin).
_SURELY_STILL_M = LANE_MOVED_M * (1.0 - 1e-9)


def _stood_still(clocks: dict[str, tuple[np.ndarray, float]], rid: str, q: np.ndarray, t: float) -> bool:
    """Whether robot ``rid``, at ``q`` (2,) [m] at time ``t`` [s], has moved less than `LANE_MOVED_M` for
    `LANE_STUCK_S`: its clock in ``clocks`` (where, since when) starts when it is first seen and restarts
    when it has moved that far (then False). The distance is numpy's ``hypot`` of the differences, but for
    a move surely shorter (`_SURELY_STILL_M`: the usual case, a robot standing still)."""
    got = clocks.get(rid)
    if got is not None:
        a = got[0]
        dx, dy = q[0] - a[0], q[1] - a[1]
        if abs(dx) + abs(dy) < _SURELY_STILL_M or not float(np.hypot(dx, dy)) >= LANE_MOVED_M:
            return t - got[1] >= LANE_STUCK_S
    clocks[rid] = (q.copy(), t)
    return False


class _StillClocks:
    """`_stood_still`'s clocks of many robots at once, as arrays (the holders' clocks, `_holders_still`):
    each robot's slot keeps where its clock started [m] and since when [s]; `stood_still` runs the same
    test (`planning.traffic._lane_kernels.stood_still_rows`, the same float operations) for all the robots it
    is given and drops every other robot's clock. A robot keeps its slot once seen (one per robot id);
    `pop` and `clear` drop clocks, as the dict's did."""

    __slots__ = ("_at", "_on", "_since", "_slot")

    def __init__(self) -> None:
        self._slot: dict[str, int] = {}
        self._at = np.zeros((16, 2))
        self._since = np.zeros(16)
        self._on = np.zeros(16, np.bool_)     # the slot's clock runs

    def __contains__(self, rid: object) -> bool:
        k = self._slot.get(rid)
        return k is not None and bool(self._on[k])

    def pop(self, rid: str, default: None = None) -> None:
        """Drop robot ``rid``'s clock (if it runs); returns None (no caller reads the clock)."""
        k = self._slot.get(rid)
        if k is not None:
            self._on[k] = False

    def clear(self) -> None:
        """Drop every clock."""
        self._on[:] = False

    def slots(self, ids: list[str]) -> np.ndarray:
        """The slots (int64) of robots ``ids``, new ones made."""
        slot = self._slot
        rows = [slot.setdefault(o, len(slot)) for o in ids]
        if len(slot) > len(self._on):
            n = 2 * len(slot)
            self._at = np.concatenate([self._at, np.zeros((n - len(self._at), 2))])
            self._since = np.concatenate([self._since, np.zeros(n - len(self._since))])
            self._on = np.concatenate([self._on, np.zeros(n - len(self._on), np.bool_)])
        return np.array(rows, np.int64)

    def stood_still(self, pts: np.ndarray, prow: np.ndarray, slots: np.ndarray, t: float) -> list[int]:
        """The robots at rows ``prow`` (int64) of ``pts`` (N, 2) [m] at time ``t`` [s], with clocks
        ``slots`` (`slots`; distinct): the indices of those that have moved less than `LANE_MOVED_M` for
        `LANE_STUCK_S` (`_stood_still` for each); afterwards only their clocks run."""
        out = np.zeros(len(prow), np.bool_)
        stood_still_rows(pts, prow, slots, self._at, self._since, self._on, float(t), LANE_MOVED_M,
                         LANE_STUCK_S, out)
        return np.flatnonzero(out).tolist()


class LaneRule:
    """Robots in the lane in front of a mouth in use step aside (see the module docstring).

    Parameters
    ----------
    co : Coordinator
        The coordinator whose robots, holders and wait points the rule reads and changes.
    intrusions : IntrusionRule
        The intrusion rule of ``co``: its table of robots backing out holds the robots this rule sends
        aside (`IntrusionRule.aside`), and robots in it are left alone here.
    """

    def __init__(self, co: Coordinator, intrusions: IntrusionRule) -> None:
        self.co = co
        self.intrusions = intrusions
        self._backout = intrusions._backout   # robots sent aside: the intrusion rule's table, not a copy
        self.cleared = 0      # robots near their goal sent off the lane in front of a mouth
        self.unstuck = 0      # robots stopped in the lane in front of a mouth in use sent off it
        self._candidates = MouthCandidates()
        self._lane_candidates = MouthCandidates()   # any goal (`_clear_stuck`), its own cached rows
        self._lanes_kept: tuple = ()   # (holders epoch, rows, labels, the lanes in use) (`_clear_mouths`)
        self._still: dict[str, tuple[np.ndarray, float]] = {}   # robot in a lane -> (where, since when)
        self._held_still = _StillClocks()   # the holders of the lanes in use: the same clocks
        self._held_kept: tuple = ()    # (holders epoch, lanes, rows, the holders' ids, rows, slots)
        self._stepped: dict[str, tuple[float, float]] = {}   # robot -> the goal it stepped aside once for
        # robot arriving at a goal in a busy lane -> (since when [s], how long it may take [s])
        self._parked: dict[str, tuple[float, float]] = {}

    def forget(self, robot: str) -> None:
        """Drop robot ``robot``'s clocks (it left the fleet)."""
        self._stepped.pop(robot, None)
        self._parked.pop(robot, None)
        self._still.pop(robot, None)
        self._held_still.pop(robot, None)

    def step(self, t: float, positions: dict[str, np.ndarray]) -> list[PathChange]:
        """Send the robots in the lanes in use aside (`_clear_mouths`, `_clear_stuck`), at time ``t`` [s]
        given the robots' positions (id -> (x, y) [m]); returns the paths changed. Run after
        `IntrusionRule.step`, on the labels of `Coordinator._track_intruders`."""
        return self._clear_mouths(t, positions)

    def _clear_mouths(self, t: float, positions) -> list[PathChange]:
        """Robots standing in the lane in front of a mouth by which a robot granted the passage is about
        to leave or enter it, near their own goal (parked, or arriving: the jam rule leaves robots that
        near a passage alone), step aside to a wait point beside the mouth while robots use it."""
        co = self.co
        reach = 2 * co.radius + 0.3
        labels = co._labels   # this update's passage ids of the robots (`Coordinator._track_intruders`)
        # the lanes are kept while the holders (``holders_epoch``), the robots' rows and their labels are
        # the same objects (`TurnTable._track_intruders` keeps the labels' list while no label changes)
        src, row, _pts = co._points
        lab_list = co._lab_list
        kept = self._lanes_kept
        if (kept and kept[0] == co.holders_epoch and kept[1] is row and kept[2] is lab_list
                and lab_list is not None and src is positions and labels is co._lab_dict):
            lanes, centre, mouths = kept[3]
        else:
            lanes, centre, mouths = self._lanes(positions, labels)
            self._lanes_kept = ((co.holders_epoch, row, lab_list, (lanes, centre, mouths))
                                if lab_list is not None and src is positions and labels is co._lab_dict
                                else ())
        if not lanes:
            self._still.clear()
            self._held_still.clear()
            self._parked.clear()
            return []                     # no lane in use
        out = []
        arriving: set[str] = set()    # robots whose arrival clock (``_parked``) runs at this update
        # robots near a mouth and their goal, outside every passage, not holding, near a lane (compiled)
        # one compiled pass for this rule and `_clear_stuck`'s (any goal distance, each row's goal test)
        found = self._lane_candidates.lanes_found(co, positions, reach, MOUTH_GOAL_M, mouths)
        held_ok = _OnTheWay(co, co.goals._wait)   # `_clear_stuck`'s robots with a hold path
        if found is None:
            ids, P, hits = self._candidates.near_lanes(co, positions, reach, MOUTH_GOAL_M, self._backout,
                                                       mouths)
            stuck = None
        else:     # both rules' robots in one pass; `_clear_stuck`'s are kept while nobody is sent aside here
            (ids, P, hits), both, d_end = self._lane_candidates.pick_both(co, found, self._backout, held_ok)
            stuck = (both, d_end)
        for li, near in hits:   # every lane
            p, m = lanes[li]
            held = co._holders.get(p, {})
            for k in near:
                rb = co._robots[ids[k]]
                if ids[k] in held or rb.hold or ids[k] in self._backout:
                    continue
                goal = (float(rb.route[-1][0]), float(rb.route[-1][1])) if len(rb.route) else None
                if goal is not None and float(np.hypot(goal[0] - centre[li][0],
                                                       goal[1] - centre[li][1])) > reach + rb.radius:
                    # its goal is beyond the lane: it drives on out of it (measured: narrow map, 60
                    # robots, seed 2, r014 cleared 1.0 m short of a goal 1.18 m from the mouth drove over
                    # its goal to the wait point and went 33 s without a task)
                    continue
                d_goal = (float(np.hypot(P[k][0] - goal[0], P[k][1] - goal[1])) if goal is not None
                          else np.inf)
                stepped = goal is not None and self._stepped.get(ids[k]) == goal
                first = (not stepped and ARRIVING_M < d_goal < np.inf
                         and self._first_at(rb, d_goal, p, m, centre[li], positions))
                if stepped or d_goal <= ARRIVING_M or first:
                    # it stepped aside once for this goal already, it is arriving (`ARRIVING_M`), or it
                    # is at its goal before any robot using the mouth is at the mouth (`_first_at`): it
                    # may arrive (then, parked for `PARKED_S`, it steps aside). Sent aside on every
                    # approach, a robot whose goal is in a busy mouth's lane never arrives (measured: 5
                    # robots swapping through a corridor, r003's goal 0.3 m off the mouth, sent aside 7
                    # times in 47 s)
                    if stepped and d_goal > ARRIVED_M:
                        self._parked.pop(ids[k], None)
                        continue
                    arriving.add(ids[k])
                    # its clock: since it has been arriving without a break (a clock left from an
                    # earlier approach cleared a robot 0.33 m from its goal at once: `_parked` below);
                    # one first at the lane also gets the time to drive to its goal
                    t0, limit = self._parked.setdefault(ids[k], (t, PARKED_S + (
                        d_goal / max(rb.speed * co.params.speed_factor, 1e-3) if first else 0.0)))
                    if t - t0 < limit:
                        continue
                if not self._slot_clear_of(rb, p, m, P[k], positions):
                    # every free wait point's way passes a robot holding the passage: it stays on its way
                    # to its goal, looked at again at the next update, its clock kept. Sent across the
                    # holder's way, it turns into it, is pushed into the passage ahead of it and backed
                    # out by the far mouth (`_turn_out`), the passage's length and back (measured: narrow
                    # map, 60 robots, 30 min, seed 3, r037 0.55 m from its goal east of aisle 16 sent
                    # to a wait point whose way passed through r033, 66 s; seed 2, r025 and r014, 66 s)
                    if ids[k] in self._parked:
                        arriving.add(ids[k])
                    continue
                self._parked.pop(ids[k], None)
                ch = self.intrusions.aside(rb, p, m, P[k], t)
                if ch is not None:
                    self.cleared += 1
                    if goal is not None:
                        self._stepped[ids[k]] = goal
                    out.append(ch)
        for rid in [r for r in self._parked if r not in arriving]:
            del self._parked[rid]     # out of the lanes, pushed off its goal, or lanes free: it starts again
        return out + self._clear_stuck(t, positions, lanes, reach, found, held_ok, None if out else stuck)

    def _lanes(self, positions, labels: dict) -> tuple[list[tuple[int, int]], list[np.ndarray], list[int]]:
        """The lanes in use: (passage, mouth) pairs a holder is about to use (its exit once inside, else
        its entry), in the holders table's order without repeats, their mouths' centres [m] and mouths."""
        co = self.co
        lanes = []
        for p, o, d in holder_entries(co):   # (passage, robot, direction) of every holder, in table order
            if o not in positions:
                continue
            lo = labels.get(o)
            if lo is None:
                lo = int(co.pm.cell_label(np.asarray(positions[o], float)[None, :2])[0])
            if lo == p:
                if d[1] != 0:
                    lanes.append((p, d[1]))
            elif d[0] != 0:
                lanes.append((p, d[0]))
        lanes = list(dict.fromkeys(lanes))
        return lanes, [co.pm.mouth_centre(m) for _p, m in lanes], [m for _p, m in lanes]

    def _first_at(self, rb: _Robot, d_goal: float, p: int, m: int, c: np.ndarray, positions) -> bool:
        """True when ``rb``, ``d_goal`` [m] from its goal in the lane of mouth ``m`` (centre ``c`` [m]) of
        passage ``p``, is there before every robot about to use that mouth is within a robot's diameter of
        it: ``(d_goal + 2 r) / v < d / v'`` for each robot granted ``p`` that enters by ``m`` (not yet
        inside) or is inside and leaves by it (or is inside without a turn), ``d`` its straight distance
        to the mouth (a lower bound of its way), speeds at ``speed_factor`` of their maxima.

        The lane is a resource like a passage: of two robots that need it, the first there goes first,
        the order the executed dependency graph of Hoenig et al. (RA-L 2019) keeps. Sent aside while it is
        ahead, a robot turns back into the way of the robot it steps aside for (measured: narrow map, 60
        robots, 30 min, seed 1, r033 0.76 m from its goal 0.07 m off the west mouth of aisle 33, r057
        granted the aisle 1.45 m from that mouth: sent to a wait point, it was pushed into the aisle by
        r057, backed out by the far mouth ahead of it and came back through the aisle, 38 s)."""
        co = self.co
        f = co.params.speed_factor
        mine = (d_goal + 2 * co.radius) / max(rb.speed * f, 1e-3)
        for o, q in self.intrusions.mouth_users(p, m, positions, rb.id):
            ob = co._robots.get(o)
            v = max((ob.speed if ob is not None else rb.speed) * f, 1e-3)
            if float(np.hypot(q[0] - c[0], q[1] - c[1])) / v <= mine:
                return False
        return True

    def _clear_stuck(self, t: float, positions, lanes: list[tuple[int, int]], reach: float,
                     found: tuple | None = None, held_ok: _OnTheWay | None = None,
                     picked: tuple | None = None) -> list[PathChange]:
        """Robots stopped in the lane in front of a mouth in use (``lanes``: (passage, mouth) pairs, within
        ``reach`` [m] of the mouth's centre) for `LANE_STUCK_S`, farther than ``MOUTH_GOAL_M`` from their
        goal (nearer ones are the rule above's), not holding and not granted that passage, step aside to a
        wait point beside the mouth (`_aside`; released as a back-out is, `_mouth_busy`). A robot's clock
        starts when it is first seen in a lane and restarts when it has moved `LANE_MOVED_M`. Robots held
        near a goal by goal reservation (`GoalRule._hold`: a hold path) count too: pushed off its wait
        spot into the lane of the robot it waits for, such a robot blocks it, a cycle of waits no rule
        broke (measured: narrow map, 60 robots, 30 min, seed 1, with the wait-point rule above: r040
        held for r058 stood 0.5 m in front of the east mouth of aisle 30, r058 stopped 0.1 m inside:
        r030, r040, r058 73-80 s without progress)."""
        co = self.co
        if held_ok is None:
            # robots held near a goal another robot has (`GoalRule._hold`), and robots on their way to
            # another passage's wait point
            held_ok = _OnTheWay(co, co.goals._wait)
        d_end = None
        if picked is not None:    # `_clear_mouths`' (`MouthCandidates.pick_both`), nobody sent aside since
            (ids, P, hits), d_end = picked
        elif found is None:
            ids, P, hits = self._lane_candidates.near_lanes(co, positions, reach, np.inf, self._backout,
                                                            [m for _p, m in lanes], held_ok)
        else:      # `_clear_mouths`' pass (`MouthCandidates.lanes_found`), robots sent aside since left out
            ids, P, hits = self._lane_candidates.pick(co, found, self._backout, False, held_ok)
        out: list[PathChange] = []
        seen: set[str] = set()
        still = self._holders_still(t, positions, lanes) if hits else set()
        for li, near in hits:
            p, m = lanes[li]
            held = co._holders.get(p, {})
            for k in near:
                rid = ids[k]
                rb = co._robots[rid]
                if (rid in seen or rid in held or (rb.hold and rid not in held_ok) or rb.granted
                        or rid in self._backout or co.goals._busy(rid)):
                    continue              # (granted another passage: the turn table's)
                if d_end is not None:     # (the same distance, from `lanes_found`'s pass; NaN: no route)
                    if d_end[k] <= MOUTH_GOAL_M:
                        continue          # near its goal: `_clear_mouths`' own rule
                elif len(rb.route) and float(np.hypot(*(P[k] - rb.route[-1]))) <= MOUTH_GOAL_M:
                    continue              # near its goal: `_clear_mouths`' own rule
                seen.add(rid)
                q = np.asarray(P[k], float)
                if not _stood_still(self._still, rid, q, t) or not self._slot_clear_of(rb, p, m, q, positions,
                                                                                        still):
                    continue
                ch = self.intrusions.aside(rb, p, m, q, t)
                if ch is not None:
                    self.unstuck += 1
                    out.append(ch)
        for rid in [r for r in self._still if r not in seen]:
            del self._still[rid]          # out of every lane, or moved on: its clock starts again there
        return out

    def _holders_still(self, t: float, positions, lanes: list[tuple[int, int]]) -> set[str]:
        """The holders of the passages of ``lanes`` that have moved less than `LANE_MOVED_M` for
        `LANE_STUCK_S` (`_stood_still`, as `_clear_stuck`'s robots, all at once: `_StillClocks`; each
        one's clock kept in ``_held_still``, dropped when it holds none of them). The holders, their
        rows and clocks are kept while the holders (``holders_epoch``), the lanes' list and the
        positions' rows are the same objects."""
        co = self.co
        src, row, pts = co._points
        kept = self._held_kept
        if (kept and kept[0] == co.holders_epoch and kept[1] is lanes and kept[2] is row
                and src is positions):
            ids, prow, slots = kept[3]
        else:
            held: dict[str, None] = {}
            for p in dict.fromkeys(p for p, _m in lanes):
                h = co._holders.get(p)
                if h:
                    held.update(dict.fromkeys(h))
            ids = [o for o in held if o in positions]
            slots = self._held_still.slots(ids)
            if src is positions and len(row) == len(pts) and all(o in row for o in ids):
                prow = np.array([row[o] for o in ids], np.int64)
                self._held_kept = (co.holders_epoch, lanes, row, (ids, prow, slots))
            else:
                prow = np.arange(len(ids), dtype=np.int64)
                pts = np.array([np.asarray(positions[o], float)[:2] for o in ids], np.float64).reshape(-1, 2)
                self._held_kept = ()
        if not (pts.flags.c_contiguous and pts.dtype == np.float64):
            pts = np.ascontiguousarray(pts, np.float64)
        return {ids[k] for k in self._held_still.stood_still(pts, prow, slots, t)}

    def _slot_clear_of(self, rb: _Robot, p: int, m: int, pos: np.ndarray, positions,
                       stuck: set[str] | None = None) -> bool:
        """Register for ``rb`` (at ``pos`` [m]) the first free wait point of mouth ``m`` whose straight way
        from ``pos`` passes no robot holding passage ``p`` closer than ``2 r + 0.05`` m (a robot sent to a
        wait point behind the robot entering was pushed into the passage ahead of it and through it:
        narrow map, 60 robots, seed 1, the first version of `_clear_stuck`, r038 34 s; the same for
        `_clear_mouths`, seeds 2 and 3, r025 and r037 66 s); False when there is none (it is not sent).

        For a robot that has stood in the lane `LANE_STUCK_S` (`_clear_stuck`) a holder that has stood
        still as long (in ``stuck``: `_holders_still`) counts only where the way closes in on it (its
        nearest point on the way lies ahead of ``pos``), or where it overlaps the robot's disc (closer
        than ``2 r``): the way leading off from a holder pressed against the robot passes it at its
        present distance and moves away. Counted there, it blocked every way,
        and the robot and the holders behind it waited for each other (measured: narrow map, 60 robots,
        30 min, seed 2, main 68c1d12, r057 on its way to a wait point of aisle 21 stood 16 s in front of
        the east mouth of aisle 28 with r007, granted the aisle, 0.51-0.56 m from it: r007 and r027 42 and
        32 s without progress). Only in a standing knot: a robot arriving at its goal (`_clear_mouths`)
        keeps the strict test, so it is not sent off beside a holder that is driving past it, and so does a
        robot stuck against a holder that still moves (measured: narrow map, 60 robots, 30 min, seed 3,
        main 61568ec, r010 stood 3 s in front of the east mouth of aisle 27 with r032, granted the aisle,
        pushing past it 0.55 m away: sent to a wait point away from r032, it was pushed into the aisle
        ahead of r032 and went on through it, 34 s without progress)."""
        co = self.co
        slots = co.pm.wait_slots(m)
        taken = co._slots.setdefault(m, {})
        used = {k for r, k in taken.items() if r != rb.id}
        still = stuck or ()
        others = [(np.asarray(positions[o], float)[:2], o in still) for o in co._holders.get(p, {})
                  if o in positions]
        lim, touch = 2 * co.radius + 0.05, 2 * co.radius
        for k, q in enumerate(slots):
            if k in used:
                continue
            e = q - pos
            L2 = float(e @ e)
            ok = True
            for o, relaxed in others:
                f = 0.0 if L2 <= 1e-12 else min(max(float((o - pos) @ e) / L2, 0.0), 1.0)
                d = float(np.hypot(*(pos + f * e - o)))
                if d < lim and (not relaxed or f > 0.0 or d < touch):
                    ok = False
                    break
            if ok:
                for d in co._slots.values():
                    d.pop(rb.id, None)
                taken[rb.id] = k
                rb.slot = (m, k)
                return True
        return False
