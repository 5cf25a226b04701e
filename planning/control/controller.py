"""The stateful controller (`Controller`): per-robot paths, anchors and progress kept between ticks, the pure
`planning.control.pipeline.step` called on them, and replanning of stuck robots on the static map.

Used by the simulator (sim time) and the Zenoh controller node (real time) alike. World frame; metres,
m/s, radians, seconds.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from itertools import repeat

import numpy as np

from planning.anchors import first_anchor
from planning.control.batch import Tracks, rows_array
from planning.control.field import static_field
from planning.control.modes import mode_code
from planning.control.params import ControllerParams
from planning.control.pipeline import served_rows, step
from planning.control.slots import RobotSlots
from planning.control.state import FAILED, NAVIGATING, STATES
from planning.control.vectors import norm
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from planning.vocabulary import Kinematics

__all__ = ["Controller", "StepOutput"]

log = logging.getLogger("planning.controller")


@dataclass(frozen=True)
class StepOutput:
    """What `Controller.step` returns for the robots it was given (in the order of ``ids``).

    Attributes
    ----------
    ids : list of str
    cmd_xy : ndarray (N, 2)   world velocity command [m/s] (holonomic robots)
    cmd_vw : ndarray (N, 2)   (v [m/s], w [rad/s]) (differential-drive robots)
    state : list of str       each in `STATES`
    anchor_index : ndarray (N,) int  current anchor, index into the robot's path (`Controller.path`)
    anchor : ndarray (N, 2)   current anchor [m]
    replan : list of str      robots whose path the controller replaced this step (stuck: predictive
        mode, or any mode with anchors with the safety layer on); their new path is
        `Controller.path`. The node republishes it.
    f_att, f_rep, f_escape, f_static : ndarray (N, 2)  force terms (diagnostics)
    threat : ndarray (N,) bool  predictive evasion active
    safety_changed : ndarray (N,) bool  the safety layer changed the command this step
    """

    ids: list[str]
    cmd_xy: np.ndarray
    cmd_vw: np.ndarray
    state: list[str]
    anchor_index: np.ndarray
    anchor: np.ndarray
    replan: list[str]
    f_att: np.ndarray
    f_rep: np.ndarray
    f_escape: np.ndarray
    f_static: np.ndarray
    threat: np.ndarray
    safety_changed: np.ndarray

    @classmethod
    def of(cls, ids: list[str], cmd_xy: np.ndarray, cmd_vw: np.ndarray | None = None,
           state: list[str] | None = None, *, replan: list[str] | None = None) -> StepOutput:
        """A `StepOutput` from commands alone, for controllers without the APF's diagnostics.

        ``cmd_xy`` (N, 2) world velocity [m/s]; ``cmd_vw`` (N, 2) (v [m/s], w [rad/s]) for differential-drive
        robots (default zeros); ``state`` each in `STATES` (default "navigating"); ``replan`` robots whose
        path the controller replaced (default none). Anchors, forces and flags are zeros.

        >>> StepOutput.of(["r1"], np.array([[0.1, 0.0]])).state
        ['navigating']
        """
        n = len(ids)
        cmd_xy = np.asarray(cmd_xy, float).reshape(n, 2)
        cmd_vw = np.zeros((n, 2)) if cmd_vw is None else np.asarray(cmd_vw, float).reshape(n, 2)
        state = [STATES[NAVIGATING]] * n if state is None else list(state)
        if len(state) != n:
            raise ValueError(f"StepOutput.of: {len(state)} states for {n} robots")
        z2 = np.zeros((n, 2))
        return cls(list(ids), cmd_xy, cmd_vw, state, np.zeros(n, np.int64), z2.copy(), list(replan or []),
                   z2.copy(), z2.copy(), z2.copy(), z2.copy(), np.zeros(n, bool), np.zeros(n, bool))


class Controller:
    """Stateful wrapper around `step`: per-robot paths, anchors and progress between ticks.

    Used by the simulator and the Zenoh controller node alike. Robots live in
    slots of preallocated arrays (`planning.control.slots.RobotSlots`), so a
    tick over thousands of robots costs a few gathers and scatters, not a
    Python loop per robot.

    Parameters
    ----------
    params : ControllerParams
    grid : OccupancyGrid, optional
        The static map: its distance field repels robots from walls, and the
        predictive mode (with the safety layer on: every mode with anchors,
        `planning.parked`) replans on it (via `planning.guidance`) when a robot
        is stuck. Without a grid there are no walls and no replanning.
    cull : bool, optional
        Passed to `step` (spatial-hash culling of far pairs; default automatic).
    max_replans : int, optional
        Most replans per `step` (None: no limit). A robot over the limit is not
        recorded as stuck, so it asks again at the next step: many robots stuck
        at once are replanned a few per tick, never all in one (the node's bound).

    Notes
    -----
    Replanning is done here, not by the caller: the wrapper has the grid and
    the goal (the last waypoint), adds the footprints of slow obstacles near
    the stuck robot as temporary blocked discs, and replaces the path; robots
    so replanned are listed in `StepOutput.replan` so the node can republish
    their path. If that plan fails, the old path is kept and the robot stays
    "stuck"; if even the bare map has no path, the robot is "failed".

    Examples
    --------
    >>> c = Controller(ControllerParams(mode="guided"))
    >>> c.set_robot("r1", radius=0.2, max_speed=0.5)
    >>> c.set_path("r1", np.array([[0.0, 0.0], [5.0, 0.0]]))
    >>> out = c.step(0.0, {"r1": np.array([0.0, 0.0, 0.0, 0.0, 0.0])}, Tracks.empty(), 0.05)
    >>> out.state, out.cmd_xy.round(3).tolist()
    (['navigating'], [[0.05, 0.0]])
    """

    def __init__(self, params: ControllerParams, grid: OccupancyGrid | None = None, *,
                 cull: bool | None = None, max_replans: int | None = None) -> None:
        self.params = params
        self.cull = cull
        self.max_replans = max_replans
        self._replan_last = -1
        self._default_mode = mode_code(params.mode)
        self.grid = grid
        self.field = static_field(grid) if grid is not None else None
        self.slots = RobotSlots(8)

    # -- robots and paths ------------------------------------------------------------
    def set_robot(self, robot_id: str, *, radius: float, max_speed: float,
                  kinematics: str = Kinematics.HOLONOMIC, group: int = 0, mode: str | None = None) -> None:
        """Add or update a robot: disc ``radius`` [m], ``max_speed`` [m/s], "holonomic" or "diff-drive".

        ``group`` separates independent worlds simulated in one batch: robots
        and tracks of different groups never interact (default 0 for all).
        ``mode`` overrides ``params.mode`` for this robot (default: none).
        """
        code = -1 if mode is None else mode_code(mode)  # InvalidRequest naming an unknown mode
        if kinematics not in tuple(Kinematics):
            raise InvalidRequest(f"kinematics {kinematics!r} is not 'holonomic' or 'diff-drive'")
        if not (radius > 0 and math.isfinite(radius)):
            raise InvalidRequest(f"radius must be > 0 m, got {radius!r}")
        if not (max_speed > 0 and math.isfinite(max_speed)):
            raise InvalidRequest(f"max_speed must be > 0 m/s, got {max_speed!r}")
        s = self.slots
        k, new = s.add(robot_id)
        if new:
            s["key"][k] = hash(("robot", robot_id))
        s["radius"][k], s["max_speed"][k] = float(radius), float(max_speed)
        s["diff_drive"][k] = kinematics == Kinematics.DIFF_DRIVE
        s["group"][k] = int(group)
        s["mode"][k] = code
        s["obstacle_only"][k] = False

    def set_obstacle_robots(self, ids: list[str], radius: np.ndarray, max_speed: float) -> None:
        """Robots that are only obstacles to the others (no path: other workers' robots, a worker's resting
        ones), each started afresh as `set_robot` starts a new one (holonomic, group 0, the default mode):
        disc ``radius`` (N,) [m], ``max_speed`` [m/s].

        Their slots stay between calls (a robot without a pose in a step is no obstacle), so a set that
        changes at every step (sub-period ticks, `service.node_tick`) allocates nothing: the same state as
        removing each robot and adding it again, in one assignment per column.

        The step takes them as obstacles only (`RobotBatch.obstacle_only`): their position, velocity and
        radius in the other robots' obstacles and safety constraints, reciprocally as a robot's; no pair
        search or safety program of their own, and from `planning.control.pipeline.OWN_ROWS_MIN` of them on
        no anchors, forces, command, actuation, progress or stored state either (command zero, "idle").
        Their rows of the output are no answers. `set_robot` makes one a robot again.
        """
        radius = np.asarray(radius, dtype=np.float64).reshape(-1)
        if len(radius) != len(ids):
            raise ValueError(f"set_obstacle_robots: {len(radius)} radii for {len(ids)} robots")
        if not len(ids):
            return
        bad = ~(np.isfinite(radius) & (radius > 0))
        if bad.any():
            raise InvalidRequest(f"radius must be > 0 m, got {float(radius[np.argmax(bad)])!r}")
        if not (max_speed > 0 and math.isfinite(max_speed)):
            raise InvalidRequest(f"max_speed must be > 0 m/s, got {max_speed!r}")
        s = self.slots
        idx = s.refill(ids)
        s["key"][idx] = [hash(("robot", r)) for r in ids]
        s["radius"][idx], s["max_speed"][idx] = radius, float(max_speed)
        s["diff_drive"][idx] = False
        s["group"][idx] = 0
        s["mode"][idx] = -1
        s["obstacle_only"][idx] = True  # `RobotBatch.obstacle_only`: no row of its own in the step

    def remove_robot(self, robot_id: str) -> None:
        """Forget a robot (no-op if unknown)."""
        self.slots.remove(robot_id)

    @property
    def robot_ids(self) -> list[str]:
        return self.slots.ids

    def set_path(self, robot_id: str, waypoints: np.ndarray) -> None:
        """Give a robot its pruned path (K, 2) [m], start..goal; cheap (no planning here).

        The first waypoint is taken as where the robot stood when the path was
        planned, so the first anchor is the second waypoint. An empty (0, 2)
        path marks the robot "failed" (its goal could not be planned).
        """
        s = self.slots
        k = s.slot(robot_id)
        wp = np.asarray(waypoints, float).reshape(-1, 2)
        if not np.isfinite(wp).all():
            raise InvalidRequest(f"path of robot {robot_id!r} has non-finite waypoints")
        s.widen(len(wp))
        s["n_waypoints"][k] = len(wp)
        s["failed"][k] = len(wp) == 0
        s.reset(k)
        # The first waypoint is where the robot stood when it was planned: aim at the second.
        s["anchor_index"][k] = first_anchor(len(wp))
        if len(wp):
            s["waypoints"][k, : len(wp)] = wp
            s["waypoints"][k, len(wp):] = wp[-1]
            seg = np.hypot(*np.diff(wp, axis=0).T) if len(wp) > 1 else np.zeros(0)
            s["remaining"][k] = 0.0
            s["remaining"][k, : len(wp)] = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])

    def clear_path(self, robot_id: str) -> None:
        """Forget a robot's path: it idles with a zero command."""
        s = self.slots
        k = s.slot(robot_id)
        s["n_waypoints"][k] = 0
        s["failed"][k] = False
        s.reset(k)

    def path(self, robot_id: str) -> np.ndarray:
        """The robot's current path (K, 2) [m] (after any replanning)."""
        s = self.slots
        k = s.slot(robot_id)
        return s["waypoints"][k, : s["n_waypoints"][k]].copy()

    # -- the tick ------------------------------------------------------------------------
    def step(self, t: float, poses: dict[str, np.ndarray], tracks: Tracks, dt: float,
             pose_age: dict[str, float] | None = None, rows: np.ndarray | None = None) -> StepOutput:
        """Commands for the robots in ``poses`` (id -> [x, y, yaw, vx, vy], world m, rad, m/s).

        Robots without a pose this tick are skipped (and are no obstacle to the
        others); unknown ids raise `InvalidRequest`. ``dt`` [s] is the time to
        the next tick; ``pose_age`` (id -> s, missing ids 0) as `RobotBatch.pose_age`.
        ``rows``: ``poses``' values packed already by the caller (float64 (N, 5), in ``poses``' order,
        ``rows_array(poses.values(), 5)``'s numbers; the node packs its robots once a tick for its own
        searches too); None: packed here.
        """
        s = self.slots
        ids = list(poses)
        idx = s.index(ids)
        n = len(ids)
        if rows is not None and rows.shape == (n, 5) and rows.dtype == np.float64:
            P = rows
        else:
            P = rows_array(poses.values(), 5) if n else np.zeros((0, 5))  # = np.asarray(..., float)
        age = np.fromiter(map(pose_age.get, ids, repeat(0.0)), float, n) if pose_age else None
        batch = s.batch(idx, P, self._default_mode, age)
        rows = served_rows(batch)  # obstacle-only rows: their state is neither started nor stored
        state = s.gather(idx, P[:, :2], t, rows)
        res = step(self.params, batch, state, tracks, t=t, dt=dt, field=self.field, cull=self.cull)
        s.scatter(idx, res.state, rows)
        replanned: list[str] = []
        codes = res.state_code
        anchor_index, anchor = res.state.anchor_index, res.anchor
        if np.count_nonzero(res.want_replan):
            codes, anchor_index, anchor = codes.copy(), anchor_index.copy(), anchor.copy()
            asking = np.flatnonzero(res.want_replan)
            limit = self.max_replans
            if limit is not None and len(asking) > limit:  # round robin over slots: nobody starves
                slots = idx[asking]
                asking = asking[np.lexsort((slots, slots <= self._replan_last))]
                self._replan_last = int(idx[asking[limit - 1]])
            for n_asked, q in enumerate(asking):
                if limit is not None and n_asked >= limit:
                    s["stuck"][idx[q]] = False  # not recorded as stuck: it asks again at the next step
                    continue
                if self._replan(ids[q], q, idx, P, tracks, t):
                    replanned.append(ids[q])
                    codes[q] = NAVIGATING
                    anchor_index[q] = 0
                    anchor[q] = s["waypoints"][idx[q], 0]
                elif s["failed"][idx[q]]:
                    codes[q] = FAILED
        states = list(map(STATES.__getitem__, codes.tolist()))  # Python ints index the tuple fastest
        return StepOutput(ids, res.cmd_xy, res.cmd_vw, states, anchor_index, anchor, replanned, res.f_att,
                          res.f_rep, res.f_escape, res.f_static, res.threat, res.safety_changed)

    def _replan(self, rid: str, q: int, idx: np.ndarray, P: np.ndarray, tracks: Tracks, t: float) -> bool:
        from planning.guidance import plan_waypoints, plan_with_clearance

        if self.grid is None:
            return False
        s = self.slots
        k = idx[q]
        here = P[q, :2]
        goal = s["waypoints"][k, s["n_waypoints"][k] - 1].copy()
        group = s["group"]
        same = group[idx] == group[k]
        same[q] = False
        tg = tracks.group if tracks.group is not None else np.zeros(len(tracks), np.int64)
        tsel = tg == group[k]
        opos = np.concatenate([tracks.pos[tsel], P[same, :2]])
        ovel = np.concatenate([tracks.vel[tsel], P[same, 3:5]])
        orad = np.concatenate([tracks.radius[tsel], s["radius"][idx[same]]])
        p = self.params
        near = (norm(opos - here) < p.replan_radius) & (norm(ovel) < p.replan_speed)
        discs = np.column_stack([opos[near], orad[near]]) if near.any() else None
        r = float(s["radius"][k])
        wp = plan_with_clearance(self.grid, here, goal, radius=r, clearance=p.path_clearance,
                                 blocked_extra=discs)
        if not wp.ok:
            bare = plan_waypoints(self.grid, here, goal, robot_radius=r)
            if not bare.ok and bare.status == "NO_VALID_PATH":
                s["failed"][k] = True
            log.info("robot %s stuck: replanning around %d obstacles failed (%s)",
                     rid, int(near.sum()), wp.status)
            return False
        self.set_path(rid, wp.waypoints)
        s["ref_pos"][k] = here
        s["ref_t"][k] = t
        return True

    def reset(self) -> None:
        """Forget every robot's progress (paths are kept)."""
        for k in self.slots.slots():
            self.slots.reset(k)
