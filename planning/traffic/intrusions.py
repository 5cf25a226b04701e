"""Robots inside a passage they hold no turn for: reserve it for them, or back them out (issue 10).

`planning.traffic.coordinator` hands the controller paths that stop before every passage not granted,
but the robot is driven by a potential field, not by a rail: the local layer can push a robot standing
beside a mouth into the passage (a convoy leaving it, a crowd at the mouth), and a robot pushed off its
route can be drawn by its attractive force down a passage parallel to the one it was granted (measured:
narrow-aisle map, 60 robots, seed 1, r023 granted aisle 29 was pushed 1.7 m aside at the mouth and
followed aisle 25 west, head-on into r057 granted aisle 25: a permanent deadlock from t = 212 s). Robots
that start inside a passage (one-shot instances) are in the same position. Counting such a robot as a
holder going every way (`Coordinator._held`) keeps new grants away, but not robots already granted.

The rule, run by `Coordinator.update` before the turns are advanced, for every robot whose centre is in
a passage p it holds no grant for (an **intruder**):

- **p is free** (no robot granted p is inside it, and no robot backing out of p from inside would
  have to pass the intruder to leave by its mouth): p is reserved for the intruder at once. Robots
  granted p that have not yet entered lose the grant and queue again at the head of p's queue (their
  original grant time is their request time), so they are held at their mouths; the intruder's route is
  re-planned from where it is (it starts inside p, so p is its first crossing, entered by "mouth 0", a
  direction compatible with no other: it is alone in p) and granted.
- **p is occupied** by a robot granted it: the intruder **backs out** by the mouth it is nearer to than
  every such robot (it is ahead of them that way: the lane is free; robots granted p still outside that
  would enter by that mouth behind it queue again, so they do not push it back in), to a wait point
  beside that mouth (`PassageMap.wait_slots`: off the axis, so the robots leaving p get past). It holds
  there while a robot still has to pass that mouth (one inside p leaving by it, one granted p that will
  enter by it; at most ``BACKOUT_HOLD_S``), then its route is re-planned from where it is, it takes
  another way if the reservation table says that is quicker than queueing there (dynamic rerouting),
  and it asks for its turns like every robot (keeping the place in the queue it had, if it had asked
  before). While it backs out, a controller re-plan that leads through another passage is refused, and
  a robot found inside with a holder between it and that mouth (pushed in by robots entering there)
  backs out by the other mouth instead, ahead of them.

- **in front of a mouth**: a robot standing within ``2 r + 0.3`` m of a mouth by which a robot granted
  the passage is about to leave it (it is inside) or enter it (it is not yet), while it is within
  ``MOUTH_GOAL_M`` of its own goal and that goal lies in the lane too (within ``2 r + 0.3`` m plus its
  radius of the mouth: parked at a goal beside the mouth, or arriving there: the case where the local
  layer pushes it in, and one the jam rule leaves alone so near a passage), steps aside to a wait point
  beside that mouth the same way. A robot whose goal lies beyond the lane drives on out of it; one within
  ``ARRIVING_M`` of its goal is arriving and steps aside only once it has been there ``PARKED_S`` without
  a break; so does one that reaches its goal before any robot using the mouth reaches the mouth (first
  come, first served at the lane as at a passage), after the time it needs to drive there. It is sent
  only to a wait point whose straight way passes no holder of the passage (`_slot_clear_of`); while there
  is none it stays where it is going.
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
(the coordinator's no-deadlock argument, now also for robots the local layer put where they should not
be). Every route the rule plans is a full route to the goal, so its crossings are computed from the path
the controller actually gets.

Pure and single-threaded, like the coordinator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planning.guidance import plan_waypoints
from planning.traffic._kernels import MouthCandidates, holder_entries, stood_still_rows

if TYPE_CHECKING:
    from planning.traffic.coordinator import Coordinator, PathChange, _Robot

__all__ = ["BACKOUT_HOLD_S", "LANE_MOVED_M", "LANE_STUCK_S", "IntrusionRule"]

#: Longest hold [s] at the wait point after backing out of a passage or stepping off a mouth's lane; the
#: hold ends sooner, as soon as no robot has to pass that mouth (`IntrusionRule._mouth_busy`). 20 s before:
#: with a queue behind it, a hold that long made 30 s without progress certain.
BACKOUT_HOLD_S = 10.0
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


@dataclass
class _Backout:
    passage: int
    mouth: int
    target: np.ndarray
    t0: float
    t_req: float | None   # when it had asked for its turn before (kept: it does not lose its place)


class _OnTheWay:
    """The robots with a hold path `IntrusionRule._clear_stuck` still looks at: held near a goal another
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


