"""A live run replayed in simulated time under the timing it measured.

A live run (`clients.live.run_live`) and the simulated-time run of the same
scenario differ by the schedule: in the simulation the controller ticks on
time and its command reaches the robot at once; live, each command answers a
pose one transport hop old, arrives some milliseconds later, and on a busy
machine the controller, the robots' process or the obstacle publisher is
sometimes held up. An evasion between a wall and an oncoming obstacle is
sensitive to that schedule: the same law under a few late commands ends
closer to the wall.

`replay_timed` takes the schedule out of the comparison. It re-runs the
recorded live run with the simulator's own parts, the robot model of
`clients.sim_robot.SimFleet` (same integration, same 0.25 s step cap, same
command timeout) and the controller `planning.controller.Controller` (the
law the node runs), at exactly the live instants:

* the robots step at the live robot ticks (wall clock);
* every controller tick that reached a robot is recomputed at its live
  stamp, from the *replayed* pose at the live ``pose_t`` it answered and the
  obstacle positions the publisher had sent by then, with the path the node
  had published by then and the pose's age as the node's wall rule counts it;
* its command takes effect at the robot tick at which the live command
  arrived, with the validity horizon the node gave it
  (`planning.safety.command_horizon` of that pose age): the robot drives it
  until the horizon, then brakes, as the live robot did.

Commands the node sent without a control step (state stale, planning or
failed: zeros, decided by its wall-clock timeouts) are applied as they were.
What remains between the live log and its replay is what the loop itself
does: codecs, frames, parameters, which obstacle message a tick saw. A live
loop that computes the law is reproduced to within 1 mm to 6 cm at load 10-12
(docs/testing.md); a wrong frame or parameter, or a node that steers on a
stale track, is not. A command lost on the way is not seen either (the replay
applies what the robot heard): the comparison with the simulated-time run
covers that.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.sim_robot import SimFleet, SimRobot
from planning.controller import Controller, Tracks
from planning.safety import command_horizon
from planning.scenario import Scenario
from planning.vocabulary import RobotState

__all__ = ["replay_timed"]

#: Command states the node sends without a control step (zeros: a stale pose, a plan pending, a failure);
#: the replay applies the live command for these, since they follow the node's wall-clock timeouts.
_NO_STEP = frozenset({RobotState.STALE, RobotState.PLANNING, RobotState.FAILED})


def replay_timed(scenario: Scenario, params: Any, robots_out: Mapping[str, Any], obst_out: Mapping[str, Any],
                 t_go: float, path_msgs: Mapping[str, Sequence[bytes]], *, cmd_timeout: float,
                 first: int, command_delay_s: float = 0.025, settle_s: float = 3.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Robot positions of the live run re-simulated under its own measured schedule.

    Parameters
    ----------
    scenario : Scenario
        The scenario that ran live.
    params : ControllerParams
        The controller parameters the node ran (``scenario.controller_params(mode)``).
    robots_out : mapping
        The robots' process log (`clients.sim_robot.run_fleet_process`): ``ids``, ``t`` (tick wall
        times [s]), ``states`` (rows x, y, yaw, vx, vy per robot) and ``commands`` (per robot, every
        command heard as (arrival wall [s], vx, vy, v, w, pose_t, state, sender stamp t)).
    obst_out : mapping
        The obstacle publisher's log: ``ids``, ``wall`` (publication wall times [s]), ``pos`` and
        ``vel`` ((M, 2) per publication [m, m/s], NaN while absent).
    t_go : float
        Wall time [s] of script time 0.
    path_msgs : mapping
        Robot id -> every encoded `clients.protocol.PathMsg` the node published for it, in order.
    cmd_timeout : float
        The robots' command timeout [s] (a robot without a fresh command stops after it).
    first : int
        Index of the first robot tick of the run (the one just before "go").
    command_delay_s : float
        The node's ``NodeOptions.command_delay_s`` [s] (its default): with the tick's stamp, the pose's
        stamp and the command's arrival it gives each recomputed step the pose age the node's wall rule
        used (`planning.control.batch.RobotBatch.pose_age`: from the pose's receipt until the command
        acts, here the tick's start minus the pose's stamp, plus the tick's compute and hop up to a
        period, plus this delay).
    settle_s : float
        The live run stops once its robots have arrived; a replay a little slower than live has not
        quite arrived by then. Robots the replay has not brought within ``params.goal_tolerance`` of
        their goals by the last live tick go on for at most this long [s] on the nominal schedule (a
        robot tick every ``scenario.dt``, a control step every controller period from the replayed
        pose, its command acting at once with the pose age ``command_delay_s``, the obstacles of the
        publisher's last message), so that arrival is judged on where the replay was going rather
        than where the live log stopped. 0: stop with the live log.

    Returns
    -------
    t : ndarray (T + S,)
        Sample times [s] from "go": the live robot ticks from ``first``, then the S settling ticks
        (none when the replay had arrived where the live log stops).
    pos : ndarray (T + S, N, 2)
        Replayed positions [m], world frame, robots in the scenario's order.
    """
    ids = [r.id for r in scenario.robots]
    col = [robots_out["ids"].index(rid) for rid in ids]
    all_walls = np.asarray(robots_out["t"], float)
    all_rows = np.asarray(robots_out["states"], float).reshape(-1, len(robots_out["ids"]), 5)[:, col]
    walls, rows = all_walls[first:], all_rows[first:]
    robots = [SimRobot(r.id, float(rows[0, q, 0]), float(rows[0, q, 1]), float(rows[0, q, 2]),
                       kinematics=r.kinematics, max_speed=r.max_speed, radius=r.radius,
                       max_turn_rate=params.max_yaw_rate) for q, r in enumerate(scenario.robots)]
    fleet = SimFleet(None, robots, cmd_timeout=cmd_timeout, record=False, follow_owner=False)
    fleet.velocities = rows[0, :, 3:5].copy()
    ctrl = Controller(params, scenario.grid)
    for r in scenario.robots:
        ctrl.set_robot(r.id, radius=r.radius, max_speed=r.max_speed, kinematics=r.kinematics)
    paths = {rid: sorted((m.t, np.asarray(m.waypoints, float)) for m in map(P.PathMsg.decode, msgs))
             for rid, msgs in path_msgs.items()}
    current_path: dict[str, float] = {}

    # every controller tick that reached a robot: sender stamp -> [(arrival wall, robot, pose_t, held)],
    # held: the live command where the node sent it without a control step (`_NO_STEP`), else None
    ticks: dict[float, list[tuple[float, int, float, np.ndarray | None]]] = {}
    for q, rid in enumerate(ids):
        for wall, *cmd, pose_t, st, stamp in robots_out["commands"][robots_out["ids"].index(rid)]:
            if wall >= walls[0] and np.isfinite(pose_t):
                held = np.asarray(cmd, float) if st in _NO_STEP else None
                ticks.setdefault(float(stamp), []).append((float(wall), q, float(pose_t), held))
    order = sorted(ticks)
    ow = np.asarray(obst_out["wall"], float)
    m = len(obst_out["ids"])
    opos = np.asarray(obst_out["pos"], float).reshape(len(ow), m, 2) if len(ow) else np.zeros((0, m, 2))
    ovel = np.asarray(obst_out["vel"], float).reshape(len(ow), m, 2) if len(ow) else np.zeros((0, m, 2))
    col_o = [list(obst_out["ids"]).index(o.id) for o in scenario.obstacles]
    radius = np.asarray([o.radius for o in scenario.obstacles], float)
    obstacles = (ow, opos[:, col_o], ovel[:, col_o], radius, [o.id for o in scenario.obstacles])

    # robot tick wall -> replayed rows (N, 5); ticks before the run are as recorded
    replayed: dict[float, np.ndarray] = {float(w): all_rows[k] for k, w in enumerate(all_walls[:first])}
    pending: list[tuple[float, int, np.ndarray]] = []
    dt_ctrl = 1.0 / float(scenario.rate_hz)
    out = np.zeros((len(walls), len(ids), 2))
    j = 0
    for k, w in enumerate(walls):
        # the controller ticks whose every answered pose has been replayed: compute their commands
        while j < len(order) and all(p in replayed for _, _, p, _ in ticks[order[j]]):
            stamp = order[j]
            poses = {ids[q]: replayed[p][q] for _, q, p, held in ticks[stamp] if held is None}
            ages = {ids[q]: max(stamp - p, 0.0) + min(max(wall - stamp, 0.0), dt_ctrl) + command_delay_s
                    for wall, q, p, held in ticks[stamp] if held is None}
            cmd = {}
            if poses:
                for rid in poses:
                    _set_path(ctrl, rid, paths.get(rid, []), stamp, current_path)
                seen_by = max(stamp, *(p for _, _, p, _ in ticks[stamp]))
                res = ctrl.step(stamp - t_go, poses, _tracks_at(*obstacles, seen_by), dt_ctrl, pose_age=ages)
                cmd = {rid: np.concatenate([res.cmd_xy[i], res.cmd_vw[i]]) for i, rid in enumerate(res.ids)}
            # a stepped command carried the validity horizon the node's safety layer gave it (its
            # `_horizons`: the wall rule's budget for that pose's age); a held one none
            horizon = {}
            if params.safety:
                for rid, age in ages.items():
                    hold, brake = command_horizon(dt_ctrl, params.max_accel, age)
                    horizon[rid] = (float(hold), float(brake))
            pending.extend((wall, q, cmd[ids[q]], (p, *horizon[ids[q]]) if ids[q] in horizon else None)
                           if held is None else (wall, q, held, None)
                           for wall, q, p, held in ticks[stamp])
            j += 1
        pending.sort(key=lambda e: e[0])
        while pending and pending[0][0] <= w:    # commands the live robot had heard by this tick
            _, q, c, horizon = pending.pop(0)
            fleet.apply_command(ids[q], vx=c[0], vy=c[1], v=c[2], w=c[3], now=w, horizon=horizon)
        fleet.step(now=w, wall=w)
        replayed[float(w)] = np.column_stack([fleet.positions, fleet.yaw, fleet.velocities])
        out[k] = fleet.positions
    tail_t, tail = _settle(scenario, params, ctrl, fleet, obstacles, float(walls[-1]) if len(walls) else t_go,
                           t_go, dt_ctrl, command_delay_s, settle_s)
    return np.concatenate([walls - t_go, tail_t]), np.concatenate([out, tail])


