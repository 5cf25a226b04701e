"""Deterministic scenario simulation in simulated time, and its metrics (docs/architecture.md section 7).

`run_scenario` plans every robot with `planning.guidance.plan_with_clearance` (the
planner a live robot gets), drives the local controller the scenario names
(``controller.plugin``, by default the very `planning.controller.Controller` the
Zenoh node uses; `planning.control.make_controller`) at the scenario's
controller rate, moves robots with
`planning.kinematics.integrate` and obstacles with
`planning.scenario.ObstacleScript`, and records a `SimLog`. `compute_metrics`
is a separate pure function of a scenario and a log, so a live run (real
robots or the Zenoh loop) that records the same arrays gets the same metrics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from planning.controller import (
    DEFAULT_CONTROLLER,
    STATES,
    ControllerParams,
    LocalController,
    Tracks,
    make_controller,
)
from planning.errors import InvalidRequest
from planning.guidance import plan_with_clearance
from planning.kinematics import integrate
from planning.scenario import ObstacleScript, Scenario
from planning.vocabulary import Kinematics, Mode, RobotState

__all__ = [
    "RobotMetrics",
    "ScenarioResult",
    "SimLog",
    "compute_metrics",
    "max_miss_distance",
    "obstacle_contacts",
    "plan_robot_path",
    "run_scenario",
    "run_scenarios",
]

#: Response: the command turns more than this away from the attraction alone [deg]
#: (docs/architecture.md section 7).
RESPONSE_DEG = 5.0
#: ``retask(q, robot_id, t, pos)`` -> next goal (x, y) [m] or None (see `run_scenarios`).
Retask = Callable[[int, str, float, np.ndarray], "tuple[float, float] | None"]

#: State codes of `SimLog.state`: the controller's `STATES`, then the other robot states a plugin
#: controller may report (`planning.vocabulary.RobotState`).
SIM_STATES: tuple[str, ...] = STATES + tuple(s.value for s in RobotState if s.value not in STATES)


@dataclass
class SimLog:
    """What a run must record for `compute_metrics` (T samples, N robots, M obstacles).

    Attributes
    ----------
    t : ndarray (T,)                 sample times [s], increasing
    robot_ids : list of str          N robots, in the scenario's order
    robot_radius : ndarray (N,)      [m]
    goal : ndarray (N, 2)            goals [m]
    pos : ndarray (T, N, 2)          robot positions [m] at each sample
    cmd : ndarray (T, N, 2)          world velocity command [m/s] computed at the sample (NaN where no
                                     control step ran at that sample)
    att : ndarray (T, N, 2)          the attraction alone at that control step (any positive scale:
                                     only its direction is used; ``StepOutput.f_att``); NaN like ``cmd``
    track_ids : list of str          M scripted obstacles
    track_radius : ndarray (M,)      [m]
    track_pos : ndarray (T, M, 2)    obstacle positions [m]; NaN while absent
    track_start : ndarray (M,)       time [s] each obstacle started moving (its trigger); NaN if never
    state : ndarray (T, N) int       controller state codes (index into `SIM_STATES`, which starts with
                                     `planning.controller.STATES`)
    paths : list of ndarray (K, 2)   each robot's last waypoint path [m] (for drawing)
    safety_changed : ndarray (T, N) bool or None
                                     the safety layer changed the command at that control step
                                     (``StepOutput.safety_changed``); None: not recorded (counts 0)
    planned_length : ndarray (N,) or None
                                     length [m] of each robot's first planned waypoint path (the path
                                     ratio's denominator); None: taken from ``paths``
    """

    t: np.ndarray
    robot_ids: list[str]
    robot_radius: np.ndarray
    goal: np.ndarray
    pos: np.ndarray
    cmd: np.ndarray
    att: np.ndarray
    track_ids: list[str]
    track_radius: np.ndarray
    track_pos: np.ndarray
    track_start: np.ndarray
    state: np.ndarray
    paths: list[np.ndarray] = field(default_factory=list)
    safety_changed: np.ndarray | None = None
    planned_length: np.ndarray | None = None


@dataclass(frozen=True)
class RobotMetrics:
    """docs/architecture.md section 7's per-robot metrics (distances [m], times [s]; None when not defined).

    Besides section 7's keys (``id`` .. ``avoidance_distance``):

    Attributes
    ----------
    wall_collisions, robot_collisions, obstacle_collisions : int
        Contacts by kind: each time the robot's disc starts to overlap a blocked
        cell or the map's outside (wall), another robot's disc (robot) or a
        scripted obstacle's disc (obstacle). A contact that lasts several
        samples counts once; touching two robots counts two.
    left_map : bool
        The robot's disc reached beyond the map's edge (counted as a wall contact).
    planned_length : float or None
        Length [m] of the robot's first planned waypoint path (None: no path).
    path_ratio : float or None
        Driven length to the goal over ``planned_length`` (None unless reached).
    safety_steps : int
        Control steps in which the safety layer changed the command.
    """

    id: str
    reached: bool
    collided: bool
    time_to_goal: float | None
    path_length: float
    min_separation: float | None
    min_clearance: float | None
    response_time: float | None
    avoidance_distance: float | None
    wall_collisions: int = 0
    robot_collisions: int = 0
    obstacle_collisions: int = 0
    left_map: bool = False
    planned_length: float | None = None
    path_ratio: float | None = None
    safety_steps: int = 0

    def to_json(self) -> dict[str, Any]:
        """Section 7's keys, then ``collisions`` {wall, robot, obstacle}, ``left_map``,
        ``planned_length``, ``path_ratio`` and ``safety_steps``."""
        def r(x: float | None) -> float | None:
            return None if x is None else round(float(x), 4)

        return {"id": self.id, "reached": self.reached, "collided": self.collided,
                "time_to_goal": r(self.time_to_goal), "path_length": r(self.path_length),
                "min_separation": r(self.min_separation), "min_clearance": r(self.min_clearance),
                "response_time": r(self.response_time), "avoidance_distance": r(self.avoidance_distance),
                "collisions": {"wall": self.wall_collisions, "robot": self.robot_collisions,
                               "obstacle": self.obstacle_collisions},
                "left_map": self.left_map, "planned_length": r(self.planned_length),
                "path_ratio": r(self.path_ratio), "safety_steps": self.safety_steps}


@dataclass(frozen=True)
class ScenarioResult:
    """Outcome of `run_scenario`.

    Attributes
    ----------
    name : str
    mode : str
    robots : list of RobotMetrics
    final_state : list of str        each robot's controller state at the end
    sim_time : float                 simulated time [s] when the run stopped
    log : SimLog
    step_cpu_ms : ndarray (S,)       thread CPU time [ms] of each `Controller.step` call of the
                                     lockstep batch this scenario ran in (one call serves every
                                     scenario of the batch; run a scenario alone to time it alone)
    controller : str                 the local controller that ran (`make_controller`)
    coordination : dict or None      fleet coordination's figures (`planning.traffic`): thread CPU
                                     time [ms] of each new goal (``goal_ms``) and of each update
                                     (``update_ms``), ``waits`` (robots ever held), ``passages``;
                                     None when off
    """

    name: str
    mode: str
    robots: list[RobotMetrics]
    final_state: list[str]
    sim_time: float
    log: SimLog = field(repr=False)
    step_cpu_ms: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    controller: str = DEFAULT_CONTROLLER
    coordination: dict | None = field(default=None, repr=False)

    @property
    def success(self) -> bool:
        """Every robot reached its goal without a collision (the CLI's exit status 0)."""
        return all(r.reached and not r.collided for r in self.robots)

    def to_json(self) -> dict[str, Any]:
        """The result object of docs/architecture.md section 7: {"name", "mode", "robots": [...]}; and
        "controller" when a plugin ran."""
        out = {"name": self.name, "mode": self.mode, "robots": [r.to_json() for r in self.robots]}
        if self.controller != DEFAULT_CONTROLLER:
            out["controller"] = self.controller
        return out


# --------------------------------------------------------------------------- simulation


def plan_robot_path(grid, start, goal, radius: float, params: ControllerParams,
                    planner: str | None = None) -> np.ndarray:
    """The waypoints [m] (K, 2) the simulator gives a robot: `planning.guidance.plan_with_clearance`
    with the controller's ``path_clearance`` and the global planner ``planner`` (default "astar");
    (0, 2) if none."""
    wp = plan_with_clearance(grid, start, goal, radius=radius, clearance=params.path_clearance,
                             planner=planner)
    return wp.waypoints if wp.ok else np.zeros((0, 2))


_plan = plan_robot_path  # the former private name (tests/planning/test_crowd_scenarios.py imports it)


def run_scenario(scenario: Scenario, *, mode: str | None = None,
                 controller: str | None = None, coordination: bool = True) -> ScenarioResult:
    """Run a scenario deterministically in simulated time.

    Parameters
    ----------
    scenario : Scenario
        From `planning.scenario.load_scenario`.
    mode : str, optional
        Controller mode overriding the scenario's.
    controller : str, optional
        Local controller (`planning.control.make_controller`) overriding the scenario's ``controller``.
    coordination : bool
        Fleet traffic coordination (`planning.traffic`) in every mode but ``apf`` (default on).

    Returns
    -------
    ScenarioResult
        Metrics per robot and the recorded log.

    Notes
    -----
    Every ``dt`` the obstacles move by their script and every robot by its
    held command; every 1 / rate_hz (rounded to whole steps) the controller
    computes new commands. The run stops at ``duration``, or once every
    robot is reached or failed, or every robot not yet reached has been stuck
    for twice ``stuck_time`` (a stalled classic APF does not burn the whole
    duration). Nothing depends on wall time or randomness.

    Examples
    --------
    >>> from planning.scenario import load_scenario
    >>> sc = load_scenario({"name": "free", "map": {"width": 6, "height": 4, "resolution": 0.5},
    ...     "dt": 0.05, "robots": [{"id": "r1", "start": [1, 2], "goal": [5, 2], "max_speed": 1.0}]})
    >>> res = run_scenario(sc)
    >>> res.success, round(res.robots[0].time_to_goal, 2), res.final_state
    (True, 4.6, ['reached'])
    """
    return run_scenarios([scenario], mode=mode, controller=controller, coordination=coordination)[0]


def _batch_key(sc: Scenario, params: ControllerParams, controller: str, q: int) -> tuple:
    # the mode may differ inside a batch: it is a per-robot setting of the controller. Only the built-in
    # controller is known to keep groups apart (`Controller.set_robot`): a plugin runs each scenario alone.
    shared = {k: v for k, v in params.to_dict().items() if k != "mode"}
    alone = q if controller != DEFAULT_CONTROLLER else -1
    return (sc.dt, max(1, int(round(1.0 / (sc.rate_hz * sc.dt)))), sc.grid.digest(),
            tuple(sorted(shared.items())), controller, alone)


def run_scenarios(scenarios: list[Scenario], *, mode: str | None = None,
                  controller: str | None = None,
                  on_done: Callable[[int], None] | None = None, coordination: bool = True,
                  retask: Retask | None = None) -> list[ScenarioResult]:
    """Run several scenarios; those sharing dt, controller rate, map and parameters run in lockstep.

    Parameters
    ----------
    scenarios : list of Scenario
    mode : str, optional
        Controller mode for all of them; by default each scenario's own (a
        batch may mix modes: ``dataclasses.replace(sc, mode=m)`` runs one
        scenario in several modes at once).
    controller : str, optional
        Local controller for all of them (`planning.control.make_controller`); by default each
        scenario's own (``controller.plugin``).
    on_done : callable, optional
        Called as ``on_done(k)`` when ``k`` more scenarios have finished (for progress bars).
    coordination : bool
        Fleet traffic coordination in every mode but ``apf`` (`planning.traffic`; default on).
    retask : callable, optional
        Lifelong tasks: ``retask(q, robot_id, t, pos)`` is called for every robot that has reached its
        goal (q the scenario's index, t [s], pos (2,) [m]); a returned (x, y) [m] is its next goal
        (planned from where it stands), None leaves it parked. Worlds then run to their duration.

    Each scenario is its own world (a controller ``group``): its robots never
    see another scenario's robots or obstacles, so every result is the one
    `run_scenario` gives for that scenario alone (up to the summation order
    of floating-point forces). One controller step then serves all the
    worlds of a batch, which is what makes ``lodestar scenario table3`` fast.

    Returns
    -------
    list of ScenarioResult
        In the order of ``scenarios``.
    """
    results: list[ScenarioResult | None] = [None] * len(scenarios)
    batches: dict[tuple, list[int]] = {}
    for q, sc in enumerate(scenarios):
        batches.setdefault(_batch_key(sc, sc.controller_params(mode), controller or sc.controller, q),
                           []).append(q)
    for key, members in batches.items():
        batch = [scenarios[q] for q in members]
        modes = [sc.controller_params(mode).mode for sc in batch]
        for q, res in zip(members, _run_batch(batch, modes, key[-2], on_done, coordination, retask, members),
                          strict=True):
            results[q] = res
    return [r for r in results if r is not None]


class _World:
    """One scenario's bookkeeping inside a batch; its robots are rows ``sl`` of the batch arrays."""

    def __init__(self, sc: Scenario, g: int, row: int, ctrl: LocalController, params: ControllerParams,
                 mode: str, coordination: bool = False) -> None:
        self.sc, self.g, self.mode = sc, g, mode
        specs = sc.robots
        self.ids = [r.id for r in specs]
        self.keys = [f"{g}/{r.id}" for r in specs]
        self.n = len(specs)
        self.sl = slice(row, row + self.n)
        self.planned: dict[str, np.ndarray] = {}
        self.traffic = None
        if coordination and mode != Mode.APF and specs:
            from planning.traffic.sim import SimTraffic

            self.traffic = SimTraffic(sc.grid, max(r.radius for r in specs), params)
        for r, key in zip(specs, self.keys, strict=True):
            ctrl.set_robot(key, radius=r.radius, max_speed=r.max_speed, kinematics=r.kinematics, group=g,
                           mode=mode)
            self.planned[key] = plan_robot_path(sc.grid, r.start, r.goal, r.radius, params, r.planner)
            wp = self.planned[key]
            ctrl.set_path(key, self.traffic.new_goal(r.id, wp, 0.0, r.max_speed) if self.traffic else wp)
        self.steps = int(math.floor(sc.duration / sc.dt + 1e-9)) + 1
        self.script = ObstacleScript(sc)
        self.mids = [o.id for o in sc.obstacles]
        self.midx = {o: k for k, o in enumerate(self.mids)}
        self.T_trk = np.full((self.steps, len(self.mids), 2), np.nan)
        self.last = 0
        self.done = False
        self.tracks = Tracks.empty()


def _run_batch(scs: list[Scenario], modes: list[str], controller: str,
               on_done: Callable[[int], None] | None = None, coordination: bool = False,
               retask: Retask | None = None, index: list[int] | None = None) -> list[ScenarioResult]:
    params = scs[0].controller_params(modes[0])
    ctrl = make_controller(controller, params, scs[0].grid)
    worlds: list[_World] = []
    row = 0
    for g, (sc, mode) in enumerate(zip(scs, modes, strict=True)):
        worlds.append(_World(sc, g, row, ctrl, params, mode, coordination))
        row += worlds[-1].n
    planned = {k: wp for w in worlds for k, wp in w.planned.items()}
    path_of = getattr(ctrl, "path", None)

    def path(key: str) -> np.ndarray:  # the controller's current path (after replanning), if it tells
        return np.asarray(path_of(key), float).reshape(-1, 2) if path_of is not None else planned[key]

    n = row
    specs = [r for sc in scs for r in sc.robots]
    keys = [k for w in worlds for k in w.keys]
    pos = np.asarray([r.start for r in specs], float)
    vel = np.zeros((n, 2))
    yaw = np.zeros(n)
    for q, key in enumerate(keys):
        wp = path(key)
        if len(wp) >= 2:
            yaw[q] = math.atan2(wp[1, 1] - wp[0, 1], wp[1, 0] - wp[0, 0])
    diff = np.asarray([r.kinematics == Kinematics.DIFF_DRIVE for r in specs])
    vmax = np.asarray([r.max_speed for r in specs])
    radius = np.asarray([r.radius for r in specs])
    dt = scs[0].dt
    every = max(1, int(round(1.0 / (scs[0].rate_hz * dt))))
    S = max(w.steps for w in worlds)
    T_pos = np.full((S, n, 2), np.nan)
    T_cmd = np.full((S, n, 2), np.nan)
    T_att = np.full((S, n, 2), np.nan)
    T_state = np.zeros((S, n), np.int64)
    T_safe = np.zeros((S, n), bool)
    planned_len = np.asarray([_polyline_length(path(key)) for key in keys], float)
    step_ms: list[float] = []
    cmd = np.zeros((n, 2))
    codes = np.zeros(n, np.int64)
    moving = np.ones(n, bool)
    stuck_since = np.full(n, np.inf)
    code_of = {s: k for k, s in enumerate(SIM_STATES)}
    reached_c, failed_c, stuck_c = (code_of[RobotState.REACHED], code_of[RobotState.FAILED],
                                    code_of[RobotState.STUCK])
    live = list(worlds)
    for k in range(S):
        for w in live:
            if k >= w.steps:
                w.done = True
        n_live = len(live)
        live = [w for w in live if not w.done]
        if on_done is not None and len(live) < n_live:
            on_done(n_live - len(live))
        if not live:
            break
        t = k * dt
        T_pos[k] = pos
        for w in live:
            w.last = k
            if w.mids:
                w.tracks = w.script.tracks_at(t, dict(zip(w.ids, pos[w.sl], strict=True)))
                if len(w.tracks):
                    w.T_trk[k, [w.midx[i] for i in w.tracks.ids]] = w.tracks.pos
        if k % every == 0:
            rows = np.concatenate([np.arange(w.sl.start, w.sl.stop) for w in live])
            P = np.column_stack([pos[rows], yaw[rows], vel[rows]])
            poses = dict(zip((keys[q] for q in rows), P, strict=True))
            tr = [w for w in live if len(w.tracks)]
            if tr:
                tracks = Tracks(np.concatenate([w.tracks.pos for w in tr]),
                                np.concatenate([w.tracks.vel for w in tr]),
                                np.concatenate([w.tracks.radius for w in tr]),
                                [i for w in tr for i in w.tracks.ids],
                                group=np.concatenate([np.full(len(w.tracks), w.g) for w in tr]))
            else:
                tracks = Tracks.empty()
            c0 = time.thread_time()
            out = ctrl.step(t, poses, tracks, every * dt)
            step_ms.append((time.thread_time() - c0) * 1e3)
            T_safe[k, rows] = out.safety_changed
            try:
                codes[rows] = [code_of[s] for s in out.state]
            except KeyError as exc:
                raise InvalidRequest(f"controller {controller!r} reported the state {exc.args[0]!r}, not "
                                     f"one of {', '.join(SIM_STATES)}") from None
            for w in live:
                if w.traffic is not None:
                    w.traffic.after_step(ctrl, w, t, pos, out, codes, code_of)
            if retask is not None:
                for w in live:
                    _retask(retask, w, index[w.g] if index else w.g, ctrl, params, t, pos, codes, reached_c,
                            code_of[RobotState.NAVIGATING], vmax)
            cmd[rows] = np.where(diff[rows, None], out.cmd_vw, out.cmd_xy)
            T_cmd[k, rows] = out.cmd_xy
            T_att[k, rows] = out.f_att
            stuck_since = np.where(codes == stuck_c, np.minimum(stuck_since, t), np.inf)
            over = (codes == reached_c) | (codes == failed_c) | (t - stuck_since >= 2 * params.stuck_time)
            if over.any():
                for w in live:
                    if over[w.sl].all():
                        w.done = True
                        moving[w.sl] = False
        T_state[k] = codes
        cmd[~moving] = 0.0
        pos, yaw, vel = integrate(pos, yaw, vel, cmd, dt, diff_drive=diff, max_speed=vmax,
                                  max_yaw_rate=params.max_yaw_rate)
    if on_done is not None and live:
        on_done(len(live))
    results = []
    for w in worlds:
        s = slice(0, w.last + 1)
        start = w.script.start_time
        sc = w.sc
        log = SimLog(
            t=np.arange(w.last + 1) * dt, robot_ids=w.ids, robot_radius=radius[w.sl],
            goal=np.asarray([r.goal for r in sc.robots], float), pos=T_pos[s, w.sl], cmd=T_cmd[s, w.sl],
            att=T_att[s, w.sl], track_ids=w.mids,
            track_radius=np.asarray([o.radius for o in sc.obstacles], float),
            track_pos=w.T_trk[s], track_start=np.asarray([start.get(o, np.nan) for o in w.mids], float),
            state=T_state[s, w.sl], paths=[path(key) for key in w.keys],
            safety_changed=T_safe[s, w.sl], planned_length=planned_len[w.sl],
        )
        metrics = compute_metrics(sc, log, goal_tolerance=params.goal_tolerance)
        results.append(ScenarioResult(sc.name, w.mode, metrics,
                                      [SIM_STATES[c] for c in T_state[w.last, w.sl]], float(w.last * dt), log,
                                      np.asarray(step_ms), controller,
                                      w.traffic.summary() if w.traffic else None))
    return results


def _retask(retask: Retask, w: _World, q: int, ctrl: LocalController, params: ControllerParams, t: float,
            pos: np.ndarray, codes: np.ndarray, reached_c: int, nav_c: int, vmax: np.ndarray) -> None:
    """Give every robot of world ``w`` that has reached its goal the next goal ``retask`` returns."""
    for k, row in enumerate(range(w.sl.start, w.sl.stop)):
        if codes[row] != reached_c:
            continue
        goal = retask(q, w.ids[k], t, pos[row].copy())
        if goal is None:
            continue
        spec = w.sc.robots[k]
        wp = plan_robot_path(w.sc.grid, pos[row], goal, spec.radius, params, spec.planner)
        if w.traffic is not None:
            wp = w.traffic.new_goal(w.ids[k], wp, t, float(vmax[row]))
        ctrl.set_path(w.keys[k], wp)
        codes[row] = nav_c


def _polyline_length(wp: np.ndarray) -> float:
    """Length [m] of a (K, 2) polyline; NaN for an empty one (no path)."""
    if len(wp) == 0:
        return math.nan
    d = np.diff(np.asarray(wp, float), axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum())


# --------------------------------------------------------------------------- metrics


def _segment_min_dist(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Least |d0 + s (d1 - d0)| over s in [0, 1], elementwise over (..., 2); NaN propagates."""
    e = d1 - d0
    ee = np.einsum("...k,...k->...", e, e)
    s = np.clip(-np.einsum("...k,...k->...", d0, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    c = d0 + e * s[..., None]
    return np.hypot(c[..., 0], c[..., 1])


def _clearance(grid, pts: np.ndarray) -> np.ndarray:
    """Distance [m] from world points (P, 2) to the nearest blocked cell (its square); inf if none."""
    blocked = grid.blocked()
    if not blocked.any():
        return np.full(len(pts), np.inf)

    def compute():
        _, idx = ndimage.distance_transform_edt(~blocked, return_indices=True)
        return idx

    idx = grid.cached(("sim-nearest-blocked",), compute)
    cells = grid.world_to_cells(pts)
    H, W = blocked.shape
    best = np.full(len(pts), np.inf)
    half = 0.5 * grid.resolution
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            ii = np.clip(cells[:, 0] + di, 0, W - 1)
            jj = np.clip(cells[:, 1] + dj, 0, H - 1)
            bj, bi = idx[0][jj, ii], idx[1][jj, ii]
            cx = grid.origin[0] + (bi + 0.5) * grid.resolution
            cy = grid.origin[1] + (bj + 0.5) * grid.resolution
            dx = np.maximum(np.abs(pts[:, 0] - cx) - half, 0.0)
            dy = np.maximum(np.abs(pts[:, 1] - cy) - half, 0.0)
            best = np.minimum(best, np.hypot(dx, dy))
    return best


def compute_metrics(scenario: Scenario, log: SimLog, *, goal_tolerance: float) -> list[RobotMetrics]:
    """docs/architecture.md section 7's metrics of every robot, from a recorded `SimLog`.

    Parameters
    ----------
    scenario : Scenario
        Gives the map (clearance, collisions with blocked cells).
    log : SimLog
        The recorded run (simulated or live).
    goal_tolerance : float
        Distance [m] to the goal that counts as reached.

    Returns
    -------
    list of RobotMetrics
        In the order of ``log.robot_ids``.

    Notes
    -----
    - reached / time_to_goal: the first sample within ``goal_tolerance``;
      path_length sums the displacements up to then (or to the end).
    - min_separation: against every obstacle and every other robot, over the
      straight segment between consecutive samples (so a fast obstacle cannot
      jump through a robot between samples), minus both radii.
    - min_clearance: least distance from the robot's disc to a blocked cell's
      square over the samples; None on a map without blocked cells.
    - collided: min_separation < 0 or min_clearance < 0, or the disc reached
      beyond the map's edge (``left_map``: the outside counts as a wall).
    - wall / robot / obstacle collisions: contact events by kind, each time an
      overlap starts (walls: at the samples; robots and obstacles: over the
      segments, as min_separation); every other robot counts, each one apart.
    - path_ratio: path_length over the first planned path's length, when reached.
    - safety_steps: control steps whose command the safety layer changed.
    - response_time: from the start of the first obstacle to start moving to
      the first control step at or after it (and before the goal) whose
      command turns more than 5 degrees away from the attraction alone;
      avoidance_distance: the centre distance to that obstacle then.
    """
    T, n = log.pos.shape[:2]
    out: list[RobotMetrics] = []
    pos = log.pos
    # moving things each robot can meet: the scripted obstacles and the other robots
    all_pos = np.concatenate([log.track_pos, pos], axis=1) if T else np.zeros((0, 0, 2))
    all_rad = np.concatenate([log.track_radius, log.robot_radius])
    m = len(log.track_ids)
    starts = log.track_start
    first = int(np.nanargmin(starts)) if m and np.isfinite(starts).any() else None
    for q, rid in enumerate(log.robot_ids):
        p = pos[:, q]
        dg = np.hypot(*(p - log.goal[q]).T)
        hit = np.flatnonzero(dg <= goal_tolerance + 1e-9)
        reached = len(hit) > 0
        k_end = int(hit[0]) if reached else T - 1
        ttg = float(log.t[k_end]) if reached else None
        steps = np.diff(p[: k_end + 1], axis=0)
        length = float(np.hypot(steps[:, 0], steps[:, 1]).sum()) if len(steps) else 0.0

        others = np.asarray([j for j in range(all_pos.shape[1]) if j != m + q], np.int64)
        min_sep = None
        n_robot = n_obst = 0
        if len(others) and T:
            rel = p[:, None, :] - all_pos[:, others]
            if T >= 2:
                dmin = _segment_min_dist(rel[:-1], rel[1:])
                dmin = np.where(np.isnan(dmin), np.hypot(rel[:-1, :, 0], rel[:-1, :, 1]), dmin)
            else:
                dmin = np.hypot(rel[..., 0], rel[..., 1])
            sep = dmin - all_rad[others][None, :] - log.robot_radius[q]
            if np.isfinite(sep).any():
                min_sep = float(np.nanmin(sep))
                starts_ = _onsets(sep < 0)
                n_obst = int(starts_[others < m].sum())
                n_robot = int(starts_[others >= m].sum())
        clear = _clearance(scenario.grid, p) - log.robot_radius[q]
        min_clear = float(clear.min()) if np.isfinite(clear).any() else None
        edge = _edge_clearance(scenario.grid, p) - log.robot_radius[q]
        left_map = bool((edge < 0).any())
        n_wall = int(_onsets(((clear < 0) | (edge < 0))[:, None])[0]) if T else 0
        collided = ((min_sep is not None and min_sep < 0) or (min_clear is not None and min_clear < 0)
                    or left_map)
        planned = (float(log.planned_length[q]) if log.planned_length is not None
                   else _polyline_length(log.paths[q]) if q < len(log.paths) else math.nan)
        planned_out = planned if math.isfinite(planned) else None
        ratio = length / planned if reached and planned_out and planned > 1e-9 else None
        safety = int(np.count_nonzero(log.safety_changed[:, q])) if log.safety_changed is not None else 0

        resp = avoid = None
        if first is not None:
            t0 = starts[first]
            c, a = log.cmd[:, q], log.att[:, q]
            cn, an = np.hypot(c[:, 0], c[:, 1]), np.hypot(a[:, 0], a[:, 1])
            ok = (log.t >= t0 - 1e-9) & (cn > 1e-9) & (an > 1e-9) & np.isfinite(cn) & np.isfinite(an)
            ok &= np.arange(T) <= k_end
            cosang = np.einsum("tk,tk->t", np.nan_to_num(c), np.nan_to_num(a)) / np.where(ok, cn * an, 1.0)
            dev = ok & (cosang < math.cos(math.radians(RESPONSE_DEG)))
            kk = np.flatnonzero(dev)
            if len(kk):
                k0 = int(kk[0])
                resp = float(log.t[k0] - t0)
                avoid = float(np.hypot(*(p[k0] - log.track_pos[k0, first])))
                if not math.isfinite(avoid):
                    avoid = None
        out.append(RobotMetrics(rid, reached, bool(collided), ttg, length, min_sep, min_clear, resp, avoid,
                                n_wall, n_robot, n_obst, left_map, planned_out, ratio, safety))
    return out


def obstacle_contacts(log: SimLog) -> list[tuple[int, int, int]]:
    """Every contact of a robot with a scripted obstacle, as (robot index, obstacle index, k): the
    overlap starts on the segment from sample k to k + 1 (as `compute_metrics` counts them)."""
    T, m = len(log.t), len(log.track_ids)
    out: list[tuple[int, int, int]] = []
    if T < 2 or m == 0:
        return out
    for q in range(log.pos.shape[1]):
        rel = log.pos[:, q, None, :] - log.track_pos
        with np.errstate(invalid="ignore"):
            sep = _segment_min_dist(rel[:-1], rel[1:]) - log.track_radius[None, :] - log.robot_radius[q]
            over = sep < 0
        rise = over.copy()
        rise[1:] &= ~over[:-1]
        out += [(q, int(j), int(k)) for k, j in zip(*np.nonzero(rise), strict=True)]
    return sorted(out)


def _onsets(flag: np.ndarray) -> np.ndarray:
    """Per column of a (T, J) bool array, how many runs of True it holds (contacts that start)."""
    if not len(flag):
        return np.zeros(flag.shape[1:], np.int64)
    rise = flag.copy()
    rise[1:] &= ~flag[:-1]
    return rise.sum(axis=0)


def _edge_clearance(grid, pts: np.ndarray) -> np.ndarray:
    """Distance [m] from world points (P, 2) to the map's edge; negative outside the map."""
    x0, y0 = grid.origin
    x1, y1 = x0 + grid.width * grid.resolution, y0 + grid.height * grid.resolution
    with np.errstate(invalid="ignore"):
        d = np.minimum(np.minimum(pts[:, 0] - x0, x1 - pts[:, 0]), np.minimum(pts[:, 1] - y0, y1 - pts[:, 1]))
    return np.where(np.isnan(d), np.inf, d)


def max_miss_distance(rel0, obstacle_velocity, robot_speed: float, *, headings: int = 3600) -> float:
    """Best closest-approach distance [m] a robot can force against a constant-velocity obstacle.

    The kinematic evasion bound of the predictive mode: starting at ``rel0``
    (robot minus obstacle centre [m]) and reacting at once with any constant
    velocity of at most ``robot_speed`` [m/s], the largest
    min over t >= 0 of |rel0 + (u - v) t|. Evasion without contact is possible
    only if this exceeds the sum of both radii. For an obstacle faster than
    the robot (|v| > s) met head-on at distance D it is D * s / |v|: the
    relative velocities form a circle of radius s around -v, whose widest
    angle from the line of approach has sine s / |v| (the robot's best
    heading backs off along v while stepping aside).

    >>> round(max_miss_distance([-3.0, 0.0], [-2.0, 0.0], 0.1), 3)
    0.15
    """
    rel0 = np.asarray(rel0, float).reshape(2)
    v = np.asarray(obstacle_velocity, float).reshape(2)
    ang = np.linspace(0.0, 2 * np.pi, headings, endpoint=False)
    w = robot_speed * np.stack([np.cos(ang), np.sin(ang)], 1) - v
    ww = np.einsum("kc,kc->k", w, w)
    t = np.maximum(-(w @ rel0) / np.where(ww > 0, ww, 1.0), 0.0)
    c = rel0 + w * t[:, None]
    return float(np.hypot(c[:, 0], c[:, 1]).max())
