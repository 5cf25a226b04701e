"""Route keeping of `planning.traffic.coordinator`: where a robot is along its route, and new routes.

- tracking: a robot's position is projected on its route near where it was (`Repairs._project`), which
  gives its arc length (progress toward the passages ahead) and its distance from the route;
- repairs: a robot pushed more than ``off_route`` off its route is given a new route planned from where
  it is (`planning.guidance.plan_with_clearance`); a controller replan replaces the route and its
  reservations (`Repairs.on_replan`), but a replan of a hold path through a passage the robot does not
  hold is refused, and so is one that detours through passages the route does not cross, many times
  longer than the route left (`Repairs._detour`);
- dynamic rerouting (`planning.traffic.routing`): a robot not yet granted whose route waits at a passage
  ahead takes the fastest route with the waits the reservation table predicts when it saves
  ``reroute_gain`` (`Repairs._quicker`).

`Repairs` is a mixin of `planning.traffic.coordinator.Coordinator`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

from planning.guidance import plan_with_clearance
from planning.traffic.jams import route_left
from planning.traffic.routing import route_time

if TYPE_CHECKING:
    from planning.grid import OccupancyGrid
    from planning.traffic.coordinator import TrafficParams, _Robot
    from planning.traffic.hold_paths import PathChange
    from planning.traffic.intrusions import IntrusionRule
    from planning.traffic.passages import PassageMap
    from planning.traffic.routing import CrowdField, Router

__all__ = ["DETOUR_FACTOR", "DETOUR_M", "Repairs"]

#: A controller re-plan through a passage the route does not cross is refused when it is longer than
#: ``DETOUR_FACTOR`` x the route left + ``DETOUR_M`` [m] (`Repairs._detour`).
DETOUR_FACTOR, DETOUR_M = 2.0, 4.0


class Repairs:
    """Route tracking, repairs and rerouting (a mixin of `Coordinator`; see the module docstring)."""

    grid: OccupancyGrid
    params: TrafficParams
    pm: PassageMap
    router: Router | None
    crowd: CrowdField | None
    reroutes: int
    refused: int
    intrusions: IntrusionRule
    _robots: dict[str, _Robot]
    _dirty: set[str]

    def on_replan(self, robot: str, path, *, t: float) -> PathChange | None:
        """The controller replanned a robot (stuck); adopt the new path as its route unless it was holding
        (then the new path only leads to the same wait point: kept, unless it goes through a passage the
        robot does not hold, when the robot gets its hold path back), it is backing out of a passage
        (`IntrusionRule.judge_replan`), or the new path is a long detour through other passages
        (`Repairs._detour`: refused, the robot gets its path again). Keeps a grant whose passage the new
        route still crosses first, the same way."""
        rb = self._robots.get(robot)
        wp = np.asarray(path, float).reshape(-1, 2)
        if rb is None or len(wp) == 0:
            return None
        if self.intrusions.backing_out(robot):
            # the controller's new way to the same wait point beside the mouth, unless through a passage
            return self.intrusions.judge_replan(robot, wp)
        if rb.hold:
            own = rb.pending.passage if rb.granted and rb.pending is not None else None
            if all(c.passage == own for c in self.pm.crossings(wp)[0]):
                return None
            if self._project(rb, wp[0], t)[1] > 0.5:   # off its route: a hold path from here would cut
                return self._repair(rb, wp[0], t) or self._change(rb, wp[0], force=True)   # corners
            return self._change(rb, wp[0], force=True)
        if self._detour(rb, wp):
            self.refused += 1
            return self._change(rb, wp[0], force=True)      # its coordinated path again
        return self._reroute(rb, wp, t)

    def _detour(self, rb: _Robot, wp: np.ndarray) -> bool:
        """True when a controller re-plan ``wp`` (K, 2) [m] goes through a passage the robot's route does not
        cross ahead (or the one it is in, the other way) and is more than ``DETOUR_FACTOR`` times the route
        it has left plus ``DETOUR_M``: the controller plans round the robots standing in its way as walls,
        so a robot held up at a passage's exit for a few seconds by the robots waiting there would turn
        round and take the aisle the other way and another one back (measured: narrow map, 60 robots,
        seed 2, r011 inside aisle 24 it held, 1.9 m from its goal beyond the exit: a 26.9 m re-plan back
        west through aisles 24 and 28, adopted as its route: 72 s without progress). Such a re-plan is
        refused; the robots in its way are the turn table's and the intrusion rule's to move."""
        if len(wp) < 2:
            return False
        ahead = {c.direction for c in rb.crossings[rb.nxt:]} | {
            (0, c.mouth_out) for c in rb.crossings[rb.nxt:rb.nxt + 1]}   # the one it is in, from inside
        new = self.pm.crossings(wp)[0]
        if all(c.direction in ahead for c in new):
            return False
        left = route_left(rb.route, wp[0])
        length = float(np.hypot(*np.diff(wp, axis=0).T).sum())
        return length > DETOUR_FACTOR * left + DETOUR_M

    def _set_route(self, rb: _Robot, wp: np.ndarray) -> None:
        rb.route = wp
        rb.crossings, rb.cum = self.pm.crossings(wp) if len(wp) else ([], np.zeros(0))
        rb.nxt, rb.s, rb.granted, rb.t_req = 0, 0.0, False, None
        rb.t_s = -np.inf

    def _project(self, rb: _Robot, pos: np.ndarray, t: float) -> tuple[float, float]:
        """Arc length [m] of the route point nearest ``pos`` near the last one, and the distance [m]:
        within 1 m back and as far ahead as the robot could have gone since the last update (+ 3 m)."""
        wp, cum = rb.route, rb.cum
        if len(wp) < 2:
            return 0.0, float(np.hypot(*(pos - wp[0]))) if len(wp) else 0.0
        ahead = 3.0 + 1.5 * rb.speed * max(t - rb.t_s, 0.0)
        rb.t_s = t
        s, d = _project_on(wp, cum, float(pos[0]), float(pos[1]), rb.s, ahead)
        return s, d

    def _reroute(self, rb: _Robot, wp: np.ndarray, t: float) -> PathChange:
        """Replace ``rb``'s route by ``wp`` (K, 2) [m]: keeps a grant whose passage the new route crosses
        first the same way, and the place in the queue of a robot that had asked for the passage the new
        route still meets first: a robot pushed off its route by robots coming out of the passage (a
        repair) or re-planned while it waits is not sent behind the robots that asked after it, so the
        first-come rule bounds its wait (a new request each time let a stream of later robots go first)."""
        old = rb.pending if rb.granted else None
        old_dir = old.direction if old is not None else None
        asked = (rb.pending.passage, rb.t_req) if rb.t_req is not None and rb.pending is not None else None
        self._drop(rb, keep_slot=False)
        self._set_route(rb, wp)
        c = rb.pending
        keep = (old is not None and c is not None and c.passage == old.passage
                and self._compatible(old_dir, c.direction))
        if keep or (c is not None and c.mouth_in == 0 and self._free_inside(rb, c)):
            self._grant(rb, t)
        elif asked is not None and c is not None and c.passage == asked[0]:
            rb.t_req = asked[1]
            self._requests.setdefault(c.passage, {})[rb.id] = asked[1]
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

    def _quicker(self, rb: _Robot, pos: np.ndarray, t: float) -> PathChange | None:
        """Dynamic rerouting: when the robot's route waits at a passage ahead or crosses a crowd
        (`planning.traffic.routing.CrowdField`) and another way is expected to be at least
        ``reroute_gain`` seconds quicker (`planning.traffic.routing`), take it. With
        ``relook_on_delay``, a robot that kept its route at its last search looks again only once the
        delay on that route (its waits and crowd time beyond driving it, [s]) is larger than it was
        then: the search is skipped while the route it found no quicker way round is not slower."""
        rb.t_route = t
        c, crowd = rb.pending, self.crowd
        if (self.router is None or not self.params.reroute or (c is None and crowd is None) or rb.granted
                or len(rb.cum) < 2):
            return None
        fa = self._free_at(rb)
        v = max(rb.speed * self.params.speed_factor, 1e-3)
        now = route_time(rb.crossings[rb.nxt:], rb.s, float(rb.cum[-1]), fa, v)
        if crowd is not None:
            now += crowd.along(rb.route, rb.cum, rb.s, v)
        drive = (rb.cum[-1] - rb.s) / v
        if now <= drive + self.params.reroute_gain:
            return None                                  # no wait or crowd worth a detour
        delay = now - drive                              # the waits and the crowd's time ahead [s]
        if self.params.relook_on_delay and rb.look and rb.look[0] is rb.route and delay <= rb.look[1]:
            return None          # the route it kept at its last look, delayed no more since: no search
        rb.look = (rb.route, delay)
        new = self.router.route(np.asarray(pos, float), rb.goal, fa, v, limit=now - self.params.reroute_gain,
                                crowd=crowd)
        if new is None or new.time_s > now - self.params.reroute_gain:
            return None
        self.reroutes += 1
        return self._reroute(rb, new.waypoints, t)


@numba.njit(cache=True, nogil=True)
def _project_on(wp, cum, px, py, s_prev, ahead):  # pragma: no cover - compiled
    """The point of polyline ``wp`` (K >= 2, 2) [m] (cumulative arc lengths ``cum``) nearest (px, py) among
    those with arc length in [s_prev - 1, s_prev + ahead] (all of them when none is): (its arc length
    clipped at 0, its distance) [m]. One pass over the segments, first minimum on ties, the same float
    operations as the numpy form it replaces (a projection per segment, clipped to the segment)."""
    best_w, k_w, best = math.inf, -1, math.inf
    s_best_w = s_best = 0.0
    for k in range(wp.shape[0] - 1):
        ax, ay = wp[k, 0], wp[k, 1]
        ex, ey = wp[k + 1, 0] - ax, wp[k + 1, 1] - ay
        ee = ex * ex + ey * ey
        f = ((px - ax) * ex + (py - ay) * ey) / (ee if ee > 0 else 1.0)
        f = min(max(f, 0.0), 1.0)
        d = math.hypot(ax + f * ex - px, ay + f * ey - py)
        s = cum[k] + f * math.sqrt(ee)
        if d < best:
            best, s_best = d, s
        if s >= s_prev - 1.0 and s <= s_prev + ahead and d < best_w:
            best_w, k_w, s_best_w = d, k, s
    if k_w >= 0:
        return max(s_best_w, 0.0), best_w
    return max(s_best, 0.0), best
