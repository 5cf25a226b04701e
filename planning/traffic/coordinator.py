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
  the reservation table predicts (time-dependent costs) and the time crowds on the open floor add
  (`planning.traffic.routing.CrowdField`, rebuilt from the positions every second; a new goal is priced
  against crowds even without a passage ahead), and takes it when it saves ``reroute_gain``;
- repair: a granted robot that falls behind its timed plan by ``late_slack`` before entering, while
  another robot waits, loses its grant and requests again (behind the waiting one), unless it is already
  at the entry; a robot pushed more than ``off_route`` off its route is given a new route (planned from
  where it is); a controller replan or a new goal replaces the route and its reservations, but a
  controller replan of a hold path that goes through a passage the robot does not hold is refused;
- safety net: a robot whose centre is inside a passage it holds no grant for (pushed in by the local
  layer, or driven there by its controller) counts as a holder going every way until it is out, so
  nobody is granted that passage against it; `planning.traffic.intrusions` then reserves the passage
  for it (robots granted it outside are held at their mouths) or, when a robot holding it is inside,
  backs it out beside the mouth; `planning.traffic.lanes` clears the lane in front of a mouth in use of
  robots parked or stopped there.

`Coordinator.timed_plan` gives each robot's plan with times (``(x, y, t)``, the caller's clock) for
viewers (``TimedPlan`` on ``lodestar/plan/{robot}``). Pure and single-threaded: the simulator drives it
in simulated time, the node from one worker thread (`service.coordination`).

