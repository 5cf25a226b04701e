"""Crowd jams on open floor: who steps aside for whom (issue 10).

Passages one robot wide are `planning.traffic.coordinator`'s business. On open floor the local
controller and the safety layer keep robots apart, but a dense crowd can still lock up: a robot boxed in
by robots parked at their goals, two groups nose to nose in a cross aisle, a robot pushed off its goal
by the safety layer and latched "reached" there. None of them is in a passage, so no turn is ever given;
the controller's own stuck replan (``ControllerParams.stuck_time``) plans around the still robots as
blocked discs and fails when they wall it in.

The rule here is PIBT's (Okumura et al., "Priority inheritance with backtracking for iterative multi-agent
path finding", Artificial Intelligence 310, 2022), lifted from grid steps to the continuous controller:

- **progress**: a robot makes progress when it gets ``progress`` (0.5 m) closer to its goal than it has
  been since its last progress, straight or along its route (`route_left`: a detour round a rack is
  progress, being pushed back is not); a robot more than ``parked_distance`` from its goal without
  progress for ``jam_time`` (6 s) is **jammed**;
- **priority**: a jammed robot's priority is the time since its last progress (so it rises while it is
  stuck and nobody starves: PIBT's rule of priorities that grow until the agent moves); a robot parked
  at its goal has the lowest priority (PIBT lets agents at their goals be pushed);
- **waits-for**: a jammed robot waits for the still robots (parked, or without progress for 2 s) whose
  discs touch the band its path sweeps over the next ``look_ahead`` (2 m), and for the robots in that
  band driving at it (``approach``, 0.1 m/s): on open floor the local controller of a robot met head-on
  by one driving its way can back away ahead of it for as long as the other keeps coming (measured:
  bundled warehouse, 60 robots, seed 1, r000 backed 5.6 m along an aisle ahead of r005 for 15 s, 35 s
  without progress, and r030 6 m ahead of r023: the two 30 s stalls of the 30-minute run; it moved, so
  it never counted as jammed while progress was "moved 1 m", and the robot pushing it, moving, never
  as a blocker);
- **stepping aside**: in order of priority, each jammed robot's lower-priority blockers that are free to
  move get a **pocket**: the point on rings 0.6-2.4 m around the blocker on the shortest way to its own
  goal (the drive there plus its route left from there, ``along_route``), with room for it
  (``wall_clearance`` beyond its radius from every wall), reachable in a straight line clear of walls,
  out of the jammed robot's band, clear of every other robot and of every other pocket, and not taking
  the blocker nearer the jammed robot. The blocker's controller path becomes (here, pocket) and it holds
  there (state ``waiting``, never "reached") until the jammed robot has gone by (past the spot the
  blocker stood on, along the way its band led, or ``pass_distance`` farther from the pocket than it
  was) or ``hold_time`` (6 s) is over; then it gets its route again,
  planned from where it is (a parked robot: back to its goal), and is not sent to another pocket for
  ``rest`` (30 s) unless it stands at its goal (``at_goal``) or stands still head-on in a cycle of two
  with the jammed robot (each among the other's blockers, ``cycle_rest``: PIBT's lower-priority agent of
  a conflict moves) and its last pocket was not held in vain for that very robot: a pocket costs the
  robot sent there time, and on open floor the rule must not cost more than it saves;
- **no pocket twice in vain**: a robot released at ``hold_time`` with the jammed robot still there is
  not sent aside for that robot again (for ``memory``, 60 s, or until that robot makes progress):
  stepping aside did not help, so the jam's other party goes first, inheriting the jammed robot's
  priority (PIBT's priority inheritance), and the jammed robot is the one asked to step aside if the
  two meet again (measured: narrow map, 60 robots, seed 1, r049 sent to a pocket for r040 at 301 s and
  again at 313 s, in a crowd between rack ends);
- a jammed robot **nobody** blocks (a controller local minimum, or a robot latched "reached" off its goal)
  gets its route re-planned from where it is, at most every ``jam_time``.

Robots queued or granted for a passage (the coordinator's turns), backing out of one or held beside a
goal another robot has, and robots within ``passage_distance`` (0.6 m) of a passage are never sent to a
pocket (one on its way to a wait point it has not asked for yet may be: `JamRule._movable`), and no
pocket lies that close to a passage: mouths and wait points stay the turn table's. Such robots may be the
jammed robot others step aside for. A robot that waits by design (it asked for its turn, it is in a
pocket, it backs out of a passage) is never jammed; one on its way to a wait point that has not asked
yet, or granted its passage and on its way to the wait point of a later one, can be, and is re-planned
like any when nobody blocks it (the coordinator's `_reroute` keeps the grant if the new route still
crosses that passage first, the same way); nobody within ``passage_distance`` of a passage is re-planned.
Pockets are checked against the static map and the robots, and, when the coordinator is given the
moving-obstacle tracks (`Coordinator.update`'s ``obstacles``), against the way each walker sweeps over
the next seconds (`planning.traffic.walkers`); the local controller still avoids them (its safety layer
filters every command, so a pocket never becomes a contact).

**Walkers** (with the tracks only): a robot a walker's way comes near (``WalkerParams.near``) is held up,
not jammed: its progress clock does not run while it is. A jammed robot whose band a walker's way
crosses, or one of whose blockers a walker holds up, is held up too: nobody is sent to a pocket for it
and its route is not re-planned (measured without the tracks: bundled warehouse, 60 robots, 8 walkers,
600 s, 3.7 times the pockets a second of the runs without walkers, 8 times the restarts, 41-47 % of the
pockets in vain; docs/obstacles.md).

Pure and single-threaded; `Coordinator.update` calls `JamRule.step` after its own turns, so the
simulator (`planning.traffic.sim`) and the node (`service.coordination`) run the same rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np
from scipy import ndimage

from planning.traffic.jam_tracks import ProgressTracks
from planning.traffic.walkers import WalkerParams, near_ways, to_ways, ways

if TYPE_CHECKING:
    from planning.traffic.coordinator import Coordinator, PathChange

__all__ = ["JamParams", "JamRule"]

#: `pocket_pick`'s ``cost`` for the nearest pocket first (no cost given: the distance from the blocker)
_NEAREST = np.zeros(0)


@dataclass(frozen=True)
class JamParams:
    """Parameters of the jam rule (distances [m], times [s]).

    Attributes
    ----------
    jam_time : float
        A robot without progress for this long is jammed (6 s: after the controller's parked-robot
        replan, 3 s, before its stuck replan, 10 s).
    still_time : float
        A robot without progress for this long (or parked) may be asked to step aside (2 s): moving
        robots clear the way by themselves.
    progress : float
        Progress: this much closer to the goal (0.5 m, the benchmark's), straight or along the route.
    parked_distance : float
        A robot within this distance of its goal is parked (0.5 m).
    look_ahead : float
        Length of the band a jammed robot's path sweeps that its blockers are looked for in (2 m).
    gap : float
        Blockers: discs closer than this to the band [m] (0.15).
    wall_clearance : float
        A pocket leaves this much beyond the robot's radius to every wall (0.15).
    pocket_radii : tuple of float
        Rings searched for a pocket around a blocker (0.6 .. 2.4 m, 16 directions each).
    pass_distance : float
        The jammed robot has gone by when it is this much farther from the pocket than when the
        pocket was given (1.0), or out of sight of it: the blocker returns to its route.
    hold_time : float
        Longest hold in a pocket (6 s; 12 s held robots that stepped aside in vain twice as long: with 6
        s and ``rest`` the bundled warehouse, 60 robots, 600 s, went 78.3 / 79.2 -> 80.8 / 79.5 tasks/min,
        seeds 1 / 2, against 78.9 / 79.1 without coordination; docs/traffic-rounds.md).
    passage_distance : float
        Robots closer than this to a passage (its narrow cells) are neither sent to a pocket nor
        re-planned, and no pocket is this close to one (0.6; 1.0 left robots near a mouth boxed in:
        narrow-aisle one-shot 99/100, or 100/100 in 160 s; 100/100 in 111 s with 0.6): mouths and wait
        points are the turn table's (`planning.traffic.coordinator`).
    period : float
        The rule runs at most this often (0.5 s); the coordinator's update may run every tick.
    restart : bool
        Re-plan the route of a jammed robot nobody blocks (True).
    approach : float
        A moving robot in a jammed robot's band that comes at it at least this fast [m/s] (0.1) blocks
        it like a still one (it pushes it back: see the module docstring).
    memory : float
        A robot released from its pocket at ``hold_time`` with the jammed robot still not gone by is not
        sent to a pocket for that robot again for this long [s] (60), unless the jammed robot made
        progress since: it goes first instead (it inherits the jammed robot's priority). Without it the
        same robot was sent aside and released every 13 s for as long as the other stayed jammed.
    at_goal : float
        A robot this near its goal [m] (0.15: the controller's arrival tolerance, 0.1, and a margin) is at
        it: the only one sent to another pocket before its ``rest``. One farther but within
        ``parked_distance`` is parked (lowest priority, never jammed) but still arriving: in a lifelong
        fleet every robot that arrives gets its next task at once, so the robots parked on open floor are
        all arriving ones (measured: bundled warehouse, 60 robots, 30 min, seed 2, r009 short of its goal
        at a crossing, sent to pockets for r010, r020 and r030 at 893.5, 903.5 and 914.5 s: 49 s without a
        task).
    rest : float
        A robot back from a pocket is not sent to another one for this long [s] (30) unless it is at its
        goal (``at_goal``): each pocket costs the robot sent there its drive and its hold, and its progress
        clock restarts on release, so it had the lowest priority again and was the first sent aside for
        the next jammed robot (bundled warehouse, 60 robots, 600 s: robots sent 4-7 times, 12 of 90
        pockets within 40 s of the same robot's previous one).
    along_route : bool
        Of a blocker's admissible pockets take the one on the shortest way to its own goal (the drive
        there plus its route left from there, `route_left`) rather than the nearest (True): a pocket
        behind it along its route costs it the way back, one beside or ahead of it little or nothing
        (PIBT's pushed agent takes its best free neighbour by its own distance to its goal). Measured:
        bundled warehouse, 60 robots, 600 s, seeds 1-6, per-robot goal streams: a task in which its robot
        was sent to a pocket took 4.7-7.7 s longer than the same task without coordination with the
        nearest pocket; 467.5 tasks/min summed (1 robot with a 30 s window) against 463.8 (5) with the
        nearest pocket and 467.1 (10) without coordination (docs/traffic-rounds.md, whfloor3).
    cycle_rest : bool
        ``rest`` does not apply to a still blocker (``still_time`` without progress) that the jammed robot
        blocks in turn, head-on (it is one of the blocker's own blockers and each is ahead of the other
        along its own route: a cycle of two), True. Such a robot loses
        nothing to a pocket, and with both robots back from a pocket neither could be moved: bundled
        warehouse, 60 robots, 30 min, seed 4, r001 and r031 nose to nose 10 s (312-322 s) with the rule
        inert, the run's two 30 s windows (`tests/planning/traffic/test_open_floor_cycles.py`). Never for
        the robot the blocker's last pocket was held in vain for, whatever that robot's progress since (no
        pocket twice in vain: its own pocket drive is progress and clears ``memory``'s record; the
        narrow one-shot scene of `tests/planning/traffic/test_jam_stalls.py`).
    """

    jam_time: float = 6.0
    still_time: float = 2.0
    progress: float = 0.5
    parked_distance: float = 0.5
    look_ahead: float = 2.0
    gap: float = 0.15
    wall_clearance: float = 0.15
    pocket_radii: tuple[float, ...] = (0.6, 0.9, 1.2, 1.6, 2.0, 2.4)
    pass_distance: float = 1.0
    hold_time: float = 6.0
    passage_distance: float = 0.6
    period: float = 0.5
    restart: bool = True
    approach: float = 0.1
    memory: float = 60.0
    rest: float = 30.0
    at_goal: float = 0.15
    walkers: WalkerParams = WalkerParams()
    along_route: bool = True
    cycle_rest: bool = True


@dataclass
class _Aside:
    """A robot sent to a pocket for ``for_robot``."""

    for_robot: str
    pocket: np.ndarray
    d0: float          # the jammed robot's distance to the pocket when it was given [m]
    t0: float
    parked: bool
    spot: np.ndarray | None = None   # where the robot stood [m] ...
    way: np.ndarray | None = None    # ... and the unit direction of the jammed robot's band then


class JamRule:
    """PIBT-style jam resolution on open floor for one coordinator's fleet (see the module docstring).

    Parameters
    ----------
    co : Coordinator
        The coordinator whose robots (routes, goals, holds) the rule reads and changes.
    params : JamParams, optional
    """

    def __init__(self, co: Coordinator, params: JamParams | None = None) -> None:
        self.co = co
        self.params = params or JamParams()
        self._track = ProgressTracks()
        self._aside: dict[str, _Aside] = {}
        self._t_last = -np.inf
        # this step's robots, their track slots and positions at the previous step (approach test)
        self._stepped: tuple = ([], np.zeros(0, np.int64), np.zeros((0, 2)))
        self._routes_key: tuple = ()   # what the tracks' routes were last checked at (`_progress_of`)
        # robot -> (the jammed robot it stepped aside for in vain, when released): it goes first now
        self._went: dict[str, tuple[str, float]] = {}
        self._back: dict[str, float] = {}   # robot -> when it last came back from a pocket [s] (``rest``)
        self._vain: dict[str, str] = {}     # robot -> whom its last pocket was in vain for (``cycle_rest``)
        label = co.pm.label
        # distance [m] from each cell to the nearest passage cell (inf on a map without passages)
        self._to_passage = (ndimage.distance_transform_edt(label == 0) * co.grid.resolution
                            if (label != 0).any() else np.full(label.shape, np.inf))
        self.asides = 0      # pockets given (counted for the benchmarks)
        self.restarts = 0    # routes re-planned for jammed robots nobody blocked
        self.released = 0    # robots sent back from a pocket once the jammed robot went by
        self.in_vain = 0     # robots sent back at ``hold_time`` with the jammed robot still there
        self.walker_held = 0  # jammed robots left alone because a walker held them or their blocker up
        self._ways: tuple[np.ndarray, np.ndarray] | None = None   # this step's walker ways (None: no tracks)
        self._dt = 0.0       # time since the rule's previous step [s]

    def aside(self, robot: str) -> str | None:
        """The robot ``robot`` is stepping aside for, or None."""
        a = self._aside.get(robot)
        return a.for_robot if a is not None else None

    def forget(self, robot: str) -> None:
        """Drop a robot's progress and pocket (it got a new goal or left)."""
        self._track.pop(robot, None)
        self._aside.pop(robot, None)
        self._went.pop(robot, None)
        self._back.pop(robot, None)
        self._vain.pop(robot, None)
        for rid in [r for r, (k, _t) in self._went.items() if k == robot]:
            self._went.pop(rid, None)

    # ------------------------------------------------------------------ the step
    def step(self, t: float, positions: dict[str, np.ndarray]) -> list[PathChange]:
        """Advance to time ``t`` [s] given the positions (id -> (x, y) [m]); returns the paths changed."""
        robots = self.co._robots
        p = self.params
        if t - self._t_last < p.period:
            return []
        self._dt = t - self._t_last if math.isfinite(self._t_last) else 0.0
        self._t_last = t
        obs = self.co.obstacles
        self._ways = ways(obs, p.walkers) if obs is not None and len(obs) else None
        for rid in [r for r in self._track if r not in robots]:
            self.forget(rid)
        from planning.traffic._kernels import goal_progress
        ids, P, D, L = goal_progress(self.co, positions)   # every robot at once
        self._progress_of(t, ids, P, D, L, self._near_walker(ids, P))
        changes = self._release(t, positions)
        changes += self._resolve(t, positions)
        return changes

    # ------------------------------------------------------------------ internals
    def _progress_of(self, t: float, ids: list[str], P: np.ndarray, D: list[float], L: list[float],
                     held: np.ndarray | None) -> None:
        """Measure the progress of robots ``ids`` at ``P`` (N, 2) [m] (straight distances ``D`` and route
        lengths ``L`` to their goals [m]) on their tracks, at once on the arrays (`ProgressTracks`): a robot
        without a track, or whose goal is not its track's (a new goal: `Coordinator.set_goal`; pockets and
        replans keep it), starts one (progress starts over, its pocket is dropped); a re-planned route is
        measured from here on; a robot ``progress`` nearer its goal (straight or along its route) than its
        best since its last progress has made progress now; else a robot a walker holds up (``held``) has
        its clock stand still. Keeps each robot's position at the previous step (``_stepped``: motion,
        who approaches) and the tracks' slots."""
        from planning.traffic._kernels import jam_rows, track_progress
        T, co, p = self._track, self.co, self.params
        ks = T.rows(ids)
        # re-planned (or new) routes: measured on this route from here on. A route changes only with
        # ``route_epoch`` (`Coordinator._set_route`) or a new robot record (``version``), a track's with
        # `ProgressTracks.pop`: the check is skipped while none of them changed since the last one
        key = (co.version, co.route_epoch, ids, len(T.ids), T.popped)
        if key != self._routes_key:
            self._routes_key = key
            routes, robots, left = T.route, co._robots, T.left
            for k, (j, rid) in enumerate(zip(ks.tolist(), ids, strict=True)):
                route = robots[rid].route
                if routes[j] is not route:
                    routes[j] = route
                    left[j] = L[k]
        G = jam_rows(co, ids)[0]
        prev, new = np.empty((len(ids), 2)), np.empty(len(ids), np.bool_)
        if track_progress(ks, T.has, T.goal, T.best, T.left, T.t, T.held, T.t_restart, T.ref, T.last, G,
                          P if P.flags.c_contiguous else np.ascontiguousarray(P), np.asarray(D, np.float64),
                          np.asarray(L, np.float64), held if held is not None else new, held is not None,
                          float(t), float(self._dt), float(p.progress), prev, new):
            for k in np.flatnonzero(new).tolist():
                self._aside.pop(ids[k], None)     # a new track: its pocket is dropped
        self._stepped = (ids, ks, prev)

    def _may_jam(self, rid: str) -> bool:
        """A robot may be jammed unless it waits by design: queued for a turn (it asked), in a pocket,
        backing out of a passage or holding beside its mouth afterwards. A robot whose path ends at a
        wait point but that has not asked for its turn yet (more than ``grant_distance`` from the mouth)
        is on its way there, and one granted its passage whose path ends at the wait point of a later one
        is on its way too: both may be jammed like any (measured: narrow map, 60 robots, seed 2, r040
        with a hold path for aisle 17, not yet asking, pushed back 3 m along the cross aisle by robots
        coming the other way, 38 s without progress, never jammed; seed 1, r011, granted aisle 38, pushed
        off its mouth round the rack to the other mouth: 34 s)."""
        rb = self.co._robots[rid]
        return not (rb.t_req is not None or rid in self._aside or self.co.intrusions.backing_out(rid)
                    or self.co.goals.waiting_for(rid) is not None)   # beside a goal another robot has

    def _movable(self, rid: str) -> bool:
        """A robot may be sent to a pocket unless it holds or asked for a turn, is in a pocket, backs out
        of a passage or holds beside a goal another robot has. A robot whose path ends at the wait point
        of a passage it has not asked for yet (a hold path, no request) is on its way there and may be
        moved like any, as it may be jammed (`_may_jam`) (measured: narrow map, 60 robots, 30 min, seed 3,
        main 61568ec, r009 on its way to a wait point of aisle 36 and r043 nose to nose 0.55 m apart on
        open floor for 36 s: r043 jammed, r009 never moved)."""
        rb = self.co._robots[rid]
        if rb.granted or rb.t_req is not None or rid in self._aside:
            return False
        return not rb.hold or not (self.co.intrusions.backing_out(rid)
                                   or self.co.goals.waiting_for(rid) is not None)

    def _off_passages(self, pts: np.ndarray) -> np.ndarray:
        """(N,) bool: points at least ``passage_distance`` from every passage (off the map: False)."""
        from planning.traffic._kernels import off_passages  # compiled, the same cells and test
        g, q = self.co.grid, np.ascontiguousarray(pts, np.float64).reshape(-1, 2)
        return off_passages(self._to_passage, float(g.origin[0]), float(g.origin[1]), float(g.resolution), q,
                            self.params.passage_distance)

    def _near_walker(self, ids: list[str], P: np.ndarray, R: np.ndarray | None = None) -> np.ndarray | None:
        """(N,) bool: robots ``ids`` at ``P`` (N, 2) [m] a walker's way comes near (`walkers.near_ways`);
        None without tracks."""
        if self._ways is None:
            return None
        if R is None:
            from planning.traffic._kernels import jam_rows
            R = jam_rows(self.co, ids)[1]
        return near_ways(P, R, *self._ways, self.params.walkers.near)

    def _parked(self, rid: str, pos: np.ndarray) -> bool:
        rb = self.co._robots[rid]
        return bool(np.hypot(*(pos - rb.goal)) <= self.params.parked_distance)

    def _release(self, t: float, positions) -> list[PathChange]:
        """Send robots back from their pockets once the robot they made room for has gone by."""
        p = self.params
        out = []
        for rid, a in list(self._aside.items()):
            rb = self.co._robots.get(rid)
            if rb is None or rid not in positions:
                self._aside.pop(rid, None)
                continue
            if not rb.hold or rb.granted or rb.t_req is not None:
                self._aside.pop(rid, None)   # the coordinator took it over (a turn): its path rules
                continue
            other = positions.get(a.for_robot)
            gone = other is None or a.for_robot not in self.co._robots
            if not gone:
                q = np.asarray(other, float)[:2]
                d = float(np.hypot(*(q - a.pocket)))
                # farther from the pocket, or past the spot the robot made room on (a pocket beside the
                # jammed robot's way is nearest to it as it drives by: measured, bundled warehouse, 60
                # robots, 30 min, seed 2, 198 of 295 pockets held to ``hold_time``, and in 184 of them
                # the jammed robot had made progress, 2.0 m driven at the median)
                gone = d >= a.d0 + p.pass_distance or (
                    a.way is not None and float(np.dot(q - a.spot, a.way)) >= 2 * self.co.radius + p.gap)
            if gone or t - a.t0 >= p.hold_time:
                self._aside.pop(rid, None)
                self._back[rid] = t
                self.released += gone
                self.in_vain += not gone
                if not gone:
                    self._went[rid] = (a.for_robot, t)   # in vain: not sent aside for it again (`_resolve`)
                    self._vain[rid] = a.for_robot
                else:
                    self._vain.pop(rid, None)
                pos = np.asarray(positions[rid], float)[:2]
                ch = self._replan(rid, pos, t)
                if ch is not None:
                    out.append(ch)
                    tr = self._track.get(rid)
                    if tr is not None:
                        tr.ref, tr.t, tr.held = pos, t, 0.0
        return out

    def _replan(self, rid: str, pos: np.ndarray, t: float) -> PathChange | None:
        """The robot's route from ``pos`` to its goal (with the controller's clearance if it fits)."""
        return self.co._repair(self.co._robots[rid], pos, t)

    def _resolve(self, t: float, positions) -> list[PathChange]:
        from planning.traffic._kernels import jam_blockers, jam_rows
        p = self.params
        co = self.co
        ids = [rid for rid in co._robots if rid in positions]
        if len(ids) == 0:
            return []
        s_ids, ks, last = self._stepped     # (`step` measured these robots just before)
        if ids != s_ids:
            ks, last = self._track.rows(ids), None
        idle = t - self._track.t[ks] - self._track.held[ks]
        if not (idle >= p.jam_time).any():   # nobody's clock at the threshold: nobody jammed
            return []
        P = co.points(positions, ids).copy()
        G, R = jam_rows(co, ids)             # goals and radii (kept while the robots are the same)
        to_goal = np.hypot(P[:, 0] - G[:, 0], P[:, 1] - G[:, 1])
        parked = to_goal <= p.parked_distance   # `_parked`, at once
        at_goal = to_goal <= p.at_goal          # parked and arrived: may be moved again before ``rest``
        jammed = (~parked) & (idle >= p.jam_time)
        maybe = np.flatnonzero(jammed)       # `_may_jam` only where it can matter
        jammed[maybe] = [self._may_jam(ids[k]) for k in maybe.tolist()]
        if not jammed.any():
            return []
        still = parked | (idle >= p.still_time)
        held = self._near_walker(ids, P, R)
        # motion since the rule's previous step [m]: a robot driving at a jammed one pushes it back
        step = P - last if last is not None else np.zeros_like(P)   # no previous step: no motion
        free = self._off_passages(P)
        prio = np.where(parked, -1.0, idle)
        row = {r: k for k, r in enumerate(ids)}
        went = {}                     # robot row -> the row of the jammed robot it stepped aside for in vain
        for rid, (other, t_went) in list(self._went.items()):
            tr = self._track.get(other)
            if t - t_went > p.memory or tr is None or tr.t > t_went or rid not in row or other not in row:
                self._went.pop(rid, None)   # forgotten, or the jammed robot got on since: free to move
                continue
            went[row[rid]] = row[other]
        for b, k in went.items():     # the jam's other party goes first: it inherits the priority (a
            if not parked[b]:         # parked one just stays where it is)
                prio[b] = max(prio[b], prio[k] + 1.0)
        changes: list[PathChange] = []
        taken: list[np.ndarray] = [a.pocket for a in self._aside.values()]
        order = sorted(np.flatnonzero(jammed), key=lambda k: (-prio[k], ids[k]))
        moved: set[int] = set()
        for k in order:
            if k in moved:
                continue
            band = self._band(ids[k], P[k])
            # near the band, and still or driving at robot k (`_kernels.jam_blockers`: one compiled pass)
            blockers = jam_blockers(P, R, step, still, band, k, p.gap, p.approach * p.period)
            if held is not None and (held[k] or held[blockers].any()
                                     or to_ways(band, *self._ways) < R[k] + p.gap):
                if not held[k]:          # its clock was stopped in `step` when a walker is near it
                    self._track[ids[k]].held += self._dt
                self.walker_held += 1
                continue
            if len(blockers) == 0:
                tr = self._track[ids[k]]
                if p.restart and free[k] and t - tr.t_restart >= p.jam_time:
                    tr.t_restart = t
                    ch = self._replan(ids[k], P[k], t)
                    if ch is not None:
                        self.restarts += 1
                        changes.append(ch)
                continue
            for b in sorted(blockers, key=lambda b: np.hypot(*(P[b] - P[k]))):
                if (b in moved or prio[b] >= prio[k] or went.get(b) == k or not free[b]
                        or not self._movable(ids[b])):
                    continue
                if (not at_goal[b] and t - self._back.get(ids[b], -np.inf) < p.rest
                        and not (p.cycle_rest and still[b] and self._vain.get(ids[b]) != ids[k]
                                 and self._blocks(ids, k, b, P, R, step, still))):
                    continue
                q = self._pocket(b, k, P, R, band, taken, co._robots[ids[b]].route)
                if q is None:
                    continue
                taken.append(q)
                moved.add(b)
                changes.append(self._send(ids[b], ids[k], P[b], q, P[k], t, bool(parked[b]), band))
        return changes

    def _blocks(self, ids: list[str], k: int, b: int, P: np.ndarray, R: np.ndarray, step: np.ndarray,
                still: np.ndarray) -> bool:
        """Robot row ``k`` is one of robot row ``b``'s blockers (`_resolve`'s test from ``b``'s side: near
        the band of ``b``'s own path, and still or driving at it): with ``b`` among ``k``'s blockers the
        two stand in each other's way, a cycle of two."""
        from planning.traffic._kernels import jam_blockers
        band = self._band(ids[b], P[b])
        p = self.params
        if not (jam_blockers(P, R, step, still, band, b, p.gap, p.approach * p.period) == k).any():
            return False
        # head-on: each ahead of the other along its own route (touching discs are always in each other's
        # band, which starts at the robot)
        wk, wb = self._way(ids[k], P[k]), self._way(ids[b], P[b])
        return bool(np.dot(P[b] - P[k], wk) > 0.0 and np.dot(P[k] - P[b], wb) > 0.0)

    def _way(self, rid: str, pos: np.ndarray) -> np.ndarray:
        """Unit direction of the segment of the robot's route nearest ``pos`` [m] (zero for a route of one
        point)."""
        wp = np.asarray(self.co._robots[rid].route, float).reshape(-1, 2)
        if len(wp) < 2:
            return np.zeros(2)
        a, e = wp[:-1], np.diff(wp, axis=0)
        ee = np.einsum("ij,ij->i", e, e)
        f = np.clip(np.einsum("ij,ij->i", pos - a, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        j = int(np.argmin(np.hypot(*(a + f[:, None] * e - pos).T)))
        n = float(np.hypot(*e[j]))
        return e[j] / n if n > 1e-9 else np.zeros(2)

    def _band(self, rid: str, pos: np.ndarray) -> np.ndarray:
        """The first ``look_ahead`` metres of the robot's controller path from ``pos`` (M, 2) [m]."""
        from planning.traffic._kernels import jam_band  # compiled, the same float operations
        rb = self.co._robots[rid]
        path = rb.path if len(rb.path) >= 2 else rb.route
        return jam_band(np.ascontiguousarray(path, np.float64).reshape(-1, 2), float(pos[0]), float(pos[1]),
                        self.params.look_ahead)

    def _pocket(self, b: int, k: int, P: np.ndarray, R: np.ndarray, band: np.ndarray,
                taken: list[np.ndarray], route: np.ndarray | None = None) -> np.ndarray | None:
        """The admissible pocket for robot row ``b`` out of the way of robot row ``k``: on the shortest way
        along ``route`` (the blocker's, (K, 2) [m]) to its goal (``along_route``), else the nearest; None if
        there is none."""
        from planning.traffic._kernels import (  # one compiled call each, the same tests
            _route_left_rows,
            pocket_offsets,
            pocket_pick,
        )
        p, co = self.params, self.co
        g = co.grid
        offs = pocket_offsets(tuple(p.pocket_radii))
        if self._ways is not None:        # the walkers' ways as discs to keep clear of, like robots'
            P, R = np.vstack([P, self._ways[0]]), np.concatenate([R, self._ways[1]])
        cost = _NEAREST
        if p.along_route and route is not None and len(route):
            # the way to its goal through each candidate: the drive there plus the route left from there
            rt = np.ascontiguousarray(route, np.float64).reshape(-1, 2)
            n = len(offs)
            left = _route_left_rows(rt, np.zeros(n, np.int64), np.full(n, len(rt), np.int64), P[b] + offs)
            cost = np.hypot(offs[:, 0], offs[:, 1]) + left
        j = pocket_pick(offs, P, R, b, k, band, np.asarray(taken, np.float64).reshape(-1, 2),
                        g.distance_field(), self._to_passage, np.ascontiguousarray(co._blocked),
                        float(g.origin[0]), float(g.origin[1]), float(g.resolution), p.wall_clearance,
                        p.passage_distance, p.gap, cost)
        return None if j < 0 else P[b] + offs[j]

    def _send(self, rid: str, for_robot: str, pos: np.ndarray, q: np.ndarray, p_for: np.ndarray, t: float,
              parked: bool, band: np.ndarray | None = None) -> PathChange:
        """Send robot ``rid`` (at ``pos``) to pocket ``q`` for ``for_robot`` (at ``p_for``, its band
        ``band`` (M, 2) [m]: the way it goes, for the test of `_release`)."""
        from planning.traffic.coordinator import PathChange

        rb = self.co._robots[rid]
        path = np.vstack([pos, q])
        rb.path, rb.hold = path, True
        way = None
        if band is not None and len(band) >= 2:
            e = np.asarray(band[-1], float) - np.asarray(band[0], float)
            n = float(np.hypot(*e))
            way = e / n if n > 1e-9 else None
        self._aside[rid] = _Aside(for_robot, q.copy(), float(np.hypot(*(p_for - q))), t, parked,
                                  np.asarray(pos, float).copy(), way)
        self.asides += 1
        return PathChange(rid, path, True)


def _dist_to_polyline(pts: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance [m] from each point (N, 2) to the polyline (M, 2) (a point if M = 1)."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    line = np.asarray(line, float).reshape(-1, 2)
    if len(line) == 1:
        return np.hypot(*(pts - line[0]).T)
    a, b = line[:-1], line[1:]
    e = b - a
    ee = np.einsum("ij,ij->i", e, e)
    f = np.einsum("nmj,mj->nm", pts[:, None, :] - a[None], e) / np.where(ee > 0, ee, 1.0)
    f = np.clip(f, 0.0, 1.0)
    q = a[None] + f[..., None] * e[None]
    return np.hypot(*(q - pts[:, None, :]).transpose(2, 0, 1)).min(axis=1)


def route_left(route: np.ndarray, pos: np.ndarray) -> float:
    """Length [m] of ``route`` (K, 2) [m] from the point on it nearest ``pos`` (2,) [m] to its end; the
    straight distance to its end for a route of one point, inf for an empty one."""
    route = np.ascontiguousarray(route, dtype=np.float64).reshape(-1, 2)
    if len(route) == 0:
        return float("inf")
    p = np.asarray(pos, dtype=np.float64)
    return float(_route_left(route, float(p[0]), float(p[1])))


@numba.njit(cache=True, nogil=True)
def _route_left(route, px, py):  # pragma: no cover - compiled
    """`route_left`'s kernel: the nearest point of the polyline, then the length from it to the end."""
    k = route.shape[0]
    if k == 1:
        return math.hypot(px - route[0, 0], py - route[0, 1])
    best, best_j, best_f = math.inf, 0, 0.0
    for j in range(k - 1):
        ax, ay = route[j, 0], route[j, 1]
        ex, ey = route[j + 1, 0] - ax, route[j + 1, 1] - ay
        ss = ex * ex + ey * ey
        f = ((px - ax) * ex + (py - ay) * ey) / ss if ss > 0.0 else 0.0
        f = min(max(f, 0.0), 1.0)
        d = math.hypot(ax + f * ex - px, ay + f * ey - py)
        if d < best:
            best, best_j, best_f = d, j, f
    left = math.hypot(route[best_j + 1, 0] - route[best_j, 0], route[best_j + 1, 1] - route[best_j, 1]) * (
        1.0 - best_f)
    for j in range(best_j + 1, k - 1):
        left += math.hypot(route[j + 1, 0] - route[j, 0], route[j + 1, 1] - route[j, 1])
    return left
