"""Goal reservation: one robot per spot, the others queue beside it (issue 10).

Two robots sent to one spot (a station, a charger, a pick point; in the lifelong bench two robots that
drew the same of its 400 goal points) fight over it: the second drives onto the first, the safety layer
holds it off, and it circles the goal until the first leaves (measured on main: narrow map, 60 robots,
"r002 and r049 share a goal", and the walkers' "r042 93 s at the goal r009 and r036 shared").

The rule is Open-RMF's parking reservation (``rmf_reservation_node``, docs.ros.org/en/rolling/p/
rmf_reservation_node: "before a robot goes to its next destination the fleet adapter asks the
reservation node if its next destination is available ... otherwise it will allocate a free parking spot
for the robot to wait at till the next destination becomes available in a FIFO manner"; the queue of
open-rmf/rmf_ros2#214, robots approaching a shared resource one by one), on the occupancy grid instead of
a navigation graph:

- **a claim**: every robot's goal is a claim on the disc of radius ``2 r + margin`` round it; two claims
  *conflict* when their goals are closer than that (the two robots cannot stand at both at once);
- **the order: first come, first served at the goal's approach**: a robot with a conflicting claim gets
  a key when it is within ``zone`` (3.5 m) of route length of its goal: the time it was first seen there
  and a counter (when a conflict forms, the robots already within ``zone`` are counted before the
  newcomer, so a robot standing at its goal always goes first). Keys are frozen while a robot's claim is
  in any conflict and dropped once it is in none, so the order of two conflicting robots never changes
  while they conflict: the rule cannot flip-flop, and the order is strict and total. A robot farther than
  ``zone`` waits for nobody and holds nobody up: an estimate of who arrives first made farther out was
  measured wrong too often (the first version keyed robots by estimated arrival when the conflict formed:
  bundled warehouse, 60 robots, 30 min, seed 1, holds of up to 89 s, 3 robots with a 30 s window where
  main had none, robots waiting near a goal for one delayed far away, which on main arrived second and
  fought nobody);
- **waiting**: a robot with a key whose claim conflicts with one of a smaller key is held at a **wait spot**
  near its goal: the nearest point, on rings ``spot_radii`` round the goal, with room for it
  (``wall_clearance`` beyond its radius from every wall), at least ``passage_distance`` from every passage
  (never in a lane one robot wide, never on a mouth's wait points), at least ``2 r + gap`` from every other
  robot's goal (a path end) and from every other wait spot and wait point in use, off the last ``tail``
  metres of the route of the robot it waits for (its way in), in a straight line clear of walls to the goal
  (its way in when its turn comes) and to the point where it leaves its route (``zone`` of route before the
  goal, or where it is), the one of least detour from there to the goal, nearer the goal on a tie (a queue
  in front of the spot). Its controller path is its route up to that point, then the spot; state ``waiting``
  with ``waiting_for`` the robot with the smallest key it conflicts with (`Coordinator.waiting_for`,
  ``Status.waiting_for`` on the wire);
- **release**: as soon as no conflicting claim of a smaller key is left (the holder got its next task or
  gave its goal up, or left the fleet), the robot gets its way to its goal again: straight from where it
  is when that is clear of walls, else a route planned from there;
- **no cycle**: a robot waits only for robots of a smaller key, and keys form a strict total order that
  does not change while the robots conflict, so the waits-for relation of goal reservations is acyclic
  (it can never wait for a robot that is itself waiting for it); the robot with the smallest key of each
  set of conflicting claims always has its way to its goal, so every wait ends when the robots before it
  have arrived and moved on. Wait spots are off passages, so a robot waiting for a goal never holds up a
  passage turn (`planning.traffic.coordinator`); a robot with a passage still ahead is left to the turn
  table until it is through (its path there is the turn table's), one stepping aside for a jam
  (`planning.traffic.jams`) or backing out of a passage (`planning.traffic.intrusions`) to those rules;
  the jam rule counts a robot waiting here as waiting by design (never jammed, never sent to a pocket).

Goals inside a passage are the turn table's (a robot whose goal lies inside a passage holds it until it
gets a new goal) and take no part here. Pure and single-threaded: `Coordinator.set_goal` calls
`GoalRule.claim` and `Coordinator.update` calls `GoalRule.step` after its other rules, so the simulator
(`planning.traffic.sim`) and the node (`service.coordination`) run the same rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from planning.traffic.jams import route_left
from planning.traffic.passages import segments_clear

if TYPE_CHECKING:
    from planning.traffic.coordinator import Coordinator, PathChange, _Robot

__all__ = ["GoalParams", "GoalRule"]


@dataclass(frozen=True)
class GoalParams:
    """Parameters of goal reservation (distances [m], times [s]).

    Attributes
    ----------
    margin : float
        Two goals closer than ``2 r + margin`` conflict (0.1, the coordinator's passing margin).
    spot_radii : tuple of float
        Rings searched round the goal for a wait spot (1.0 .. 3.0 m, ``directions`` points each): beyond
        the goal's disc with room for the holder to drive out.
    directions : int
        Points per ring (16).
    wall_clearance : float
        A wait spot leaves this much beyond the robot's radius to every wall (0.15, the jam rule's).
    passage_distance : float
        A wait spot is at least this far from every passage cell (0.6, the jam rule's: mouths and wait
        points are the turn table's).
    gap : float
        A wait spot keeps ``2 r + gap`` from other robots' goals, wait spots and wait points (0.15).
    tail : float
        A wait spot keeps ``2 r + gap`` off the last ``tail`` metres of the route of the robot it waits
        for (2.0: its way in).
    zone : float
        A robot with a conflicting claim joins the goal's queue (gets its key) within this route length
        of its goal [m] (3.5: ``spot_radii[-1]`` + 0.5, where it leaves its route for its wait spot).
    period : float
        The rule runs at most this often (0.25 s) unless a claim changed.
    """

    margin: float = 0.1
    spot_radii: tuple[float, ...] = (1.0, 1.3, 1.6, 2.0, 2.5, 3.0)
    directions: int = 16
    wall_clearance: float = 0.15
    passage_distance: float = 0.6
    gap: float = 0.15
    tail: float = 2.0
    zone: float = 3.5
    period: float = 0.25


@dataclass(slots=True)
class _Claim:
    goal: np.ndarray
    t: float                          # when the goal was set [s]
    key: tuple[float, int] | None = None   # (when seen within ``zone`` [s], counter): in a conflict only


@dataclass(slots=True)
class _Wait:
    holder: str          # the robot it waits for (smallest key it conflicts with)
    spot: np.ndarray     # its wait spot (2,) [m]
    t0: float            # since when [s]


class GoalRule:
    """Goal reservation for one coordinator's fleet (see the module docstring).

    Parameters
    ----------
    co : Coordinator
        The coordinator whose robots (routes, goals, holds) the rule reads and changes.
    params : GoalParams, optional
    """

    def __init__(self, co: Coordinator, params: GoalParams | None = None) -> None:
        self.co = co
        self.params = params or GoalParams()
        self.reach = 2 * co.radius + self.params.margin
        self._claims: dict[str, _Claim] = {}
        self._near: dict[str, set[str]] = {}     # robot -> robots whose claims conflict with its own
        self._wait: dict[str, _Wait] = {}
        self._positions = None                   # the last update's positions (keys of new conflicts)
        self._t_last = -np.inf
        self._t = 0.0                            # the last update's time [s] (waits ended by `forget`)
        self._changed = False                    # a claim changed since the last step
        self._count = 0                          # the keys' second field: a strict order at equal times
        self._to_passage: np.ndarray | None = None
        a = np.linspace(0.0, 2 * np.pi, self.params.directions, endpoint=False)
        self._offs = np.concatenate([np.column_stack([r * np.cos(a), r * np.sin(a)])
                                     for r in self.params.spot_radii])
        self.shared = 0        # conflicts met (a claim conflicting with another on arrival)
        self.holds = 0         # robots sent to a wait spot
        self.no_spot = 0       # robots that should have waited and found no free spot
        self.waited: list[float] = []   # how long each hold lasted [s] (ended ones)

    # ------------------------------------------------------------------ queries
    def waiting_for(self, robot: str) -> str | None:
        """The robot ``robot`` waits at its wait spot for, or None."""
        w = self._wait.get(robot)
        return w.holder if w is not None else None

    def key(self, robot: str) -> tuple[float, int] | None:
        """The robot's place in its goal's queue (when it was first seen within ``zone`` [s], a counter),
        or None (no conflict, or not within ``zone`` yet)."""
        c = self._claims.get(robot)
        return c.key if c is not None else None

    def conflicts(self, robot: str) -> set[str]:
        """The robots whose goals conflict with this robot's."""
        return set(self._near.get(robot, ()))

    # ------------------------------------------------------------------ claims
    def claim(self, rb: _Robot, t: float, pos: np.ndarray) -> PathChange | None:
        """The robot ``rb`` got a new goal (its route set, from ``pos`` (2,) [m]) at ``t`` [s]: record its
        claim, queue the conflicting robots already near their goals, and return its hold path when it
        must wait (else None)."""
        self.forget(rb.id)
        goal = np.asarray(rb.goal, float)
        if len(rb.route) == 0 or int(self.co.pm.cell_label(goal[None])[0]) != 0:
            return None           # no goal, or one inside a passage: the turn table's
        near = self._conflicting(goal)
        self._claims[rb.id] = _Claim(goal.copy(), t)
        self._changed = True
        if not near:
            return None
        self.shared += 1
        self._near[rb.id] = set(near)
        for other in near:            # robots already near their goals first: they came first
            self._near.setdefault(other, set()).add(rb.id)
            if self._claims[other].key is None and self._left(other) <= self.params.zone:
                self._enter(other, t)
        if (float(rb.cum[-1]) if len(rb.cum) else 0.0) <= self.params.zone:
            self._enter(rb.id, t)
        if self._blockers(rb.id) and rb.pending is None:
            return self._hold(rb, np.asarray(pos, float)[:2], t)
        return None

    def forget(self, robot: str) -> None:
        """Drop the robot's claim and wait (a new goal, or it left); conflicts it ended free the others'
        keys."""
        c = self._claims.pop(robot, None)
        w = self._wait.pop(robot, None)
        if w is not None:
            self.waited.append(max(self._t - w.t0, 0.0))
        if c is None:
            return
        self._changed = True
        for other in self._near.pop(robot, ()):
            s = self._near.get(other)
            if s is not None:
                s.discard(robot)
                if not s:
                    self._near.pop(other, None)
                    self._claims[other].key = None

    # ------------------------------------------------------------------ the step
    def step(self, t: float, positions) -> list[PathChange]:
        """Advance to time ``t`` [s] given the positions (id -> (x, y) [m]); returns the paths changed:
        robots sent to their wait spot (or sent back there after another rule changed their path) and
        robots released to their goal."""
        self._positions = positions
        self._t = t
        if not self._near and not self._wait:
            return []
        if not self._changed and t - self._t_last < self.params.period:
            return []
        self._t_last, self._changed = t, False
        robots = self.co._robots
        out: list[PathChange] = []
        for rid in list(self._wait):          # released: nobody before it any more
            rb = robots.get(rid)
            if rb is None or rid not in positions:
                self._wait.pop(rid, None)
                continue
            if rb.pending is not None:        # a new route through a passage: the turn table's now
                self.waited.append(max(t - self._wait.pop(rid).t0, 0.0))
                continue
            if not self._blockers(rid):
                ch = self._release(rb, np.asarray(positions[rid], float)[:2], t)
                if ch is not None:
                    out.append(ch)
        zone = self.params.zone
        for rid in sorted(self._near):        # robots coming within ``zone`` join their goal's queue
            if self._claims[rid].key is None and rid in positions and self._left(rid) <= zone:
                self._enter(rid, t)
        for rid in sorted((r for r in self._near if self._claims[r].key is not None),
                          key=lambda r: self._claims[r].key):
            rb = robots.get(rid)
            if rb is None or rid not in positions or rb.pending is not None or self._busy(rid):
                continue
            b = self._blockers(rid)
            if not b:
                continue
            w = self._wait.get(rid)
            if w is not None:
                w.holder = b[0]
                if rb.hold and len(rb.path) and np.array_equal(rb.path[-1], w.spot):
                    continue          # at or on its way to its spot
            ch = self._hold(rb, np.asarray(positions[rid], float)[:2], t)
            if ch is not None:
                out.append(ch)
        return out

    # ------------------------------------------------------------------ internals
    def _enter(self, robot: str, t: float) -> None:
        self._count += 1
        self._claims[robot].key = (float(t), self._count)

    def _left(self, robot: str) -> float:
        """Route length [m] the robot has left to its goal (from its last known position)."""
        rb = self.co._robots[robot]
        pos = self._positions.get(robot) if self._positions is not None else None
        if pos is None:
            return float(rb.cum[-1] - rb.s) if len(rb.cum) else 0.0
        return route_left(rb.route, np.asarray(pos, float)[:2])

    def _conflicting(self, goal: np.ndarray) -> list[str]:
        if not self._claims:
            return []
        ids = list(self._claims)
        G = np.array([self._claims[r].goal for r in ids])
        d = np.hypot(G[:, 0] - goal[0], G[:, 1] - goal[1])
        return [ids[k] for k in np.flatnonzero(d < self.reach).tolist()]

    def _blockers(self, robot: str) -> list[str]:
        """The robots of a smaller key whose claims conflict with this one's, smallest first."""
        near = self._near.get(robot)
        if not near:
            return []
        k = self._claims[robot].key
        if k is None:
            return []
        return sorted((o for o in near if self._claims[o].key is not None and self._claims[o].key < k),
                      key=lambda o: self._claims[o].key)

    def _busy(self, robot: str) -> bool:
        """Another rule moves the robot now: stepping aside for a jam, or backing out of a passage."""
        co = self.co
        return bool((co.jams is not None and co.jams.aside(robot) is not None)
                    or co.intrusions.backing_out(robot))

    def _hold(self, rb: _Robot, pos: np.ndarray, t: float) -> PathChange | None:
        """Send ``rb`` (at ``pos``) to a wait spot near its goal; None (and counted) when none is free."""
        from planning.traffic.coordinator import PathChange
        from planning.traffic.passages import point_at

        blockers = self._blockers(rb.id)
        w = self._wait.get(rb.id)
        route, cum = rb.route, rb.cum
        L = float(cum[-1]) if len(cum) else 0.0
        s_pos = L - min(route_left(route, pos), L)
        s_cut = max(L - self.params.zone, s_pos)
        cut = point_at(route, cum, [s_cut])[0] if len(route) >= 2 else pos
        spot = w.spot if w is not None else self._spot(rb, pos, cut, blockers)
        if spot is None:
            self.no_spot += 1
            return None
        if w is None:
            self.holds += 1
            self._wait[rb.id] = _Wait(blockers[0], spot, t)
        if segments_clear(self.co.grid, pos, spot[None], self.co._blocked)[0]:
            path = np.vstack([pos, spot])
        else:
            mid = route[(cum > s_pos + 1e-9) & (cum < s_cut - 1e-9)]
            path = np.vstack([pos, *([mid] if len(mid) else []), cut, spot])
        keep = np.ones(len(path), bool)
        keep[1:] = np.hypot(*np.diff(path, axis=0).T) > 1e-6
        path = path[keep]
        rb.path, rb.hold = path, True
        return PathChange(rb.id, path, True)

    def _release(self, rb: _Robot, pos: np.ndarray, t: float) -> PathChange | None:
        """Send ``rb`` from its wait spot to its goal."""
        from planning.traffic.coordinator import PathChange

        w = self._wait.pop(rb.id)
        self.waited.append(max(t - w.t0, 0.0))
        if not (rb.hold and len(rb.path) and np.array_equal(rb.path[-1], w.spot)):
            return None       # another rule's path (a turn, a pocket): left as it is
        goal = np.asarray(rb.goal, float)
        if segments_clear(self.co.grid, pos, goal[None], self.co._blocked)[0]:
            path = np.vstack([pos, goal]) if np.hypot(*(goal - pos)) > 1e-6 else goal[None]
            rb.path, rb.hold = path, False
            return PathChange(rb.id, path, False)
        return self.co._repair(rb, pos, t)

    def _spot(self, rb: _Robot, pos: np.ndarray, cut: np.ndarray, blockers: list[str]) -> np.ndarray | None:
        """The nearest free wait spot (2,) [m] round ``rb``'s goal (see the module docstring), or None."""
        p, co = self.params, self.co
        g = co.grid
        goal = np.asarray(rb.goal, float)
        Q = goal + self._offs
        ij = g.world_to_cells(Q)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < g.width) & (ij[:, 1] >= 0) & (ij[:, 1] < g.height)
        i, j = np.where(ok, ij[:, 0], 0), np.where(ok, ij[:, 1], 0)
        ok &= g.distance_field()[j, i] >= rb.radius + p.wall_clearance
        ok &= self._passage_distance()[j, i] >= p.passage_distance
        avoid = [c.goal for r, c in self._claims.items() if r != rb.id]
        avoid += [w.spot for r, w in self._wait.items() if r != rb.id]
        for m, taken in co._slots.items():
            if taken:
                slots = co.pm.wait_slots(m)
                avoid += [slots[k] for k in taken.values() if k < len(slots)]
        keep = 2 * co.radius + p.gap
        if avoid and ok.any():
            A = np.asarray(avoid, float)
            d = np.hypot(Q[:, None, 0] - A[None, :, 0], Q[:, None, 1] - A[None, :, 1]).min(axis=1)
            ok &= d >= keep
        for b in blockers:
            ob = co._robots.get(b)
            if ob is not None and len(ob.route) >= 2 and ok.any():
                ok &= _dist_to_tail(Q, ob.route, ob.cum, p.tail) >= keep
        idx = np.flatnonzero(ok)
        if not len(idx):
            return None
        idx = idx[segments_clear(g, goal, Q[idx], co._blocked)]
        if not len(idx):
            return None
        from_cut = segments_clear(g, cut, Q[idx], co._blocked)
        from_pos = segments_clear(g, pos, Q[idx], co._blocked)
        idx = idx[from_cut | from_pos]
        if not len(idx):
            return None
        # the least detour on the way in (a queue ahead of the goal), nearer the goal first
        d_goal = np.hypot(*(Q[idx] - goal).T)
        k = idx[np.argmin(np.hypot(*(Q[idx] - cut).T) + 1.1 * d_goal)]
        return Q[k].copy()

    def _passage_distance(self) -> np.ndarray:
        """Distance [m] from each cell to the nearest passage cell (inf without passages); the jam rule's
        field when it has one."""
        if self._to_passage is None:
            jams = self.co.jams
            if jams is not None:
                self._to_passage = jams._to_passage
            else:
                label = self.co.pm.label
                self._to_passage = (ndimage.distance_transform_edt(label == 0) * self.co.grid.resolution
                                    if (label != 0).any() else np.full(label.shape, np.inf))
        return self._to_passage

    def summary(self) -> dict:
        """``goal_shared`` (conflicts met), ``goal_holds`` (robots sent to a wait spot), ``goal_no_spot``,
        ``goal_waited_s`` (each ended hold [s])."""
        return {"goal_shared": self.shared, "goal_holds": self.holds, "goal_no_spot": self.no_spot,
                "goal_waited_s": list(self.waited)}


def _dist_to_tail(Q: np.ndarray, route: np.ndarray, cum: np.ndarray, tail: float) -> np.ndarray:
    """Distance [m] from each point (N, 2) to the last ``tail`` metres of ``route`` (K, 2)."""
    from planning.traffic.passages import point_at

    s0 = max(float(cum[-1]) - tail, 0.0)
    line = np.vstack([point_at(route, cum, [s0]), route[cum > s0]])
    if len(line) == 1:
        return np.hypot(*(Q - line[0]).T)
    a, b = line[:-1], line[1:]
    e = b - a
    ee = np.einsum("ij,ij->i", e, e)
    f = np.einsum("nmj,mj->nm", Q[:, None, :] - a[None], e) / np.where(ee > 0, ee, 1.0)
    f = np.clip(f, 0.0, 1.0)
    q = a[None] + f[..., None] * e[None]
    return np.hypot(*(q - Q[:, None, :]).transpose(2, 0, 1)).min(axis=1)
