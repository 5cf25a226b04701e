"""Fleet traffic coordination: robots take turns in passages too narrow for two (issue 10).

The coordinator sits between the global planner and the local controller. It keeps each robot's full
route to its goal and hands the controller either that route or, while the robot must wait for its turn
at a passage, a *hold path*: the route up to just before the passage's mouth, then a leg to a wait
point beside the mouth, off the passage's axis (`planning.traffic.passages.PassageMap.wait_slots`). The
controller brings the robot there and holds it; the control law is unchanged. When the robot's turn
comes it gets its route again.

Method. Each passage is a resource reserved by robots over a time interval (the reservation table of
prioritized planning on a graph of passages, the resource view of safe-interval planning: Phillips and
Likhachev, "SIPP: Safe interval path planning for dynamic environments", ICRA 2011), executed the way an
action-dependency graph executes a multi-robot plan (Hoenig et al., "Persistent and robust execution of
MAPF schedules in warehouses", RA-L 2019): a robot enters only after every earlier conflicting
reservation of that passage has been released, whatever the clock says, so delays never turn into
collisions or deadlocks. Details:

- a route's crossings come from `PassageMap.crossings`; robots on an open floor have none and are left
  alone (the layer costs nothing there);
- a robot *requests* its next passage when it is within ``grant_distance`` of the mouth; requests are
  served first come, first served by request time (so priority rotates with waiting time: a robot that
  has waited longest goes next, and no robot starves);
- a request is granted when every robot holding the passage goes the same way (same entry and exit
  mouths: a convoy) and no earlier request conflicts; a granted robot holds the passage until its
  centre is ``clear_distance`` past the exit mouth, or it is at the end of its route outside the
  passage (a goal just past the mouth: it must not hold the passage while parked there);
- robots never wait inside a passage for another one: the wide areas between passages hold the wait
  points, so the waits-for relation only points at robots inside passages, which are moving out: no
  cycle, no deadlock (a robot whose goal lies inside a passage holds it until it gets a new goal);
- bounded share of a turn: while robots of one way hold a passage, robots going the same way join the
  convoy only while no robot of another way has asked, or for ``follow_window`` seconds after the first
  one did (default 0); the other side's turn comes once those are through, so no robot starves
  (tests/planning/test_traffic_routing.py bounds the wait against an endless stream);
- dynamic rerouting (`planning.traffic.routing`): a robot not yet granted whose route waits at a passage
  ahead looks, at its new goal and then every ``reroute_period``, for the fastest route with the waits
  the reservation table predicts (time-dependent costs), and takes it when it saves ``reroute_gain``;
- repair: a granted robot that falls behind its timed plan by ``late_slack`` before entering, while
  another robot waits, loses its grant and requests again (behind the waiting one), unless it is already
  at the entry; a robot pushed more than ``off_route`` off its route is given a new route (planned from
  where it is); a controller replan or a new goal replaces the route and its reservations, but a
  controller replan of a hold path that goes through a passage the robot does not hold is refused;
- safety net: a robot whose centre is inside a passage it holds no grant for (pushed in by the local
  layer, or driven there by its controller) counts as a holder going every way until it is out, so
  nobody is granted that passage against it; `planning.traffic.intrusions` then reserves the passage
  for it (robots granted it outside are held at their mouths) or, when a robot holding it is inside,
  backs it out beside the mouth, and clears the lane in front of a mouth in use of robots parked there.

`Coordinator.timed_plan` gives each robot's plan with times (``(x, y, t)``, the caller's clock) for
viewers (``TimedPlan`` on ``lodestar/plan/{robot}``). Pure and single-threaded: the simulator drives it
in simulated time, the node from one worker thread (`service.coordination`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.grid import OccupancyGrid
from planning.guidance import plan_with_clearance, segment_clear
from planning.traffic.passages import Crossing, PassageMap, passage_map, point_at
from planning.traffic.routing import CLOSED_S, Router, route_time

__all__ = ["Coordinator", "PathChange", "TrafficParams"]


@dataclass(frozen=True)
class TrafficParams:
    """Parameters of the coordinator (distances [m], times [s]).

    Attributes
    ----------
    margin : float
        Width beyond two robot diameters that two robots need to pass (0.1 m).
    grant_distance : float
        Route distance before a passage's entry at which a robot requests it (3 m: at 0.5 m/s, 6 s
        ahead, enough to be told to hold before the controller brakes for the wait point).
    back_off : float or None
        Where a waiting robot leaves its route: this far before the entry (default r + 0.3 m).
    clear_distance : float or None
        How far past the exit mouth a robot's centre must be before the passage is free (default 2 r +
        0.1 m: its disc is out and the next robot does not meet it at the mouth).
    late_slack : float
        A granted robot later than this past its expected entry (counting the robots granted before it
        that still have to enter), more than 1 m before the entry or, nearer, without 0.5 m of progress
        for as long, loses the grant if another waits (10 s).
    off_route : float
        A robot farther than this from its route gets a new route (1.5 m).
    speed_factor : float
        Nominal speed of the timed plans, as a fraction of each robot's ``max_speed`` (0.8).
    path_clearance : float
        Added to the radius when the coordinator plans a repair route (the controller's, 0.1 m).
    reroute : bool
        Congestion-aware routing (`planning.traffic.routing`): a robot whose route waits at a passage
        takes another way when that is expected to be quicker (default on).
    reroute_gain : float
        A new route must be expected to save at least this much time [s] (3 s: no flapping).
    reroute_period : float
        How often [s] a robot with a wait ahead looks for a better way again (2 s: queues change).
    follow_window : float
        Bounded share of a turn: robots going the way of a passage's current convoy may still join it for
        this long [s] after the first robot of the other side asked (default 0: they queue behind it;
        3 s made the 4 + 4 corridor swap 65 % slower), then the other side's turn comes.
    """

    margin: float = 0.1
    grant_distance: float = 3.0
    back_off: float | None = None
    clear_distance: float | None = None
    late_slack: float = 10.0
    off_route: float = 1.5
    speed_factor: float = 0.8
    path_clearance: float = 0.1
    reroute: bool = True
    reroute_gain: float = 3.0
    reroute_period: float = 2.0
    follow_window: float = 0.0


@dataclass(frozen=True)
class PathChange:
    """A new controller path for one robot (K, 2) [m]; ``hold`` when it ends at a wait point."""

    robot: str
    path: np.ndarray
    hold: bool


@dataclass
class _Robot:
    id: str
    radius: float
    speed: float
    goal: np.ndarray
    route: np.ndarray
    cum: np.ndarray
    crossings: list[Crossing]
    nxt: int = 0
    granted: bool = False
    s: float = 0.0
    t_req: float | None = None
    t_grant: float = 0.0
    eta_grant: float = 0.0
    s_progress: float = 0.0    # arc length [m] at the last 0.5 m of progress, and when [s]
    t_progress: float = 0.0
    slot: tuple[int, int] | None = None
    hold: bool = False
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    t_s: float = 0.0
    t_route: float = -np.inf   # when its route was last looked at for a quicker way [s]

    @property
    def pending(self) -> Crossing | None:
        return self.crossings[self.nxt] if self.nxt < len(self.crossings) else None


class Coordinator:
    """Turn-taking in narrow passages for a fleet on one map (see the module docstring).

    Parameters
    ----------
    grid : OccupancyGrid
        The static map.
    radius : float
        The fleet's largest robot radius [m] (passages are found for it).
    params : TrafficParams, optional

    Examples
    --------
    Two robots meeting head-on in a 0.9 m corridor: the first to ask goes, the other holds at a wait
    point beside the mouth, and follows once the first is through.

    >>> from planning.scenario import grid_from_rects
    >>> g = grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])
    >>> co = Coordinator(g, 0.25)
    >>> a = co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)
    >>> b = co.set_goal("b", [[12.0, 2.0], [2.0, 2.0]], t=0.0, max_speed=0.5)
    >>> a.hold, b.hold, co.waiting_for("b")
    (False, True, 'a')
    """

    def __init__(self, grid: OccupancyGrid, radius: float, params: TrafficParams | None = None) -> None:
        self.grid = grid
        self.params = params or TrafficParams()
        self.radius = float(radius)
        self.pm: PassageMap = passage_map(grid, self.radius, margin=self.params.margin)
        self._robots: dict[str, _Robot] = {}
        self._holders: dict[int, dict[str, tuple[int, int]]] = {}   # passage -> robot -> direction
        self._requests: dict[int, dict[str, float]] = {}              # passage -> robot -> t_req
        self._slots: dict[int, dict[str, int]] = {}                   # mouth -> robot -> slot index
        self._dirty: set[str] = set()   # granted outside `update` (another robot's new goal): path due
        self._intruders: dict[str, int] = {}   # robot -> passage it is in without holding it
        self._blocked = grid.inflated(self.radius)
        r = self.radius
        self.back_off = self.params.back_off if self.params.back_off is not None else r + 0.3
        self.clear_distance = (self.params.clear_distance if self.params.clear_distance is not None
                               else 2 * r + 0.1)
        self._mouths: dict[int, list[int]] = {}
        for m, p in self.pm.mouth_passage.items():
            self._mouths.setdefault(p, []).append(m)
        self.router = Router(self.pm, self.params.path_clearance) if self.pm.passages else None
        area = np.bincount(self.pm.label.ravel()) * grid.resolution ** 2
        self._length = {p: float(area[p]) / (2 * r) for p in self.pm.passages}   # rough length [m]
        self.reroutes = 0   # routes replaced by a quicker way round a busy passage
        from planning.traffic.intrusions import IntrusionRule
        from planning.traffic.jams import JamRule
        self.jams: JamRule | None = JamRule(self)   # crowd jams on open floor (PIBT's rule; None: off)
        self.intrusions = IntrusionRule(self)       # robots inside a passage without a turn

    # ------------------------------------------------------------------ robots
    @property
    def passages(self) -> list[int]:
        """The map's passage ids."""
        return list(self.pm.passages)

    def robots(self) -> list[str]:
        return list(self._robots)

    def set_goal(self, robot: str, route, *, t: float, max_speed: float,
                 radius: float | None = None) -> PathChange:
        """A robot got a new route (K, 2) [m] from the planner (start .. goal); returns its controller path.

        Drops the robot's old reservations. A route starting inside a passage holds it at once (the
        robot is already there). ``t`` [s] is the caller's clock.
        """
        self.remove(robot)
        wp = np.asarray(route, float).reshape(-1, 2)
        rb = _Robot(robot, float(radius or self.radius), float(max_speed), wp[-1].copy() if len(wp) else
                    np.zeros(2), wp, np.zeros(0), [])
        self._robots[robot] = rb
        self._set_route(rb, wp)
        c = rb.pending
        if c is not None and c.mouth_in == 0 and self._free_inside(rb, c):
            self._grant(rb, t)
        self._request_if_near(rb, t)
        self._serve(t)
        self._dirty.discard(robot)
        start = wp[0] if len(wp) else np.zeros(2)
        return self._quicker(rb, start, t) or self._change(rb, start, force=True)

    def remove(self, robot: str) -> None:
        """Forget a robot and free whatever it held or asked for."""
        rb = self._robots.pop(robot, None)
        self._dirty.discard(robot)
        self.intrusions.forget(robot)
        if rb is None:
            return
        self._drop(rb)

    def on_replan(self, robot: str, path, *, t: float) -> PathChange | None:
        """The controller replanned a robot (stuck); adopt the new path as its route unless it was holding
        (then the new path only leads to the same wait point: kept, unless it goes through a passage the
        robot does not hold, when the robot gets its hold path back). Keeps a grant whose passage the new
        route still crosses first, the same way."""
        rb = self._robots.get(robot)
        wp = np.asarray(path, float).reshape(-1, 2)
        if rb is None or len(wp) == 0:
            return None
        if self.intrusions.backing_out(robot):
            return None        # the controller's new way to the same wait point beside the mouth
        if rb.hold:
            own = rb.pending.passage if rb.granted and rb.pending is not None else None
            if all(c.passage == own for c in self.pm.crossings(wp)[0]):
                return None
            if self._project(rb, wp[0], t)[1] > 0.5:   # off its route: a hold path from here would cut
                return self._repair(rb, wp[0], t) or self._change(rb, wp[0], force=True)   # corners
            return self._change(rb, wp[0], force=True)
        return self._reroute(rb, wp, t)

    # ------------------------------------------------------------------ the periodic update
    def update(self, t: float, positions: dict[str, np.ndarray]) -> list[PathChange]:
        """Advance the reservations to time ``t`` [s] given robots' positions (id -> (x, y) [m]).

        Returns the controller paths that changed (released, held again, repaired). Robots without a
        passage ahead are skipped in O(1).
        """
        changes: list[PathChange] = []
        p = self.params
        self._track_intruders(positions)
        changes += self.intrusions.step(t, positions)
        for rb in list(self._robots.values()):
            c = rb.pending
            if c is None or rb.id not in positions or self.intrusions.backing_out(rb.id):
                continue
            pos = np.asarray(positions[rb.id], float)[:2]
            rb.s, dist = self._project(rb, pos, t)
            if rb.s > rb.s_progress + 0.5:
                rb.s_progress, rb.t_progress = rb.s, t
            inside = rb.granted and int(self.pm.cell_label(pos[None])[0]) == c.passage
            if not rb.hold and dist > p.off_route and not inside:
                ch = self._repair(rb, pos, t)
                if ch is not None:
                    changes.append(ch)
                continue
            if rb.granted:
                # through: clear of the exit, or parked at a goal just past it (outside the passage)
                if c.mouth_out != 0 and (rb.s > c.s_out + self.clear_distance or (
                        rb.s >= rb.cum[-1] - 0.1 and not inside)):
                    self._release(rb)
                    rb.nxt += 1
                    self._request_if_near(rb, t)
                elif (rb.s < c.s_in - rb.radius and t > rb.t_grant + rb.eta_grant + p.late_slack
                      and int(self.pm.cell_label(pos[None])[0]) != c.passage
                      and (rb.s < c.s_in - 1.0 or t - rb.t_progress > p.late_slack)
                      and self._conflicting_requests(rb, c)):
                    self._release(rb)
                    rb.t_req = t
                    self._requests.setdefault(c.passage, {})[rb.id] = t
                    changes.append(self._change(rb, pos, force=True))
            else:
                self._request_if_near(rb, t)
                if t - rb.t_route >= p.reroute_period:
                    ch = self._quicker(rb, pos, t)
                    if ch is not None:
                        changes.append(ch)
        self._serve(t)
        for rid in sorted(self._dirty):
            rb = self._robots.get(rid)
            if rb is not None and rid in positions:
                self._dirty.discard(rid)
                changes.append(self._change(rb, np.asarray(positions[rid], float)[:2], force=True))
        if self.jams is not None:
            changes += self.jams.step(t, positions)
        return changes

    # ------------------------------------------------------------------ queries
    def holding(self, robot: str) -> bool:
        """True while the robot's controller path ends at a wait point (not at its goal)."""
        rb = self._robots.get(robot)
        return bool(rb is not None and rb.hold)

    def waiting(self, robot: str) -> bool:
        """True while the robot asked for a passage and waits for its turn (state ``waiting``)."""
        rb = self._robots.get(robot)
        return bool(rb is not None and rb.hold and rb.t_req is not None)

    def waiting_for(self, robot: str) -> str | None:
        """The robot this one waits for (one holding its passage the other way, else the earliest
        conflicting request), or None."""
        rb = self._robots.get(robot)
        if rb is None or not rb.hold or rb.t_req is None:
            return None
        c = rb.pending
        if c is None:
            return None
        for other, d in self._held(c.passage).items():
            if not self._compatible(d, c.direction):
                return other
        for other, tq in sorted(self._requests.get(c.passage, {}).items(), key=lambda kv: (kv[1], kv[0])):
            if other != rb.id and (tq, other) < (rb.t_req, rb.id):
                return other
        return None

    def holders(self, passage: int) -> dict[str, tuple[int, int]]:
        """Robots holding a passage now (granted, not yet clear of it), with their directions."""
        return dict(self._holders.get(passage, {}))

    def route(self, robot: str) -> np.ndarray:
        """The robot's full route (K, 2) [m] to its goal."""
        return self._robots[robot].route.copy()

    def crossings(self, robot: str) -> list[Crossing]:
        """The passages still ahead of the robot (the current one first)."""
        rb = self._robots[robot]
        return list(rb.crossings[rb.nxt:])

    def timed_plan(self, robot: str, t: float) -> np.ndarray:
        """The robot's plan (K, 3) as (x [m], y [m], t [s]) from time ``t``: its route from where it is,
        at ``speed_factor`` x its max speed, with a stop at the wait point until the estimated end of
        the conflicting passages ahead of it (the times are estimates; the order is what is kept)."""
        rb = self._robots.get(robot)
        if rb is None or len(rb.route) == 0:
            return np.zeros((0, 3))
        v = max(rb.speed * self.params.speed_factor, 1e-3)
        s0 = rb.s
        keep = rb.cum > s0
        pts = np.vstack([point_at(rb.route, rb.cum, [s0]), rb.route[keep]])
        ss = np.concatenate([[s0], rb.cum[keep]])
        times = t + (ss - s0) / v
        c = rb.pending
        if rb.hold and c is not None:
            wait = self._release_estimate(rb, c, t) - (t + max(c.s_in - s0, 0.0) / v)
            if wait > 0:
                times = np.where(ss >= c.s_in - self.back_off, times + wait, times)
                k = int(np.searchsorted(ss, c.s_in - self.back_off))
                cut = point_at(rb.route, rb.cum, [max(c.s_in - self.back_off, s0)])[0]
                tc = t + max(c.s_in - self.back_off - s0, 0.0) / v
                pts = np.vstack([pts[:k], [cut, cut], pts[k:]])
                times = np.concatenate([times[:k], [tc, tc + wait], times[k:]])
        return np.column_stack([pts, times])

    # ------------------------------------------------------------------ internals
    def _set_route(self, rb: _Robot, wp: np.ndarray) -> None:
        rb.route = wp
        rb.crossings, rb.cum = self.pm.crossings(wp) if len(wp) else ([], np.zeros(0))
        rb.nxt, rb.s, rb.granted, rb.t_req = 0, 0.0, False, None
        rb.t_s = -np.inf

    def _reroute(self, rb: _Robot, wp: np.ndarray, t: float) -> PathChange:
        old = rb.pending if rb.granted else None
        old_dir = old.direction if old is not None else None
        self._drop(rb, keep_slot=False)
        self._set_route(rb, wp)
        c = rb.pending
        keep = (old is not None and c is not None and c.passage == old.passage
                and self._compatible(old_dir, c.direction))
        if keep or (c is not None and c.mouth_in == 0 and self._free_inside(rb, c)):
            self._grant(rb, t)
        self._request_if_near(rb, t)
        self._serve(t)
        self._dirty.discard(rb.id)
        return self._change(rb, wp[0], force=True)

    def _route_from(self, rb: _Robot, pos: np.ndarray) -> np.ndarray | None:
        """``rb``'s route (K, 2) [m] from ``pos`` to its goal, with the controller's clearance where it
        fits (`planning.guidance.plan_with_clearance`), or None when there is none."""
        wp = plan_with_clearance(self.grid, pos, rb.goal, radius=rb.radius,
                                 clearance=self.params.path_clearance)
        return wp.waypoints if wp.ok else None

    def _repair(self, rb: _Robot, pos: np.ndarray, t: float) -> PathChange | None:
        route = self._route_from(rb, pos)
        return None if route is None else self._reroute(rb, route, t)

    def _drop(self, rb: _Robot, keep_slot: bool = False) -> None:
        self._intruders.pop(rb.id, None)
        for d in self._holders.values():
            d.pop(rb.id, None)
        for d in self._requests.values():
            d.pop(rb.id, None)
        if not keep_slot:
            for d in self._slots.values():
                d.pop(rb.id, None)
            rb.slot = None

    def _project(self, rb: _Robot, pos: np.ndarray, t: float) -> tuple[float, float]:
        """Arc length [m] of the route point nearest ``pos`` near the last one, and the distance [m]:
        within 1 m back and as far ahead as the robot could have gone since the last update (+ 3 m)."""
        wp, cum = rb.route, rb.cum
        if len(wp) < 2:
            return 0.0, float(np.hypot(*(pos - wp[0]))) if len(wp) else 0.0
        a, b = wp[:-1], wp[1:]
        e = b - a
        ee = np.einsum("ij,ij->i", e, e)
        f = np.clip(np.einsum("ij,ij->i", pos - a, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        q = a + f[:, None] * e
        d = np.hypot(*(q - pos).T)
        s = cum[:-1] + f * np.sqrt(ee)
        ahead = 3.0 + 1.5 * rb.speed * max(t - rb.t_s, 0.0)
        rb.t_s = t
        window = (s >= rb.s - 1.0) & (s <= rb.s + ahead)
        d_w = np.where(window, d, np.inf)
        k = int(np.argmin(d_w)) if np.isfinite(d_w).any() else int(np.argmin(d))
        return float(max(s[k], 0.0)), float(d[k])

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
        rb.granted = False

    def _serve(self, t: float) -> list[_Robot]:
        """Grant requests first come, first served per passage; returns the robots just granted."""
        out = []
        for p, req in self._requests.items():
            if not req:
                continue
            holders = self._held(p)
            queue = sorted(req.items(), key=lambda kv: (kv[1], kv[0]))
            if not holders:
                # the passage is free: its earliest request opens a turn for every robot waiting to go
                # the same way (a convoy); later arrivals queue behind the other side's waiting robots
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
                if not all(self._compatible(d, c.direction) for d in holders.values()):
                    first_other = tq if first_other is None else first_other
                elif first_other is None or t - first_other < self.params.follow_window:
                    self._grant(rb, t)
                    self._dirty.add(rid)
                    out.append(rb)
        return out

    def _free_at(self, rb: _Robot) -> np.ndarray:
        """For each mouth id, in how many seconds ``rb`` could enter its passage by it (0: now): after the
        robots inside that entered by another mouth are through, and after the robots queued on the other
        side before ``rb`` (first come, first served) have had their turn; `CLOSED_S` while one holds it
        without end (its goal is inside)."""
        fa = np.zeros(self.router.n_mouths if self.router else 1)
        v = max(rb.speed * self.params.speed_factor, 1e-3)
        for p in set(self._holders) | set(self._requests) | set(self._intruders.values()):
            held = self._holders.get(p, {})
            req = self._requests.get(p, {})
            hold = [(d, self._left(o)) for o, d in held.items() if o != rb.id]
            hold += [((0, 0), self._length[p] / v) for o, q in self._intruders.items()
                     if q == p and o != rb.id]
            if not hold and not req:
                continue
            own = req.get(rb.id)
            queued = [(self._robots[o].pending, self._left(o)) for o, tq in req.items()
                      if o != rb.id and (own is None or (tq, o) < (own, rb.id))]
            for m in self._mouths.get(p, ()):
                wait = max((left for d, left in hold if d[0] != m or 0 in d), default=0.0)
                for oc, left in queued:
                    if oc is not None and oc.mouth_in != m:
                        ahead = max((lh for d, lh in hold if not self._compatible(d, oc.direction)),
                                    default=0.0)
                        wait = max(wait, ahead + left)
                fa[m] = wait
        return fa

    def _free_inside(self, rb: _Robot, c: Crossing) -> bool:
        """True when every other robot holding ``c``'s passage or inside it leaves by ``c``'s exit mouth (a
        robot starting inside may then take it at once; otherwise `planning.traffic.intrusions` reserves
        it or backs the robot out)."""
        return all(o == rb.id or (d[1] == c.mouth_out != 0) for o, d in self._held(c.passage).items())

    def _held(self, p: int) -> dict[str, tuple[int, int]]:
        """The robots in passage ``p`` or granted it, with their directions; a robot inside without a
        grant (pushed in, or driven there by a controller replan) counts as going every way, (0, 0)."""
        held = self._holders.setdefault(p, {})
        if p not in self._intruders.values():
            return held
        return {**held, **{o: (0, 0) for o, q in self._intruders.items() if q == p}}

    def _track_intruders(self, positions: dict[str, np.ndarray]) -> None:
        """Note robots whose centre is in a passage they do not hold (a safety net: nobody is granted a
        passage against them until they are out)."""
        if not self.pm.passages or not positions:
            return
        ids = [rid for rid in positions if rid in self._robots]
        if not ids:
            return
        labs = self.pm.cell_label(np.asarray([np.asarray(positions[r], float)[:2] for r in ids]))
        for rid, lab in zip(ids, labs.tolist(), strict=True):
            rb = self._robots[rid]
            c = rb.pending
            if lab == 0 or (rb.granted and c is not None and c.passage == lab):
                self._intruders.pop(rid, None)
            else:
                self._intruders[rid] = lab

    def _left(self, robot: str) -> float:
        """Seconds until ``robot`` is clear of its current passage at its nominal speed."""
        o = self._robots[robot]
        oc = o.pending
        if oc is None:
            return 0.0
        if oc.mouth_out == 0:
            return CLOSED_S
        return max(oc.s_out + self.clear_distance - o.s, 0.0) / max(o.speed * self.params.speed_factor, 1e-3)

    def _quicker(self, rb: _Robot, pos: np.ndarray, t: float) -> PathChange | None:
        """Dynamic rerouting: when the robot's route waits at a passage ahead and another way is expected
        to be at least ``reroute_gain`` seconds quicker (`planning.traffic.routing`), take it."""
        rb.t_route = t
        c = rb.pending
        if self.router is None or not self.params.reroute or c is None or rb.granted or len(rb.cum) < 2:
            return None
        fa = self._free_at(rb)
        v = max(rb.speed * self.params.speed_factor, 1e-3)
        now = route_time(rb.crossings[rb.nxt:], rb.s, float(rb.cum[-1]), fa, v)
        if now <= (rb.cum[-1] - rb.s) / v + self.params.reroute_gain:
            return None                                  # no wait worth a detour
        new = self.router.route(np.asarray(pos, float), rb.goal, fa, v)
        if new is None or new.time_s > now - self.params.reroute_gain:
            return None
        self.reroutes += 1
        return self._reroute(rb, new.waypoints, t)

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

    def _change(self, rb: _Robot, pos: np.ndarray, force: bool = False) -> PathChange:
        """Recompute the robot's controller path (to its first passage not granted, else its goal)."""
        wp, cum = rb.route, rb.cum
        if len(wp) == 0:
            rb.path, rb.hold = wp, False
            return PathChange(rb.id, wp, False)
        target = None
        k = rb.nxt + (1 if rb.granted else 0)
        if k < len(rb.crossings):
            target = rb.crossings[k]
        pos = np.asarray(pos, float)
        s = rb.s
        if target is None:
            keep = cum > s + 1e-9
            path = np.vstack([pos, point_at(wp, cum, [s]), wp[keep]])
            rb.hold = False
        else:
            s_cut = max(target.s_in - self.back_off, 0.0)
            cut = point_at(wp, cum, [max(s_cut, s)])[0]
            mid = wp[(cum > s + 1e-9) & (cum < s_cut - 1e-9)]
            slot = self._slot_for(rb, target, cut)
            tail = [cut] if slot is None else [cut, slot]
            if s >= s_cut - 1.0 and slot is not None and segment_clear(self.grid, pos, slot,
                                                                         blocked=self._blocked):
                path = np.vstack([pos, slot])   # beside the mouth already: straight to the wait point
            else:
                path = np.vstack([pos, point_at(wp, cum, [s]), *([mid] if len(mid) else []), tail])
            rb.hold = True
        # drop repeated points (the controller's first anchor is the second waypoint)
        keep = np.ones(len(path), bool)
        keep[1:] = np.hypot(*np.diff(path, axis=0).T) > 1e-6
        path = path[keep]
        rb.path = path
        return PathChange(rb.id, path, rb.hold)

    def _slot_for(self, rb: _Robot, c: Crossing, cut: np.ndarray) -> np.ndarray | None:
        if c.mouth_in == 0:
            return None
        slots = self.pm.wait_slots(c.mouth_in)
        taken = self._slots.setdefault(c.mouth_in, {})
        if rb.slot is not None and rb.slot[0] == c.mouth_in:
            return slots[rb.slot[1]]
        used = set(taken.values())
        for k, q in enumerate(slots):
            if k in used:
                continue
            if segment_clear(self.grid, cut, q, blocked=self._blocked):
                taken[rb.id] = k
                rb.slot = (c.mouth_in, k)
                return q
        return None