Modules: this one holds the robots' records, the public API and the periodic update;
`planning.traffic.turns` the reservation table (requests, grants, releases, predicted waits),
`planning.traffic.hold_paths` the controller paths (hold paths to wait points, timed plans),
`planning.traffic.repairs` route tracking, repairs and rerouting; `planning.traffic.intrusions`,
`planning.traffic.lanes` and `planning.traffic.jams` the rules for robots inside a passage without a
turn, for robots in the lane in front of a mouth in use and for crowd jams;
`planning.traffic.goals` goal reservation (one robot per goal, the others wait beside it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.grid import OccupancyGrid
from planning.traffic._kernels import Packed, pack, project_many, project_rows
from planning.traffic.hold_paths import HoldPaths, PathChange
from planning.traffic.passages import Crossing, PassageMap, passage_map
from planning.traffic.repairs import Repairs
from planning.traffic.routing import CrowdField, Router
from planning.traffic.turns import NO_LABELS, NO_POINTS, TurnTable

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
    relook_on_delay : bool
        A robot that kept its route at a look for a quicker way looks again (every ``reroute_period``)
        only once the delay on that route, its waits and crowd time beyond driving it, has grown since
        (default off: a look every period while the delay exceeds ``reroute_gain``; on, 39 of the 195
        searches of the narrow-100 one-shot are skipped, but the 30-minute narrow run of seed 2 had two
        robots with a 30 s window where it had none: docs/traffic-rounds.md, "Coordination CPU of the narrow
        one-shot, seventh pass").
    crowd_weight : float
        Crowds on the open floor cost time in routing (`planning.traffic.routing.CrowdField`): a crowd of
        rho robots/m^2 multiplies driving time by 1 + crowd_weight x rho [m^2] (2.0; 0: off).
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
    relook_on_delay: bool = False
    crowd_weight: float = 2.0
    follow_window: float = 0.0


@dataclass(slots=True)    # slots: compact records, quicker attribute access (the update reads them all)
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
    look: tuple = ()           # (route, its delay [s]) at its last search for a quicker way (`_quicker`)

    @property
    def pending(self) -> Crossing | None:
        return self.crossings[self.nxt] if self.nxt < len(self.crossings) else None


class _Rows:
    """Row ``k`` of ``xy[rows]`` on demand (a copy), without gathering every row: `Coordinator.update`
    reads a robot's point only when it acts on it."""

    __slots__ = ("xy", "rows")

    def __init__(self, xy: np.ndarray, rows: np.ndarray) -> None:
        self.xy, self.rows = xy, rows

    def __getitem__(self, k: int) -> np.ndarray:
        return self.xy[self.rows[k]].copy()


class Coordinator(TurnTable, HoldPaths, Repairs):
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
        self._intruders_kept: tuple = ()       # its copy as `_track_intruders` left it, and the key of that
        self._labels: dict[str, int] = {}      # robot -> passage its centre is in (0: none), this update
        self._points: tuple = ({}, {}, np.zeros((0, 2)))   # this update's positions as an array
        self._lab_arr = np.zeros(0, np.int64)              # and their passage ids (`_labels`, as rows)
        self._packed = Packed()                            # the routes projected on, kept between updates
        self._rows = np.arange(0)                          # 0 .. n - 1 for `project_many`
        self._row_ids: list[str] | None = None             # the robots of the rows of ``_points``, and
        self._row: dict[str, int] = {}                     # robot -> row (kept while the robots are)
        self._row_src: tuple = ()                          # (positions' ids, version) ``_row_ids`` is of
        self._lab_keys: list[str] | None = None            # the row ids ``_lab_dict`` has (`_labels`)
        self._lab_dict: dict[str, int] = {}
        self._lab_list: list[int] | None = None            # the labels ``_lab_dict`` holds, in row order
        self.version = 0                                   # +1 whenever a robot is added or removed
        self.epoch = 0                                     # +1 whenever a route or its next crossing changes
        self.route_epoch = 0                               # +1 whenever a route changes
        self.holders_epoch = 0                             # +1 whenever ``_holders`` changes (turns.py)
        self._holder_entries: tuple = (-1, [])             # its entries at an epoch (`holder_entries`)
        self._ahead_key: tuple = ()                        # (version, epoch) of ``_ahead``
        self._ahead: list[_Robot] = []                     # the robots with a passage ahead, in order
        self._todo_key: tuple = ()                         # the key of `_todo_rows`' lists, and they
        self._todo_val: tuple = ()
        self._todo_more: tuple = ()                        # (speeds, any route of < 2 points) of them
        self._todo_off_key: tuple = ()                     # and their slices of `routes_packed`
        self._todo_off: tuple = ()
        self._allp_key: tuple = ()                         # (version, route_epoch) of `routes_packed`
        self._allp: tuple = ()
        self._progress_off: tuple = ()                     # the jam rule's robots' slices of `routes_packed`
        self._progress: tuple = ()                         # the jam rule's robots and goals (`goal_progress`)
        self._blocked = grid.inflated(self.radius)
        r = self.radius
        self.back_off = self.params.back_off if self.params.back_off is not None else r + 0.3
        self.clear_distance = (self.params.clear_distance if self.params.clear_distance is not None
                               else 2 * r + 0.1)
        self._mouths: dict[int, list[int]] = {}
        for m, p in self.pm.mouth_passage.items():
            self._mouths.setdefault(p, []).append(m)
        self.router = Router(self.pm, self.params.path_clearance) if self.pm.passages else None
        self.crowd = (CrowdField(self.pm, self.params.crowd_weight)
                      if self.router is not None and self.params.crowd_weight > 0 else None)
        area = np.bincount(self.pm.label.ravel()) * grid.resolution ** 2
        self._length = {p: float(area[p]) / (2 * r) for p in self.pm.passages}   # rough length [m]
        self.reroutes = 0   # routes replaced by a quicker way round a busy passage
        self.refused = 0    # controller re-plans refused as detours (`Repairs._detour`)
        self.obstacles: Any = None   # this update's moving-obstacle tracks (`update`; None: none)
        from planning.traffic.goals import GoalRule
        from planning.traffic.intrusions import IntrusionRule
        from planning.traffic.jams import JamRule
        from planning.traffic.lanes import LaneRule
        self.jams: JamRule | None = JamRule(self)   # crowd jams on open floor (PIBT's rule; None: off)
        self.intrusions = IntrusionRule(self)       # robots inside a passage without a turn
        self.lanes = LaneRule(self, self.intrusions)   # robots in front of a mouth in use step aside
        self.goals = GoalRule(self)                 # one robot per goal, the others wait beside it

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
        self.version += 1
        self._set_route(rb, wp)
        c = rb.pending
        if c is not None and c.mouth_in == 0 and self._free_inside(rb, c):
            self._grant(rb, t)
        self._request_if_near(rb, t)
        self._serve(t)
        self._dirty.discard(robot)
        start = wp[0] if len(wp) else np.zeros(2)
        ch = self._quicker(rb, start, t) or self._change(rb, start, force=True)
        return self.goals.claim(rb, t, start) or ch    # its wait spot when another robot has its goal

    def remove(self, robot: str) -> None:
        """Forget a robot and free whatever it held or asked for."""
        rb = self._robots.pop(robot, None)
        self.version += 1
        self._dirty.discard(robot)
        self.intrusions.forget(robot)
        self.lanes.forget(robot)
        self.goals.forget(robot)
        if rb is None:
            return
        self._drop(rb)

    # ------------------------------------------------------------------ the periodic update
    def update(self, t: float, positions: dict[str, np.ndarray], obstacles: Any = None) -> list[PathChange]:
        """Advance the reservations to time ``t`` [s] given robots' positions (id -> (x, y) [m]) and the
        moving obstacles' tracks at ``t`` (``obstacles``: a `planning.control.batch.Tracks`, world frame,
        the ones the controllers are given; None or empty: none, and every rule runs as without them).

        Returns the controller paths that changed (released, held again, repaired). Robots without a
        passage ahead are skipped in O(1). The jam rule reads the tracks (`planning.traffic.walkers`).
        """
        self.obstacles = obstacles if obstacles is not None and len(obstacles) else None
        changes: list[PathChange] = []
        p = self.params
        if self.crowd is not None:
            self.crowd.update(t, positions)
        self._track_intruders(positions)
        changes += self.intrusions.step(t, positions)
        changes += self.lanes.step(t, positions)
        backing = self.intrusions._backout      # robots backing out (`IntrusionRule.backing_out`)
        # robots with a passage ahead (nothing done below changes another robot's route, position along
        # it or backing out, so the set and their projections are computed for all of them at once)
        fast = self._todo_rows(positions, backing)
        if fast is not None:     # the update's rows: no gather, the projection in one call on them
            todo, ids, rows, xy = fast
            if not todo:
                self._serve(t)
                return self._finish(t, positions, changes)
            proj = self._project_rows(todo, xy, rows, t)
            pts = _Rows(xy, rows)
        else:
            ahead = self._with_passage_ahead()
            if backing:
                todo = [rb for rb in ahead if rb.id in positions and rb.id not in backing]
            else:
                todo = [rb for rb in ahead if rb.id in positions]
            if not todo:
                self._serve(t)
                return self._finish(t, positions, changes)
            ids = [rb.id for rb in todo]
            pts = self.points(positions, ids)
            proj = self._project_all(todo, pts, t, ids)
        off_route, late_slack, clear = p.off_route, p.late_slack, self.clear_distance
        grant_distance, reroute_period = p.grant_distance, p.reroute_period
        labels = self._labels
        for k, rb in enumerate(todo):
            rb.t_s = t                  # projected at ``t`` (`_project_all`)
            c = rb.crossings[rb.nxt]
            s, dist = proj[k]
            rb.s = s
            if s > rb.s_progress + 0.5:
                rb.s_progress, rb.t_progress = s, t
            lab = labels.get(rb.id)
            if lab is None:
                lab = int(self.pm.cell_label(pts[k][None])[0])
            inside = rb.granted and lab == c.passage
            if not rb.hold and dist > off_route and not inside:
                ch = self._repair(rb, pts[k], t)
                if ch is not None:
                    changes.append(ch)
                continue
            if rb.granted:
                # through: clear of the exit, or parked at a goal just past it (outside the passage)
                if c.mouth_out != 0 and (s > c.s_out + clear or (
                        s >= rb.cum[-1] - 0.1 and not inside)):
                    self._release(rb)
                    rb.nxt += 1
                    self.epoch += 1
                    self._request_if_near(rb, t)
                elif (s < c.s_in - rb.radius and t > rb.t_grant + rb.eta_grant + late_slack
                      and lab != c.passage
                      and (s < c.s_in - 1.0 or t - rb.t_progress > late_slack)
                      and self._conflicting_requests(rb, c)):
                    self._release(rb)
                    rb.t_req = t
                    self._requests.setdefault(c.passage, {})[rb.id] = t
                    changes.append(self._change(rb, pts[k], force=True))
            else:
                if rb.t_req is None and c.s_in - s <= grant_distance:    # `_request_if_near`
                    rb.t_req = t
                    self._requests.setdefault(c.passage, {})[rb.id] = t
                if t - rb.t_route >= reroute_period:
                    ch = self._quicker(rb, pts[k], t)
                    if ch is not None:
                        changes.append(ch)
        self._serve(t)
        return self._finish(t, positions, changes)

    def _finish(self, t: float, positions: dict[str, np.ndarray],
                changes: list[PathChange]) -> list[PathChange]:
        """The end of `update`: paths of robots granted by others' changes, then the jam rule."""
        for rid in sorted(self._dirty):
            rb = self._robots.get(rid)
            if rb is not None and rid in positions:
                self._dirty.discard(rid)
                changes.append(self._change(rb, np.asarray(positions[rid], float)[:2], force=True))
        if self.jams is not None:
            changes += self.jams.step(t, positions)
        changes += self.goals.step(t, positions)
        self._labels, self._points = {}, ({}, {}, NO_POINTS)   # this update's only
        self._lab_arr = NO_LABELS
        return changes

    def _with_passage_ahead(self) -> list[_Robot]:
        """The robots whose route has a passage ahead, in the order of ``_robots`` (kept until a robot is
        added or removed, a route is replaced or a passage is left behind: ``version`` and ``epoch``)."""
        key = (self.version, self.epoch)
        if key != self._ahead_key:
            self._ahead_key = key
            self._ahead = [rb for rb in self._robots.values() if rb.nxt < len(rb.crossings)]
        return self._ahead

    def _todo_rows(self, positions, backing: dict) -> tuple | None:
        """The update's robots with a passage ahead (`_with_passage_ahead`, less those backing out), their
        ids, their rows (int64) in this update's positions array and that array, kept between updates
        while the robots, their routes and next crossings (``version``, ``epoch``), the positions' rows
        (`TurnTable._track_intruders`' row table) and the robots backing out are the same; None when this
        update's positions are not the tracked array (then `update` takes the general path)."""
        src, row, xy = self._points
        if src is not positions or not len(xy) or len(row) != len(xy):
            return None
        if not (xy.flags.c_contiguous and xy.dtype == np.float64):   # (x, y, heading) rows: the kernels'
            xy = np.ascontiguousarray(xy, np.float64)                  # one compiled layout
        key = (self.version, self.epoch, tuple(backing) if backing else ())
        kept = self._todo_key
        if kept and kept[0] == key and kept[1] is row:
            return self._todo_val + (xy,)
        todo = [rb for rb in self._with_passage_ahead() if rb.id in row and rb.id not in backing]
        ids = [rb.id for rb in todo]
        rows = np.asarray([row[r] for r in ids], np.int64)
        speed = np.asarray([rb.speed for rb in todo], np.float64)
        short = any(len(rb.route) < 2 for rb in todo)
        self._todo_key = (key, row)
        self._todo_val = (todo, ids, rows)
        self._todo_more = (speed, short)
        return todo, ids, rows, xy

    def _project_rows(self, todo: list[_Robot], xy: np.ndarray, rows: np.ndarray,
                      t: float) -> list:
        """`_project_all` of the robots ``todo`` at rows ``rows`` of this update's positions ``xy`` (N, 2)
        [m]: the window (3 m + 1.5 x speed x time since the last projection) computed in the kernel
        (`_kernels.project_rows`, the same float operations), no gather of the points."""
        speed, short = self._todo_more
        if short:
            return self._project_some(todo, xy[rows], t)
        key = (self.route_epoch, self._todo_key)
        if key != self._todo_off_key:     # the robots' slices of every route packed (`routes_packed`)
            flat, off, cum, coff, at = self.routes_packed()
            ks = np.asarray([at[rb.id] for rb in todo], np.int64)
            self._todo_off_key, self._todo_off = key, (off[ks], off[ks + 1], coff[ks], np.zeros((len(ks), 2)))
        flat, _off, cum, _coff, _at = self._allp
        lo, hi, clo, out = self._todo_off
        project_rows(flat, cum, lo, hi, clo, xy, rows, np.array([rb.s for rb in todo], np.float64),
                     np.array([rb.t_s for rb in todo], np.float64), speed, float(t), out)
        return out.tolist()          # [s, d] per robot

    def routes_packed(self) -> tuple:
        """Every robot's route and cumulative arc lengths packed (`_kernels.pack`): (routes (sum K, 2) [m],
        offsets (n + 1,), arc lengths (sum K',) [m], their offsets (n + 1,), robot -> index), in the order
        of ``_robots``; kept while ``version`` and ``route_epoch`` are (packed again at a route change, not
        when a robot's set of passages ahead changes)."""
        key = (self.version, self.route_epoch)
        if key != self._allp_key:
            rbs = list(self._robots.values())
            flat, off = pack([rb.route if rb.route.dtype == np.float64 and rb.route.ndim == 2
                              else np.asarray(rb.route, np.float64).reshape(-1, 2) for rb in rbs])
            coff = np.zeros(len(rbs) + 1, np.int64)
            if rbs:
                np.cumsum([len(rb.cum) for rb in rbs], out=coff[1:])
            cum = (np.ascontiguousarray(np.concatenate([rb.cum for rb in rbs]), dtype=np.float64) if rbs
                   else np.zeros(0))
            self._allp_key = key
            self._allp = (flat, off, cum, coff, {rb.id: k for k, rb in enumerate(rbs)})
        return self._allp

    def _set_route(self, rb: _Robot, wp: np.ndarray) -> None:
        """`Repairs._set_route`, counted in ``epoch`` and ``route_epoch`` (the caches of
        `_with_passage_ahead` and of the packed routes)."""
        super()._set_route(rb, wp)
        self.epoch += 1
        self.route_epoch += 1

    def _project_all(self, robots: list[_Robot], pts: np.ndarray, t: float,
                     ids: list[str]) -> list[tuple[float, float]]:
        """`Repairs._project` of each robot (ids ``ids``) at its point (rows of ``pts`` [m]) in one compiled
        call: (arc length, distance) [m] per robot."""
        s_prev, ahead = [], []
        for rb in robots:
            if len(rb.route) < 2:
                return self._project_some(robots, pts, t)
            s_prev.append(rb.s)
            dt = t - rb.t_s
            ahead.append(3.0 + 1.5 * rb.speed * (0.0 if dt < 0.0 else dt))   # max(dt, 0.0), inlined
        n = len(robots)     # (the caller sets each robot's ``t_s``)
        # the routes are the same arrays while the robots (``ids``), ``version`` and ``route_epoch`` are
        key = (self.version, self.route_epoch, tuple(ids))
        flat, cum, off = self._packed.keyed(key, lambda: ([rb.route for rb in robots],
                                                          [rb.cum for rb in robots]))
        if len(self._rows) != n:
            self._rows = np.arange(n)
        s, d = project_many(flat, cum, off, np.asarray(pts, np.float64), self._rows,
                            np.array(s_prev, np.float64), np.array(ahead, np.float64))
        return list(zip(s.tolist(), d.tolist(), strict=True))

    def _project_some(self, robots: list[_Robot], pts: np.ndarray, t: float) -> list[tuple[float, float]]:
        """`_project_all` when some routes have fewer than two points."""
        out: list = [None] * len(robots)
        rows, lines, cums, s_prev, ahead = [], [], [], [], []
        for k, rb in enumerate(robots):
            wp = rb.route
            if len(wp) < 2:
                out[k] = (0.0, float(np.hypot(*(pts[k] - wp[0]))) if len(wp) else 0.0)
                continue
            rows.append(k)
            lines.append(wp)
            cums.append(rb.cum)
            s_prev.append(rb.s)
            ahead.append(3.0 + 1.5 * rb.speed * max(t - rb.t_s, 0.0))
            rb.t_s = t
        if rows:
            flat, cum, off = self._packed(lines, cums)
            s, d = project_many(flat, cum, off, np.asarray(pts, np.float64), np.asarray(rows, np.int64),
                                np.asarray(s_prev, np.float64), np.asarray(ahead, np.float64))
            for k, sk, dk in zip(rows, s.tolist(), d.tolist(), strict=True):
                out[k] = (sk, dk)
        return out

    # ------------------------------------------------------------------ queries
    def holding(self, robot: str) -> bool:
        """True while the robot's controller path ends at a wait point (not at its goal)."""
        rb = self._robots.get(robot)
        return bool(rb is not None and rb.hold)

    def waiting(self, robot: str) -> bool:
        """True while the robot asked for a passage and waits for its turn, or waits beside its goal for
        the robot that has it (`planning.traffic.goals`): state ``waiting``."""
        rb = self._robots.get(robot)
        return bool(rb is not None and rb.hold and (rb.t_req is not None
                                                    or self.goals.waiting_for(robot) is not None))

    def waiting_for(self, robot: str) -> str | None:
        """The robot this one waits for (one holding its passage the other way, else the earliest
        conflicting request, else the one that has its goal: `planning.traffic.goals`), or None."""
        rb = self._robots.get(robot)
        if rb is None or not rb.hold:
            return None
        if rb.t_req is None:
            return self.goals.waiting_for(robot)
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
