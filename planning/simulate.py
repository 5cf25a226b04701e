"""Deterministic scenario simulation in simulated time, and its metrics (docs/architecture.md section 7).

`run_scenario` plans every robot with `planning.guidance.plan_with_clearance` (the
planner a live robot gets), drives the local controller the scenario names
(``controller.plugin``, by default the very `planning.controller.Controller` the
Zenoh node uses; `planning.control.make_controller`) at the scenario's
controller rate, moves robots with
`planning.kinematics.integrate` and obstacles with
`planning.scenario.ObstacleScript`, and records a `planning.metrics.SimLog`; the
metrics are `planning.metrics.compute_metrics` of the scenario and the log (re-exported
here), so a live run that records the same arrays gets the same metrics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
from planning.metrics import (
    RobotMetrics,
    SimLog,
    compute_metrics,
    max_miss_distance,
    obstacle_contacts,
    polyline_length,
)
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

#: ``retask(q, robot_id, t, pos)`` -> next goal (x, y) [m] or None (see `run_scenarios`).
Retask = Callable[[int, str, float, np.ndarray], "tuple[float, float] | None"]

#: State codes of `SimLog.state`: the controller's `STATES`, then the other robot states a plugin
#: controller may report (`planning.vocabulary.RobotState`).
SIM_STATES: tuple[str, ...] = STATES + tuple(s.value for s in RobotState if s.value not in STATES)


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
    planned_len = np.asarray([polyline_length(path(key)) for key in keys], float)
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
        metrics = compute_metrics(sc, log, goal_tolerance=params.goal_tolerance,
                                  reached_tolerance=params.track_goal_tolerance if params.safety else None)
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


