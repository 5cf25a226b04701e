"""Hold paths of `planning.traffic.coordinator`: what a robot's controller follows while it waits its turn.

A robot not granted its next passage gets its route up to ``back_off`` before the passage's entry, then
a leg to a free wait point beside the mouth, off the passage's axis
(`planning.traffic.passages.PassageMap.wait_slots`), registered in the coordinator's slot table so two
robots never share one; a robot granted every passage ahead gets its route to the goal. The timed plans
for viewers (``TimedPlan`` on ``lodestar/plan/{robot}``) add the predicted wait at the wait point.

`HoldPaths` is a mixin of `planning.traffic.coordinator.Coordinator`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planning.traffic.passages import Crossing, point_at, segments_clear

if TYPE_CHECKING:
    from planning.grid import OccupancyGrid
    from planning.traffic.coordinator import TrafficParams, _Robot
    from planning.traffic.passages import PassageMap

__all__ = ["HoldPaths", "PathChange"]


@dataclass(frozen=True)
class PathChange:
    """A new controller path for one robot (K, 2) [m]; ``hold`` when it ends at a wait point."""

    robot: str
    path: np.ndarray
    hold: bool


class HoldPaths:
    """Controller paths and timed plans (a mixin of `Coordinator`; see the module docstring)."""

    grid: OccupancyGrid
    params: TrafficParams
    pm: PassageMap
    back_off: float
    _blocked: np.ndarray
    _robots: dict[str, _Robot]
    _slots: dict[int, dict[str, int]]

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
            if s >= s_cut - 1.0 and slot is not None and segments_clear(self.grid, pos, slot[None],
                                                                          self._blocked)[0]:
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
        free = [k for k in range(len(slots)) if k not in used]
        if not free:
            return None
        clear = segments_clear(self.grid, cut, slots[free], self._blocked)   # all at once, compiled
        for k, ok in zip(free, clear.tolist(), strict=True):
            if ok:
                taken[rb.id] = k
                rb.slot = (c.mouth_in, k)
                return slots[k]
        return None
