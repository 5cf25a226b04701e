"""The live scenario runner: a scenario file through the real Zenoh loop, in real time.

`run_live` runs a scenario (docs/architecture.md section 7) with every part in its own
process: this process hosts the Zenoh router (router mode on a free loopback
port) and sends the goals; the controller node is ``lodestar controller`` (a
subprocess, at the scenario's controller rate and mode, with the scenario's
map as its default map); the robots are a spawned `clients.sim_robot.SimFleet`
(integrated at the scenario's rate 1 / dt); the obstacles are a spawned
`clients.obstacles.ObstaclePublisher`. Script time 0 is the moment the goals
go out.

What each process recorded is merged into a `planning.simulate.SimLog`
(robot ground truth at the robots' ticks, obstacle positions interpolated to
those instants, the commands the robots received) and the metrics come from
`planning.simulate.compute_metrics`, the simulator's own function, so the two
runs are measured identically. The only reconstructed column is the
attraction direction (``SimLog.att``, used by response_time): the node does
not publish its force terms, so the robots' recorded poses, at exactly the
poses each command answered (``Command.pose_t``), are replayed through the
same `planning.controller.Controller` with the path the node published; the
attraction depends only on position and anchor, not on the obstacles.

Agreement with the simulated-time run (measured, see the README): reached and
collided equal; time_to_goal within 0.5 s + 3 %, distances (path_length,
min_separation, min_clearance, avoidance_distance) within 0.25 m + 3 %,
response_time within 0.3 s. Measured on a 1 m/s robot passing a 1 m/s
oncoming obstacle at 0.5 m offset next to a wall block, the largest
differences over three runs were 0.3 s, 0.20 m path length, 0.14 m
separation, 0.16 m clearance and 0.12 m avoidance distance; at 0.8 m offset
under 0.1 s and 0.1 m. Live differs by the messaging latency (a command
answers a pose one transport hop old), by the robots' and the controller's
ticks not being phase-locked, and by the plan taking a few milliseconds
before the robots move.

Those tolerances hold for a run whose processes were scheduled on time (and
`clients.live_replay.replay_timed` replays any run under its own measured
timing, which the live run then matches within centimetres whatever the load). On a
busy machine a run also differs by the time its parts were held up, and the
run measures that itself: `measured_slack` (the time a robot went without a
fresh command beyond two periods, a pure delay that `compare` adds to
time_to_goal and response_time) and `punctual` (a robot or obstacle process
that was itself held up, which changes where the two meet: such a run
measures the scheduler, not the loop). A controller held up for 1.5 s
(SIGSTOP) made time_to_goal 1.56 s longer with a measured slack of 1.48 s;
the robots' process held up for 1.3 s made it 3.8 s longer and the
separation 1 m smaller (`punctual` names it).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing as mp
import os
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.live_replay import replay_timed
from clients.obstacles import run_obstacles_process
from clients.procs import child_process, controller_command, stop_child
from clients.sim_robot import run_fleet_process
from clients.zenoh_config import free_port, make_config
from planning.controller import STATES, Controller, Tracks
from planning.errors import InvalidRequest, LodestarError
from planning.guidance import plan_with_clearance
from planning.maps import grid_to_json
from planning.scenario import Scenario, load_scenario
from planning.simulate import ScenarioResult, SimLog, compute_metrics

__all__ = ["CMD_TIMEOUT_S", "TOLERANCES", "LiveError", "compare", "measured_slack", "punctual", "run_live"]

log = logging.getLogger(__name__)

#: Agreement of a live run with the simulated-time run of the same file (see the module docstring):
#: metric -> (absolute, relative) tolerance; |live - sim| <= abs + rel * |sim|.
TOLERANCES: dict[str, tuple[float, float]] = {
    "time_to_goal": (0.5, 0.03),
    "path_length": (0.25, 0.03),
    "min_separation": (0.25, 0.03),
    "min_clearance": (0.25, 0.03),
    "avoidance_distance": (0.25, 0.03),
    "response_time": (0.3, 0.0),
}

#: The simulated robots' command timeout in a live run [s] (`clients.sim_robot.SimFleet`).
CMD_TIMEOUT_S = 0.5

#: Metrics that a stall can only make larger in the live run, and so take `measured_slack` on top.
_DELAYED = ("time_to_goal", "response_time")


class LiveError(LodestarError):
    """A part of the live loop did not start or answer in time."""

    code = "LIVE_LOOP_FAILED"


def _initial_yaw(scenario: Scenario, params: Any) -> list[float]:
    # The simulator points each robot along its first path segment (planning.simulate); a live robot
    # is placed the same way so that differential-drive runs start alike.
    out = []
    for r in scenario.robots:
        yaw = 0.0
        if r.kinematics == "diff-drive":
            wp = plan_with_clearance(scenario.grid, r.start, r.goal, radius=r.radius,
                                     clearance=params.path_clearance, planner=r.planner)
            if wp.ok and len(wp.waypoints) >= 2:
                d = wp.waypoints[1] - wp.waypoints[0]
                yaw = math.atan2(d[1], d[0])
        out.append(yaw)
    return out


class _Watch:
    """Statuses and paths heard by the runner (callbacks store and return)."""

    def __init__(self) -> None:
        self.status: dict[str, bytes] = {}
        self.paths: dict[str, list[bytes]] = {}
        self.controller_up = threading.Event()

    def on_status(self, sample: Any) -> None:
        self.status[str(sample.key_expr)] = sample.payload.to_bytes()

    def on_path(self, sample: Any) -> None:
        self.paths.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

    def on_alive(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self.controller_up.set()


def run_live(source: str | os.PathLike | Mapping[str, Any], *, mode: str | None = None,
             timeout_s: float | None = None, startup_timeout_s: float = 60.0,
             progress: Callable[[str], None] | None = None, workdir: str | os.PathLike | None = None,
             timing: dict[str, Any] | None = None, coordination: bool = True,
             replay_attraction: bool = True) -> ScenarioResult:
    """Run a scenario through the live Zenoh loop and measure it like the simulator.

    Parameters
    ----------
    source : path or mapping
        A scenario file or its parsed JSON (`planning.scenario.load_scenario`).
    mode : str, optional
        Controller mode overriding the file's.
    timeout_s : float, optional
        Wall-time limit of the run itself [s] (default: the scenario's duration + 5 s).
    startup_timeout_s : float, optional
        How long the processes may take to come up [s].
    progress : callable, optional
        Called with a short line now and then.
    workdir : path, optional
        Where the map file, the controller's store and its log go (default: a temporary directory).
    timing : dict, optional
        Filled with what the run measured of its own punctuality:
        ``robot_gap_max`` and ``obstacle_gap_max`` (the longest interval
        between two ticks of the robots' and of the obstacle publisher's
        process after "go" [s]), ``periods`` (their nominal periods [s]) and
        ``slack`` (`measured_slack`), ``pose_age_max`` (the oldest pose a command answered, at its
        arrival [s]) and, with ``replay_attraction``, ``replay`` (the `ScenarioResult` of this run
        replayed in simulated time under its own measured timing, `clients.live_replay.replay_timed`)
        and ``replay_deviation_m`` (the largest distance between a live and a replayed robot position
        [m]). See `punctual`.
    coordination : bool
        The controller's fleet traffic coordination (default on; off: ``--no-coordination``).
    replay_attraction : bool
        Reconstruct ``SimLog.att`` (for response_time) by replaying every command's pose through a
        `Controller`, and with ``timing`` replay the run under its own timing (default). Off: ``att``
        stays NaN, response_time None and ``timing`` has no replay; for fleets, where the replay (one
        single-robot step per command) costs minutes after the run, and the traffic layer's path changes
        (not replayed) take part.

    Returns
    -------
    planning.simulate.ScenarioResult
        Metrics of `planning.simulate.compute_metrics` over the recorded log.

    Raises
    ------
    InvalidRequest
        For a scenario the live loop cannot run (controller parameter overrides:
        the node takes only the mode and the rate).
    LiveError
        If a process does not come up or answer in time.
    """
    doc: Any = os.fspath(source) if isinstance(source, str | os.PathLike) else dict(source)
    scenario = load_scenario(doc)
    params = scenario.controller_params(mode)
    if scenario.params:
        raise InvalidRequest(f"--live runs the controller node with its default parameters; the scenario "
                             f"overrides {', '.join(sorted(scenario.params))}")
    say = progress or (lambda line: log.info("%s", line))
    limit = float(timeout_s) if timeout_s is not None else scenario.duration + 5.0
    ctx = mp.get_context("spawn")
    with contextlib.ExitStack() as stack:
        work = Path(workdir) if workdir is not None else Path(stack.enter_context(tempfile.TemporaryDirectory(
            prefix="lodestar-live-")))
        map_file = work / "scenario-map.json"
        map_file.write_text(json.dumps(grid_to_json(scenario.grid)))
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        client = {"mode": "client", "connect": [endpoint]}
        import zenoh

        session = stack.enter_context(zenoh.open(make_config("router", listen=[endpoint])))
        watch = _Watch()
        subs = [session.declare_subscriber(P.STATUS_SUB, watch.on_status),
                session.declare_subscriber(P.PATH_SUB, watch.on_path),
                session.liveliness().declare_subscriber(P.ALIVE_CONTROLLER_SUB, watch.on_alive, history=True)]
        stack.callback(lambda: [s.undeclare() for s in subs])
        ctrl_log = stack.enter_context(open(work / "controller.log", "w"))  # noqa: SIM115 (closed by the stack)
        stack.enter_context(child_process(
            controller_command([endpoint], rate_hz=scenario.rate_hz, mode=params.mode,
                               default_map=str(map_file), data_dir=str(work),
                               extra=() if coordination else ("--no-coordination",)),
            stdout=ctrl_log))
        stop, go = ctx.Event(), ctx.Event()
        t_go = ctx.Value("d", 0.0)
        robots_q, obst_q = ctx.Queue(), ctx.Queue()
        robots_ready, obst_ready = ctx.Event(), ctx.Event()
        yaw = _initial_yaw(scenario, params)
        robots = [{"id": r.id, "x": float(r.start[0]), "y": float(r.start[1]), "yaw": yaw[k],
                   "kinematics": r.kinematics, "max_speed": r.max_speed, "radius": r.radius,
                   "max_turn_rate": params.max_yaw_rate} for k, r in enumerate(scenario.robots)]
        budget = startup_timeout_s + limit + 30.0
        procs = [
            ctx.Process(target=run_fleet_process, name="lodestar-live-robots", kwargs=dict(
                conf_json=client, robots=robots, duration=budget, rate_hz=1.0 / scenario.dt,
                cmd_timeout=CMD_TIMEOUT_S, result_queue=robots_q, ready=robots_ready, stop=stop)),
            ctx.Process(target=run_obstacles_process, name="lodestar-live-obstacles", kwargs=dict(
                conf_json=client, scenario_doc=doc, t_go=t_go, go=go, stop=stop, duration=budget,
                result_queue=obst_q, ready=obst_ready)),
        ]
        for pr in procs:
            pr.start()
            stack.callback(stop_child, pr)
        stack.callback(stop.set)
        deadline = time.monotonic() + startup_timeout_s
        for what, ev in (("robots", robots_ready), ("obstacle publisher", obst_ready),
                         ("controller node", watch.controller_up)):
            if not ev.wait(max(0.0, deadline - time.monotonic())):
                raise LiveError(f"the {what} did not come up within {startup_timeout_s:g} s "
                                f"(controller log: {work / 'controller.log'})")
        say(f"live: router {endpoint}, controller at {scenario.rate_hz:g} Hz ({params.mode}), "
            f"{len(robots)} robot(s) at {1 / scenario.dt:g} Hz, {len(scenario.obstacles)} obstacle(s)")
        # the goals: re-sent until the controller acknowledges each with a status
        goal_ids = {r.id: f"{r.id}-{uuid.uuid4().hex[:6]}" for r in scenario.robots}
        goals = {r.id: P.Goal(float(r.goal[0]), float(r.goal[1]), None, float(r.radius), float(r.max_speed),
                              r.kinematics, goal_ids[r.id], r.planner).encode() for r in scenario.robots}
        pubs = {rid: session.declare_publisher(P.goal_key(rid)) for rid in goals}
        stack.callback(lambda: [p.undeclare() for p in pubs.values()])
        t_go.value = time.time()
        go.set()
        started = time.monotonic()
        last_send = dict.fromkeys(goals, -math.inf)
        states: dict[str, str] = {}
        stuck_since: dict[str, float] = {}
        last_line = started
        while True:
            now = time.monotonic()
            for key, payload in list(watch.status.items()):
                rid = key.rsplit("/", 1)[-1]
                with contextlib.suppress(P.ProtocolError):
                    st = P.Status.decode(payload)
                    if rid in goals and st.goal_id == goal_ids[rid]:
                        states[rid] = st.state
            for rid, payload in goals.items():
                if rid not in states and now - last_send[rid] >= 0.5:
                    pubs[rid].put(payload)
                    last_send[rid] = now
            for rid in goals:
                if states.get(rid) == "stuck":
                    stuck_since.setdefault(rid, now)
                else:
                    stuck_since.pop(rid, None)
            done = [states.get(rid) in ("reached", "failed") or
                    now - stuck_since.get(rid, math.inf) >= 2 * params.stuck_time for rid in goals]
            if all(done):
                break
            if now - started >= limit:
                say(f"live: time limit of {limit:g} s reached")
                break
            if now - last_line >= 5.0:
                last_line = now
                say(f"live: t = {now - started:5.1f} s, " + ", ".join(
                    f"{rid} {states.get(rid, '-')}" for rid in goals))
            time.sleep(0.05)
        # a last few robot ticks, so the sample where the goal was reached is in the log
        time.sleep(max(2 * scenario.dt, 0.1))
        stop.set()
        try:
            robots_out = robots_q.get(timeout=30)
            obst_out = obst_q.get(timeout=30)
        except Exception as exc:
            raise LiveError(f"a live process did not report its log: {exc!r}") from exc
        paths = {}
        for key, payloads in watch.paths.items():
            with contextlib.suppress(P.ProtocolError):
                paths[key.rsplit("/", 1)[-1]] = np.asarray(P.PathMsg.decode(payloads[0]).waypoints, float)
        final = [states.get(r.id, "idle") for r in scenario.robots]
    simlog = _merge(scenario, params, robots_out, obst_out, float(t_go.value), paths, replay_attraction)
    reached_tol = params.track_goal_tolerance if params.safety else None  # as the simulator (arrival)
    metrics = compute_metrics(scenario, simlog, goal_tolerance=params.goal_tolerance,
                              reached_tolerance=reached_tol)
    final = [s if s in STATES else "navigating" for s in final]
    result = ScenarioResult(scenario.name, params.mode, metrics, final, float(simlog.t[-1]) if len(simlog.t)
                            else 0.0, simlog)
    if timing is not None:
        ow = np.asarray(obst_out["wall"], float)
        ow = ow[ow >= float(t_go.value)]
        timing.update(robot_gap_max=float(np.diff(simlog.t).max()) if len(simlog.t) > 1 else 0.0,
                      obstacle_gap_max=float(np.diff(ow).max()) if len(ow) > 1 else 0.0,
                      periods={"robots": float(scenario.dt), "controller": 1.0 / float(scenario.rate_hz)},
                      slack=measured_slack(scenario, result))
        ages = [wall - pose_t for entries in robots_out["commands"] for wall, *_, pose_t, _st, _t in entries
                if wall >= float(t_go.value) and np.isfinite(pose_t)]
        timing["pose_age_max"] = float(max(ages, default=0.0))
    if timing is not None and replay_attraction:
        path_msgs = {key.rsplit("/", 1)[-1]: msgs for key, msgs in watch.paths.items()}
        t_rep, pos = replay_timed(scenario, params, robots_out, obst_out, float(t_go.value), path_msgs,
                                  cmd_timeout=CMD_TIMEOUT_S,
                                  first=_first_sample(np.asarray(robots_out["t"], float), float(t_go.value)))
        replay_log = _extended(simlog, t_rep, pos)
        replay_metrics = compute_metrics(scenario, replay_log, goal_tolerance=params.goal_tolerance,
                                         reached_tolerance=reached_tol)
        timing["replay"] = ScenarioResult(scenario.name, params.mode, replay_metrics, final,
                                          float(t_rep[-1]) if len(t_rep) else 0.0, replay_log)
        # the deviation over the live samples (the replay's settling ticks have no live peer)
        n = len(simlog.t)
        timing["replay_deviation_m"] = float(np.hypot(*(pos[:n] - simlog.pos).T).max()) if n else 0.0
    return result


def _extended(log: SimLog, t: np.ndarray, pos: np.ndarray) -> SimLog:
    """``log`` with the replayed positions ``pos`` and the replay's settling ticks past its end.

    The settling samples (``t`` beyond ``log.t``) have no command or attraction (NaN), keep the last
    state and see no obstacle (NaN: the publisher's log had ended)."""
    extra = len(t) - len(log.t)

    def pad(a: np.ndarray | None, fill: Any) -> np.ndarray | None:
        if a is None or extra == 0:
            return a
        tail = (np.repeat(a[-1:], extra, axis=0) if fill is None
                else np.full((extra, *a.shape[1:]), fill, a.dtype))
        return np.concatenate([a, tail])

    return SimLog(**{**log.__dict__, "t": np.asarray(t, float), "pos": pos, "cmd": pad(log.cmd, np.nan),
                     "att": pad(log.att, np.nan), "track_pos": pad(log.track_pos, np.nan),
                     "state": pad(log.state, None), "safety_changed": pad(log.safety_changed, False)})


#: A robot process tick later than this [s] integrates less than the time that passed
#: (`clients.sim_robot.SimFleet.step` caps a step at 0.25 s), so its run left real time.
_ROBOT_STEP_CAP_S = 0.25


def punctual(timing: Mapping[str, Any]) -> list[str]:
    """Why a live run's parts were not run on time (empty: they were), from `run_live`'s ``timing``.

    `measured_slack` accounts for a controller or transport that was held up
    (the robot drives on, then stands still: a pure delay). It cannot account
    for a robot or obstacle process that was held up itself: a robot whose
    tick came later than its 0.25 s integration cap stood still while the
    obstacle moved on, and an obstacle publisher silent for longer than
    `CMD_TIMEOUT_S` let its track go stale while its script time moved on;
    either changes where robot and obstacle meet, so the run no longer
    measures the loop but the machine's scheduler.
    """
    why = []
    if timing.get("robot_gap_max", 0.0) > _ROBOT_STEP_CAP_S:
        why.append(f"the robots' process was held up {timing['robot_gap_max']:.3f} s (its step caps at "
                   f"{_ROBOT_STEP_CAP_S:g} s)")
    if timing.get("obstacle_gap_max", 0.0) > CMD_TIMEOUT_S:
        why.append(f"the obstacle publisher was held up {timing['obstacle_gap_max']:.3f} s")
    return why


def _first_sample(walls: np.ndarray, t_go: float) -> int:
    """Index of the robots' tick just before "go" (their state at t = 0)."""
    keep = walls >= t_go
    return max(int(np.argmax(keep)) - 1, 0) if keep.any() else 0


def _merge(scenario: Scenario, params: Any, robots_out: dict, obst_out: dict, t_go: float,
           paths: dict[str, np.ndarray], replay: bool = True) -> SimLog:
    """The `SimLog` of a live run: robot ticks after "go" as samples, everything else put onto them."""
    ids = [r.id for r in scenario.robots]
    col = [robots_out["ids"].index(rid) for rid in ids]
    walls = np.asarray(robots_out["t"], float)
    rows = np.asarray(robots_out["states"], float).reshape(len(walls), -1, 5)[:, col]
    first = _first_sample(walls, t_go)
    walls, rows = walls[first:], rows[first:]
    t = walls - t_go
    T, n = len(t), len(ids)
    pos = rows[:, :, :2]

    # obstacles, interpolated to the robot samples while present
    mids = [o.id for o in scenario.obstacles]
    ocol = [obst_out["ids"].index(m) for m in mids]
    ow = np.asarray(obst_out["wall"], float) - t_go
    opos = (np.asarray(obst_out["pos"], float).reshape(len(ow), -1, 2)[:, ocol] if len(ow)
            else np.zeros((0, len(mids), 2)))
    track_pos = np.full((T, len(mids), 2), np.nan)
    for m in range(len(mids)):
        present = np.isfinite(opos[:, m, 0]) if len(ow) else np.zeros(0, bool)
        if present.sum() >= 1:
            tw, pm = ow[present], opos[present, m]
            inside = (t >= tw[0]) & (t <= tw[-1] + 1e-9)
            track_pos[inside, m, 0] = np.interp(t[inside], tw, pm[:, 0])
            track_pos[inside, m, 1] = np.interp(t[inside], tw, pm[:, 1])
    start = obst_out.get("start_time", {})
    track_start = np.asarray([start.get(m, np.nan) for m in mids], float)

    # commands as received, at the first robot tick at or after their arrival
    cmd = np.full((T, n, 2), np.nan)
    att = np.full((T, n, 2), np.nan)
    state = np.zeros((T, n), np.int64)
    code_of = {s: k for k, s in enumerate(STATES)}
    for q, rid in enumerate(ids):
        entries = robots_out["commands"][robots_out["ids"].index(rid)]
        if not entries:
            continue
        # Replay the poses each command answered through the same controller, for the attraction alone.
        replayer = Controller(params, scenario.grid) if replay else None
        spec = scenario.robots[q]
        path = paths.get(rid)
        if replayer is not None:
            replayer.set_robot(rid, radius=spec.radius, max_speed=spec.max_speed, kinematics=spec.kinematics)
            if path is not None and len(path):
                replayer.set_path(rid, path)
        by_stamp = {float(w): rows[k, q] for k, w in enumerate(walls)} if replay else {}
        dt_ctrl = 1.0 / scenario.rate_hz
        code = code_of["navigating"]
        for wall, vx, vy, _v, _w, pose_t, st, *_ in entries:
            k = int(np.searchsorted(walls, wall, side="left"))
            if k >= T or wall < t_go:
                continue
            cmd[k, q] = (vx, vy)
            pose = by_stamp.get(float(pose_t))
            if replayer is not None and pose is not None and path is not None and len(path):
                out = replayer.step(float(pose_t) - t_go, {rid: pose}, Tracks.empty(), dt_ctrl)
                att[k, q] = out.f_att[0]
            code = code_of.get(st, code) if st else code
            state[k:, q] = code
    return SimLog(
        t=t, robot_ids=ids, robot_radius=np.asarray([r.radius for r in scenario.robots], float),
        goal=np.asarray([r.goal for r in scenario.robots], float), pos=pos, cmd=cmd, att=att,
        track_ids=mids, track_radius=np.asarray([o.radius for o in scenario.obstacles], float),
        track_pos=track_pos, track_start=track_start, state=state,
        paths=[paths.get(rid, np.zeros((0, 2))) for rid in ids],
        safety_changed=np.zeros((T, n), bool))  # the wire carries no safety info; planned length from paths


def measured_slack(scenario: Scenario, live: ScenarioResult) -> dict[str, float]:
    """Per robot, the time [s] a live run lost to delays it measured itself (0 on a punctual run).

    `TOLERANCES` hold for a run whose processes were scheduled on time. A live
    run on a busy machine can be held up: the controller skips ticks, the
    transport or a process is descheduled for a while, and the robot drives on
    its last command until `CMD_TIMEOUT_S` and then stands still (a robot
    process that is itself held up loses the time beyond its 0.25 s
    integration cap). Every such delay shows in the log the run recorded: as a
    gap between consecutive robot samples that carry a fresh command. A gap of
    up to two periods (the slower of the controller's and the robots' period)
    is ordinary jitter; whatever a gap exceeds that by is time the robot was
    not driven as in the simulation. The slack of a robot is the sum of those
    excesses from the moment the goals went out (the wait for the first
    command counts too) to the sample where it reached its goal (or the end).

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run (its controller rate and robot step ``dt``).
    live : ScenarioResult
        `run_live`'s result (its ``log`` is the recorded run).

    Returns
    -------
    dict
        robot id -> slack [s]; `compare` adds it to the tolerance of the
        metrics a delay can only increase (time_to_goal, response_time).
    """
    lg = live.log
    ordinary = 2.0 * max(1.0 / float(scenario.rate_hz), float(scenario.dt))
    goal_tol = scenario.controller_params(live.mode).goal_tolerance
    out = {}
    for q, rid in enumerate(lg.robot_ids):
        dg = np.hypot(*(lg.pos[:, q] - lg.goal[q]).T)
        hit = np.flatnonzero(dg <= goal_tol + 1e-9)
        end = int(hit[0]) if len(hit) else len(lg.t) - 1
        fresh = np.isfinite(lg.cmd[: end + 1, q, 0])
        stamps = np.concatenate([[0.0], lg.t[: end + 1][fresh], [lg.t[end]]])
        gaps = np.diff(stamps)
        out[rid] = float(np.clip(gaps - ordinary, 0.0, None).sum())
    return out


def compare(sim: ScenarioResult | Mapping[str, Any], live: ScenarioResult | Mapping[str, Any], *,
            slack: Mapping[str, float] | None = None) -> list[str]:
    """Disagreements between a simulated and a live run under `TOLERANCES` (empty: they agree).

    Takes `ScenarioResult` objects or their ``to_json()`` objects (docs/architecture.md section 7).
    ``slack`` (robot id -> s, from `measured_slack`) widens the tolerance of
    time_to_goal and response_time by the delays the live run measured, in the
    live-is-later direction only: a live run faster than the simulation by
    more than `TOLERANCES` still disagrees.
    """
    a_rows = (sim.to_json() if isinstance(sim, ScenarioResult) else sim)["robots"]
    b_rows = (live.to_json() if isinstance(live, ScenarioResult) else live)["robots"]
    problems = []
    if [a["id"] for a in a_rows] != [b["id"] for b in b_rows]:
        return [f"robot ids differ: {[a['id'] for a in a_rows]} vs {[b['id'] for b in b_rows]}"]
    for a, b in zip(a_rows, b_rows, strict=True):
        for name in ("reached", "collided"):
            if a[name] != b[name]:
                problems.append(f"{a['id']}: {name} sim {a[name]} live {b[name]}")
        extra = float((slack or {}).get(a["id"], 0.0))
        for name, (tol_abs, tol_rel) in TOLERANCES.items():
            x, y = a.get(name), b.get(name)
            if x is None and y is None:
                continue
            if x is None or y is None:
                problems.append(f"{a['id']}: {name} sim {x} live {y}")
                continue
            tol = tol_abs + tol_rel * abs(x)
            late = extra if name in _DELAYED and y > x else 0.0
            if abs(x - y) > tol + late:
                more = f" + measured delay {late:.3g} s" if late else ""
                problems.append(f"{a['id']}: {name} sim {x:.4g} live {y:.4g} (tolerance {tol_abs:g} + "
                                f"{tol_rel:.0%}{more})")
    return problems