def _settle(scenario: Scenario, params: Any, ctrl: Controller, fleet: SimFleet, obstacles: tuple, w: float,
            t_go: float, dt_ctrl: float, command_delay_s: float, settle_s: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """`replay_timed`'s settling ticks: (times from "go" [s], positions (S, N, 2) [m])."""
    ids = [r.id for r in scenario.robots]
    goals = np.asarray([r.goal for r in scenario.robots], float)
    period = float(scenario.dt)
    times: list[float] = []
    rows: list[np.ndarray] = []
    end, next_step = w + settle_s, w
    while w + period <= end + 1e-9 and (np.hypot(*(fleet.positions - goals).T) > params.goal_tolerance).any():
        w += period
        if w >= next_step - 1e-9:
            poses = {rid: np.concatenate([fleet.positions[q], [fleet.yaw[q]], fleet.velocities[q]])
                     for q, rid in enumerate(ids)}
            res = ctrl.step(w - t_go, poses, _tracks_at(*obstacles, w), dt_ctrl,
                            pose_age=dict.fromkeys(ids, command_delay_s))
            hold, brake = command_horizon(dt_ctrl, params.max_accel, command_delay_s)
            for i, rid in enumerate(res.ids):
                fleet.apply_command(rid, vx=res.cmd_xy[i, 0], vy=res.cmd_xy[i, 1], v=res.cmd_vw[i, 0],
                                    w=res.cmd_vw[i, 1], now=w,
                                    horizon=(w, float(hold), float(brake)) if params.safety else None)
            next_step += dt_ctrl
        fleet.step(now=w, wall=w)
        times.append(w - t_go)
        rows.append(fleet.positions.copy())
    return np.asarray(times, float), np.asarray(rows, float).reshape(-1, len(ids), 2)


def _set_path(ctrl: Controller, rid: str, msgs: list, stamp: float, current: dict[str, float]) -> None:
    """Give ``rid`` the newest path the node had published by ``stamp`` (if it changed)."""
    have = [(t, wp) for t, wp in msgs if t <= stamp] or msgs[:1]
    if have and current.get(rid) != have[-1][0]:
        current[rid] = have[-1][0]
        ctrl.set_path(rid, have[-1][1])


def _tracks_at(ow: np.ndarray, opos: np.ndarray, ovel: np.ndarray, radius: np.ndarray, ids: list[str],
              by: float) -> Tracks:
    """The obstacles of the publisher's last message sent by wall time ``by``."""
    k = int(np.searchsorted(ow, by, side="right")) - 1
    here = np.isfinite(opos[k, :, 0]) if k >= 0 else np.zeros(len(ids), bool)
    if not here.any():
        return Tracks.empty()
    names = [i for i, h in zip(ids, here, strict=True) if h]
    return Tracks(opos[k, here], ovel[k, here], radius[here], names)