def _stood_still(clocks: dict[str, tuple[np.ndarray, float]], rid: str, q: np.ndarray, t: float) -> bool:
    """Whether robot ``rid``, at ``q`` (2,) [m] at time ``t`` [s], has moved less than `LANE_MOVED_M` for
    `LANE_STUCK_S`: its clock in ``clocks`` (where, since when) starts when it is first seen and restarts
    when it has moved that far (then False)."""
    got = clocks.get(rid)
    if got is None or float(np.hypot(*(q - got[0]))) >= LANE_MOVED_M:
        clocks[rid] = (q.copy(), t)
        return False
    return t - got[1] >= LANE_STUCK_S


class _StillClocks:
    """`_stood_still`'s clocks of many robots at once, as arrays (the holders' clocks, `_holders_still`):
    each robot's slot keeps where its clock started [m] and since when [s]; `stood_still` runs the same
    test (`planning.traffic._kernels.stood_still_rows`, the same float operations) for all the robots it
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


class IntrusionRule:
    """Reserve-or-back-out for robots inside a passage without a turn (see the module docstring).

    Parameters
    ----------
    co : Coordinator
        The coordinator whose robots, holders and requests the rule reads and changes.
    """

    def __init__(self, co: Coordinator) -> None:
        self.co = co
        self._backout: dict[str, _Backout] = {}
        self.reserved = 0     # passages reserved for a robot found inside without a turn
        self.backouts = 0     # robots sent back out of a passage occupied by its holders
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

    def backing_out(self, robot: str) -> bool:
        """True while ``robot`` is being backed out of a passage (or holds beside it afterwards)."""
        return robot in self._backout

    def forget(self, robot: str) -> None:
        self._backout.pop(robot, None)
        self._stepped.pop(robot, None)
        self._parked.pop(robot, None)
        self._still.pop(robot, None)
        self._held_still.pop(robot, None)

    def judge_replan(self, robot: str, path: np.ndarray) -> PathChange | None:
        """A controller re-plan (``path`` (K, 2) [m]) of a robot backing out: None (keep it: the controller's
        own way to the same wait point) unless it crosses a passage other than the way out of the one it
        is backing out of (measured: narrow map, 60 robots, seed 2, r047 backing out of an aisle mouth got
        a stuck re-plan that led through the whole 12 m aisle and back, 79 s without progress); then its
        back-out path again, planned from where it is."""
        from planning.traffic.coordinator import PathChange

        b = self._backout.get(robot)
        wp = np.asarray(path, float).reshape(-1, 2)
        if b is None or len(wp) == 0:
            return None
        cr = self.co.pm.crossings(wp)[0]
        if all(c.passage == b.passage and c.mouth_in == 0 and c.mouth_out == b.mouth for c in cr):
            return None
        rb = self.co._robots[robot]
        again = plan_waypoints(self.co.grid, wp[0], b.target, robot_radius=rb.radius)
        rb.path = np.asarray(again.waypoints, float) if again.ok else np.vstack([wp[0], b.target])
        return PathChange(robot, rb.path, True)

    def backout_path(self, robot: str) -> np.ndarray | None:
        """The path of a robot backing out, or None."""
        b = self._backout.get(robot)
        return None if b is None else self.co._robots[robot].path

    # ------------------------------------------------------------------ the step
    def step(self, t: float, positions: dict[str, np.ndarray]) -> list[PathChange]:
        """Handle the intruders found by `Coordinator._track_intruders`; returns the paths changed."""
        co = self.co
        changes: list[PathChange] = []
        for rid in [r for r in self._backout if r not in co._robots]:
            self._backout.pop(rid, None)
        # robots backing out: release them once out and the lane is clear
        for rid, b in list(self._backout.items()):
            if rid not in positions:
                continue
            pos = np.asarray(positions[rid], float)[:2]
            lab = co._labels.get(rid)     # this update's passage ids (`Coordinator._track_intruders`)
            inside = (lab if lab is not None else int(co.pm.cell_label(pos[None])[0])) == b.passage
            if inside:
                ch = self._turn_out(rid, b, pos, t, positions)
                if ch is not None:
                    changes.append(ch)
                continue
            if self._mouth_busy(b, rid, positions) and t - b.t0 < BACKOUT_HOLD_S:
                continue
            self._backout.pop(rid, None)
            rb = co._robots[rid]
            ch = self._replan(rb, pos, t)
            c = rb.pending
            if b.t_req is not None and rb.t_req is not None and c is not None and b.t_req < rb.t_req:
                rb.t_req = b.t_req
                co._requests.setdefault(c.passage, {})[rid] = b.t_req
            # the way it was backed out of may still be busy: take another when the reservation table
            # says it is quicker, rather than queue at that mouth (`Repairs._quicker`)
            ch = co._quicker(rb, pos, t) or ch
            if ch is not None:
                changes.append(ch)
        # new intruders (sorted: two found in one free passage, the first gets it, the other backs out)
        for rid in sorted(co._intruders):
            if rid in self._backout or rid not in positions:
                continue
            p = co._intruders[rid]
            rb = co._robots[rid]
            pos = np.asarray(positions[rid], float)[:2]
            inside = self._inside_holders(p, positions, exclude=rid)
            leaving = self._leaving(p, rid)
            ch = self._reserve(rb, p, pos, t, positions, inside, leaving)
            if ch is not None:
                changes.append(ch)
                continue
            ch = self._back_out(rb, p, pos, t, positions, inside + list(leaving))
            if ch is not None:
                changes.append(ch)
        return changes + self._clear_mouths(t, positions)

    # ------------------------------------------------------------------ internals
    def _mouth_busy(self, b: _Backout, rid: str, positions) -> bool:
        """True while a robot still has to pass the mouth ``rid`` backed out by: one inside the passage
        that leaves by it (or an intruder there, going any way), or one granted the passage that enters by
        it, not yet in (the lanes `_clear_mouths` clears: a robot released while one is in use would be
        sent aside again at the next update). The hold ends as soon as that is over, not after a fixed
        time (measured: narrow map, 60 robots, seed 2, r033, near its goal in front of two mouths, held the
        full 20 s twice, 1347-1387 s: 39 s without progress)."""
        co = self.co
        p, m = b.passage, b.mouth
        for o, d in co._held(p).items():
            if o == rid or o not in positions:
                continue
            q = np.asarray(positions[o], float)[:2]
            lab = co._labels.get(o)
            if lab is None:
                lab = int(co.pm.cell_label(q[None])[0])
            if lab == p:
                if d[1] == m or d == (0, 0):
                    return True
            elif d[0] == m:
                return True
        return False

    def _turn_out(self, rid: str, b: _Backout, pos: np.ndarray, t: float, positions) -> PathChange | None:
        """A robot backing out (or stepping off a mouth) that is inside the passage with a robot granted it
        between it and the mouth it was sent to cannot get out that way: it is driven ahead of them the
        other way instead. Backs it out by the mouth it is nearer to than every robot inside, when that is
        another mouth; None otherwise (measured: narrow map, 60 robots, seed 2, r041 stepped aside beside
        the mouth of aisle 36, was pushed in by robots entering there and, sent back to that mouth, was
        pushed 12 m through the aisle at 0.1 m/s ahead of them: 154 s without progress)."""
        co = self.co
        inside = self._inside_holders(b.passage, positions, exclude=rid)
        if not inside:
            return None
        centre = co.pm.mouth_centre
        d_of = {o: np.asarray(positions[o], float)[:2] for o in inside}
        me = float(np.hypot(*(pos - centre(b.mouth))))
        if all(float(np.hypot(*(q - centre(b.mouth)))) > me for q in d_of.values()):
            return None                           # its way out is clear
        other = [m for m in co._mouths.get(b.passage, []) if m != b.mouth
                 and all(float(np.hypot(*(pos - centre(m)))) < float(np.hypot(*(q - centre(m))))
                         for q in d_of.values())]
        if not other:
            return None
        rb = co._robots[rid]
        ch = self._back_out(rb, b.passage, pos, t, positions, inside)
        nb = self._backout.get(rid)
        if nb is not None:
            nb.t_req = b.t_req                    # its place in the queue, if it had one
        return ch

    def _inside_holders(self, p: int, positions, exclude: str) -> list[str]:
        """Robots granted passage ``p`` whose centre is inside it."""
        co = self.co
        out = []
        for o in co._holders.get(p, {}):
            if (o != exclude and o in positions
                    and int(co.pm.cell_label(np.asarray(positions[o], float)[None, :2])[0]) == p):
                out.append(o)
        return out

    def _leaving(self, p: int, exclude: str) -> dict[str, int]:
        """Robots backing out of passage ``p`` (or stepping off one of its mouths) whose centre is inside it
        at this update (`Coordinator._track_intruders`' labels), with the mouth each goes out by."""
        labels = self.co._labels
        return {o: b.mouth for o, b in self._backout.items()
                if o != exclude and b.passage == p and labels.get(o) == p}

    def _reserve(self, rb: _Robot, p: int, pos: np.ndarray, t: float, positions,
                 inside: list[str], leaving: dict[str, int] | None = None) -> PathChange | None:
        """Grant ``p`` to the intruder on a route planned from where it is, when no robot granted ``p`` is
        inside, or every one inside leaves by the mouth the new route leaves by (it follows them out), and
        no robot backing out of ``p`` from inside it (``leaving``: robot -> its mouth, `_leaving`) leaves by
        another mouth the intruder is nearer to than it (it would have to pass the intruder); robots granted
        ``p`` outside it that would leave by another mouth queue again. None: back out.

        A robot backing out holds no grant, so the holders alone do not show it; reserved against it, the
        intruder drove head-on into it (measured: narrow map, 60 robots, 30 min, seed 1, r015 pushed into
        the west mouth of aisle 16 at 860 s backed out by that mouth; r013, pushed in 0.5 m behind it 2 s
        later, got the aisle eastward: nose to nose for 10 s, then r015 was turned out by the far mouth
        ahead of r013, 12 m through the aisle and round: 60 s without progress)."""
        co = self.co
        route = co._route_from(rb, pos)
        if route is None:
            return None
        cr, _ = co.pm.crossings(route)
        if not cr or cr[0].passage != p or cr[0].mouth_in != 0:
            return None          # the plan does not start inside p: back out instead
        out = cr[0].mouth_out
        held = co._holders.get(p, {})
        if any(held[o][1] != out or out == 0 for o in inside):
            return None          # head-on with a robot inside that holds p: back out
        if leaving:
            centre = co.pm.mouth_centre
            for o, m in leaving.items():    # backing out by another mouth, the intruder on its way there
                c = centre(m)
                if m != out and float(np.hypot(*(pos - c))) < float(np.hypot(*(positions[o][:2] - c))):
                    return None  # head-on with a robot backing out of p: back out ahead of it
        # robots granted p but not yet inside (and going elsewhere): back to the head of the queue
        self._requeue(p, [o for o in held if o != rb.id and o not in inside and held[o][1] != out], positions)
        co._drop(rb)
        co._set_route(rb, route)
        co._grant(rb, t)          # its first crossing, p, entered by mouth 0: alone in it
        self.reserved += 1
        return co._change(rb, pos, force=True)

    def _back_out(self, rb: _Robot, p: int, pos: np.ndarray, t: float, positions,
                  inside: list[str]) -> PathChange | None:
        """Send the intruder out of ``p`` by the mouth it is nearer to than every robot in ``inside``."""
        co = self.co
        mouths = co._mouths.get(p, [])
        if not mouths:
            return None
        centre = self.co.pm.mouth_centre
        d_me = {m: float(np.hypot(*(pos - centre(m)))) for m in mouths}
        ok = [m for m in mouths
              if all(d_me[m] < float(np.hypot(*(np.asarray(positions[o], float)[:2] - centre(m))))
                     for o in inside)]
        m = min(ok or mouths, key=lambda k: d_me[k])
        # robots granted p that would enter by that mouth behind it would push it back in: they queue again
        held = co._holders.get(p, {})
        self._requeue(p, [o for o in held if o not in inside and held[o][0] == m], positions)
        return self._aside(rb, p, m, pos, t)

    def _requeue(self, p: int, robots: list[str], positions) -> None:
        """Take passage ``p``'s grant from ``robots`` (not inside it): they queue again at the head (their
        grant time is their request time) and get their hold paths at the coordinator's next look."""
        co = self.co
        for o in robots:
            ob = co._robots[o]
            co._release(ob)
            ob.t_req = ob.t_grant
            co._requests.setdefault(p, {})[o] = ob.t_grant
            if o in positions:
                co._dirty.add(o)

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
        if found is None:
            ids, P, hits = self._candidates.near_lanes(co, positions, reach, MOUTH_GOAL_M, self._backout,
                                                       mouths)
        else:
            ids, P, hits = self._lane_candidates.pick(co, found, self._backout, True)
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
                ch = self._aside(rb, p, m, P[k], t)
                if ch is not None:
                    self.cleared += 1
                    if goal is not None:
                        self._stepped[ids[k]] = goal
                    out.append(ch)
        for rid in [r for r in self._parked if r not in arriving]:
            del self._parked[rid]     # out of the lanes, pushed off its goal, or lanes free: it starts again
        return out + self._clear_stuck(t, positions, lanes, reach, found)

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
        labels = co._labels
        for o, d in co._held(p).items():
            if o == rb.id or o not in positions:
                continue
            q = np.asarray(positions[o], float)[:2]
            lo = labels.get(o)
            if lo is None:
                lo = int(co.pm.cell_label(q[None])[0])
            if not ((lo == p and (d[1] == m or d == (0, 0))) or (lo != p and d[0] == m)):
                continue                  # it does not use that mouth next
            ob = co._robots.get(o)
            v = max((ob.speed if ob is not None else rb.speed) * f, 1e-3)
            if float(np.hypot(q[0] - c[0], q[1] - c[1])) / v <= mine:
                return False
        return True

    def _clear_stuck(self, t: float, positions, lanes: list[tuple[int, int]],
                     reach: float, found: tuple | None = None) -> list[PathChange]:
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
        at_goal = co.goals._wait      # robots held near a goal another robot has (`GoalRule._hold`)
        held_ok = _OnTheWay(co, at_goal)   # and robots on their way to another passage's wait point
        if found is None:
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
                if len(rb.route) and float(np.hypot(*(P[k] - rb.route[-1]))) <= MOUTH_GOAL_M:
                    continue              # near its goal: `_clear_mouths`' own rule
                seen.add(rid)
                q = np.asarray(P[k], float)
                if not _stood_still(self._still, rid, q, t) or not self._slot_clear_of(rb, p, m, q, positions,
                                                                                        still):
                    continue
                ch = self._aside(rb, p, m, q, t)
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

    def _aside(self, rb: _Robot, p: int, m: int, pos: np.ndarray, t: float) -> PathChange | None:
        """Send ``rb`` to a wait point beside mouth ``m`` of passage ``p``; it holds there while robots
        leave ``p`` by ``m``."""
        from planning.traffic.coordinator import PathChange

        co = self.co
        target = self._slot(rb, m)
        wp = plan_waypoints(co.grid, pos, target, robot_radius=rb.radius)
        c = self.co.pm.mouth_centre(m)
        path = np.asarray(wp.waypoints, float) if wp.ok else np.vstack([pos, c, target])
        t_req = rb.t_req if rb.t_req is not None else (rb.t_grant if rb.granted else None)
        co._drop(rb, keep_slot=True)
        if int(co.pm.cell_label(pos[None])[0]) == p:
            co._intruders[rb.id] = p      # still inside: nobody is granted p against it (`_held`)
        rb.granted, rb.t_req = False, None
        rb.path, rb.hold = path, True
        self._backout[rb.id] = _Backout(p, m, target, t, t_req)
        self.backouts += 1 if int(co.pm.cell_label(pos[None])[0]) == p else 0
        return PathChange(rb.id, path, True)

    def _slot(self, rb: _Robot, m: int) -> np.ndarray:
        """A free wait point beside mouth ``m`` (registered in the coordinator's slot table), else a point
        just outside the mouth."""
        co = self.co
        slots = co.pm.wait_slots(m)
        taken = co._slots.setdefault(m, {})
        if rb.slot is not None and rb.slot[0] == m and rb.slot[1] < len(slots):
            return slots[rb.slot[1]]
        for d in co._slots.values():
            d.pop(rb.id, None)
        used = set(taken.values())
        for k, q in enumerate(slots):
            if k not in used:
                taken[rb.id] = k
                rb.slot = (m, k)
                return q
        rb.slot = None
        c = self.co.pm.mouth_centre(m)
        p = co.pm.mouth_passage[m]
        pj, pi = np.nonzero(co.pm.label == p)
        inner = co.grid.cells_to_world(np.column_stack([pi, pj])).mean(axis=0)
        u = c - inner
        u = u / max(float(np.hypot(*u)), 1e-9)
        return c + u * (2 * rb.radius + 0.3)

    def _replan(self, rb: _Robot, pos: np.ndarray, t: float) -> PathChange | None:
        return self.co._repair(rb, pos, t)
