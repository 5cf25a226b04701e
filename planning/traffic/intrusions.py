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

The lane rule (`planning.traffic.lanes`, run by `Coordinator.update` right after this one) sends robots
standing in the lane in front of a mouth in use to a wait point the same way (`IntrusionRule.aside`): they
are held and released by this rule's table of robots backing out, as a robot backing out is.

So the waits-for relation keeps pointing only at robots that hold a passage and are inside it, moving out
(the coordinator's no-deadlock argument, now also for robots the local layer put where they should not
be). Every route the rule plans is a full route to the goal, so its crossings are computed from the path
the controller actually gets.

Pure and single-threaded, like the coordinator.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planning.guidance import plan_waypoints

if TYPE_CHECKING:
    from planning.traffic.coordinator import Coordinator, PathChange, _Robot

__all__ = ["BACKOUT_HOLD_S", "IntrusionRule"]

#: Longest hold [s] at the wait point after backing out of a passage or stepping off a mouth's lane; the
#: hold ends sooner, as soon as no robot has to pass that mouth (`IntrusionRule._mouth_busy`). 20 s before:
#: with a queue behind it, a hold that long made 30 s without progress certain.
BACKOUT_HOLD_S = 10.0


@dataclass
class _Backout:
    passage: int
    mouth: int
    target: np.ndarray
    t0: float
    t_req: float | None   # when it had asked for its turn before (kept: it does not lose its place)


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

    def backing_out(self, robot: str) -> bool:
        """True while ``robot`` is being backed out of a passage (or holds beside it afterwards)."""
        return robot in self._backout

    def forget(self, robot: str) -> None:
        self._backout.pop(robot, None)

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
        return changes

    # ------------------------------------------------------------------ internals
    def _mouth_busy(self, b: _Backout, rid: str, positions) -> bool:
        """True while a robot still has to pass the mouth ``rid`` backed out by: one inside the passage
        that leaves by it (or an intruder there, going any way), or one granted the passage that enters by
        it, not yet in (the lanes `LaneRule._clear_mouths` clears: a robot released while one is in use
        would be sent aside again at the next update). The hold ends as soon as that is over, not after a
        fixed time (measured: narrow map, 60 robots, seed 2, r033, near its goal in front of two mouths,
        held the full 20 s twice, 1347-1387 s: 39 s without progress)."""
        return any(True for _o, _q in self.mouth_users(b.passage, b.mouth, positions, rid))

    def mouth_users(self, p: int, m: int, positions, exclude: str) -> Iterator[tuple[str, np.ndarray]]:
        """The robots about to use mouth ``m`` of passage ``p`` next, ``exclude`` left out, each with its
        position (2,) [m], in the order of `Coordinator._held`: inside ``p`` and leaving by ``m`` (or inside
        without a turn, going any way), or granted ``p`` and entering by ``m``, not yet in. Inside or not
        by this update's labels (`Coordinator._track_intruders`). The robots a back-out waits for
        (`_mouth_busy`) and a robot first at a lane must be ahead of (`LaneRule._first_at`)."""
        co = self.co
        labels = co._labels
        for o, d in co._held(p).items():
            if o == exclude or o not in positions:
                continue
            q = np.asarray(positions[o], float)[:2]
            lab = labels.get(o)
            if lab is None:
                lab = int(co.pm.cell_label(q[None])[0])
            if (d[1] == m or d == (0, 0)) if lab == p else d[0] == m:
                yield o, q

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
        return self.aside(rb, p, m, pos, t)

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

    def aside(self, rb: _Robot, p: int, m: int, pos: np.ndarray, t: float) -> PathChange | None:
        """Send ``rb`` (at ``pos`` [m]) to a wait point beside mouth ``m`` of passage ``p``; it holds there
        while robots leave ``p`` by ``m`` (released by `step`). Both rules send robots aside here: an
        intruder backing out (`_back_out`) and a robot in the lane in front of a mouth in use
        (`planning.traffic.lanes.LaneRule`)."""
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
