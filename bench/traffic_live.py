"""Fleet traffic live (`lodestar bench traffic-live`): the traffic instances through the real stack.

`lodestar bench traffic` runs the instances of issue 10 in the simulator only (simulated time). This
benchmark runs the same instances through the live loop, in real time, exactly as ``lodestar scenario run
--live`` does (`clients.live.run_live`): a Zenoh router in this process on a free loopback port, the
controller node as a ``lodestar controller`` subprocess (the scenario's map as its default map, its rate and
mode, fleet coordination on), the robots as a spawned `clients.sim_robot.SimFleet` at 1 / dt, goals over
Zenoh; the recorded ground truth is measured by the simulator's own `planning.simulate.compute_metrics`.
Each instance also runs in the simulator (same file, coordination on), and the two rows stand side by side.

(a) **One-shot** (`bench.traffic.ONESHOT`: corridor 4+4, doors 16, ring 6, warehouse 25 / 50 / 100,
narrow aisles 100; robots r = 0.25 m at 0.5 m/s, predictive mode, 20 Hz): success (every robot arrives,
none touches a wall or another robot), arrived, makespan and sum of costs [s], contacts (robot pairs,
walls), the **max command gap** (the longest interval between two fresh commands a robot received between
its first command and its arrival [s]; 1 / rate in the simulator) and the **first move** (goal sent ->
first non-zero command, the global plan plus the coordinator's answer [s]). Live rows also carry what the
run measured of its own punctuality: the node's ticks and **missed ticks** (its own count, printed by
``lodestar controller`` at exit), the robots' process's longest tick gap, the measured slack
(`clients.live.measured_slack`), why the run was not punctual (`clients.live.punctual`), and the load
average before and after.

(b) **Lifelong** (``--only lifelong``): ``lodestar fleet --tasks lifelong`` (a subprocess, batched poses,
random starts and a new random goal at each arrival) against a ``lodestar controller`` subprocess on the
0.9 m-aisle warehouse of `bench.traffic.lifelong_world` (or the bundled one, or a map file) for
``--lifelong-duration`` s of real time: tasks per minute (goals reached within the duration, from the
statuses; the fleet's own count over duration + finish beside it), contacts, the fleet's max command gap, and
robots that went more than 30 s without progress (0.5 m closer to the goal or a task done, from the
statuses this process hears: ``distance`` and ``goal_id``), with and without the time in state
``waiting``; beside it the simulator's `bench.traffic.lifelong_run` of the same map, robot count and
duration (its own seeded tasks, so the figures compare in kind, not run for run).

    lodestar bench traffic-live [--only oneshot|lifelong] [--instances NAME,...] [--no-sim]
                                [--lifelong-map narrow|warehouse|FILE] [--lifelong-robots 30]
                                [--lifelong-duration 120] [--save DIR] [--json [PATH]]
    lodestar bench traffic-live --coordinator-replay DIR/RUN    # a kept run through a Coordinator

Real time: the default set takes about 25 minutes (the instances' makespans, 60-400 s each, plus start-up).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table
from planning.scenario import Scenario, load_scenario

__all__ = ["INSTANCES", "contact_onsets", "lifelong_live", "main", "measure", "oneshot_live",
           "coordinator_replay", "robot_contact_onsets", "save_log", "scenario_doc", "short_corridor"]

#: ``lodestar controller``'s last line: "lodestar controller: T ticks, M missed deadlines, ..."
_TICKS_RE = re.compile(r"(\d+) ticks, (\d+) missed deadlines")
#: Its tick timing line: interval between tick starts and tick duration, p50 / p99 / max [ms].
_TIMING_RE = re.compile(r"tick interval p50 ([\d.]+) p99 ([\d.]+) max ([\d.]+) ms, "
                        r"tick duration p50 ([\d.]+) p99 ([\d.]+) max ([\d.]+) ms")
#: The node's latency compensation (`planning.control.latency`): mean and largest prediction horizon [ms].
_PRED_RE = re.compile(r"poses predicted ([\d.]+) ms ahead on average, at most ([\d.]+) ms")

#: A robot without progress for this long [s] counts as deadlocked (issue 10), as in `bench.traffic`.
DEADLOCK_S = 30.0
PROGRESS_M = 0.5


def short_corridor(per_room: int = 1) -> dict[str, Any]:
    """The smallest instance (for the smoke test, not in the default set): two 3 x 3.5 m rooms joined by
    a 1.5 m corridor 0.9 m wide (y 1.3-2.2 m), ``per_room`` robots of r = 0.25 m in each room swap rooms."""
    from planning.traffic.instances import RADIUS, SPEED

    w, h, lo, hi = 7.5, 3.5, 1.3, 2.2
    rects = [[0, 0, w, 0.2], [0, h - 0.2, w, h], [0, 0, 0.2, h], [w - 0.2, 0, w, h],
             [3.0, 0, 4.5, lo], [3.0, hi, 4.5, h]]
    spots = [(2.0, 1.75), (1.0, 0.9), (1.0, 2.6)][:per_room]
    robots = []
    for k, (x, y) in enumerate(spots):
        for rid, s, g in ((f"w{k}", (x, y), (w - x, y)), (f"e{k}", (w - x, y), (x, y))):
            robots.append({"id": rid, "start": list(s), "goal": list(g), "max_speed": SPEED,
                           "radius": RADIUS})
    return {"name": f"traffic: short corridor ({per_room} + {per_room} robots, 1.5 m x 0.9 m)", "dt": 0.05,
            "duration": 90, "controller": {"mode": "predictive", "rate_hz": 20},
            "map": {"width": w, "height": h, "resolution": 0.05, "rects": rects}, "robots": robots}


def _instances() -> dict[str, Callable[[], Any]]:
    from bench.traffic import ONESHOT

    return {**ONESHOT, "short corridor 1+1": short_corridor}


#: Instance name -> maker (a scenario dict or a `Scenario`); the default set is `bench.traffic.ONESHOT`'s.
INSTANCES: tuple[str, ...] = ("corridor 4+4", "doors 16", "ring 6", "warehouse 25", "warehouse 50",
                              "warehouse 100", "narrow aisles 100")


def scenario_doc(name: str, work: Path) -> dict[str, Any]:
    """The scenario JSON object of instance ``name`` (a generated map is written to ``work`` as JSON and
    referenced by ``map_file``, so the live controller plans on the same cells)."""
    from planning.maps import grid_to_json

    made = _instances()[name]()
    if not isinstance(made, Scenario):
        return made
    sc = made
    path = work / (re.sub(r"\W+", "-", name) + "-map.json")
    path.write_text(json.dumps(grid_to_json(sc.grid)))
    robots = [{"id": r.id, "start": [float(r.start[0]), float(r.start[1])],
               "goal": [float(r.goal[0]), float(r.goal[1])], "max_speed": float(r.max_speed),
               "radius": float(r.radius)} for r in sc.robots]
    return {"name": sc.name, "dt": sc.dt, "duration": sc.duration,
            "controller": {"mode": str(sc.mode), "rate_hz": sc.rate_hz}, "map_file": str(path),
            "robots": robots}


# --------------------------------------------------------------------------- measuring a run


def measure(res: Any) -> dict[str, Any]:
    """The figures of one `planning.simulate.ScenarioResult` (simulated or live), measured alike.

    Returns success, arrived, robot-robot contacts (pairs), wall contacts, makespan and sum of costs [s]
    (None unless all arrived), ``max_cmd_gap_s`` (over robots, the longest interval between two fresh
    commands from a robot's first command to its arrival or the end [s]) and ``first_move_s`` (over
    robots, the latest first non-zero command after the goals went out [s])."""
    ttg = [m.time_to_goal for m in res.robots if m.time_to_goal is not None]
    lg = res.log
    gaps, first = [], []
    for q in range(len(lg.robot_ids)):
        fresh = np.isfinite(lg.cmd[:, q, 0])
        reached = res.robots[q].time_to_goal
        end = len(lg.t) if reached is None else int(np.searchsorted(lg.t, reached, side="right"))
        ts = lg.t[:end][fresh[:end]]
        if len(ts) >= 2:
            gaps.append(float(np.diff(ts).max()))
        moving = fresh & (np.hypot(np.nan_to_num(lg.cmd[:, q, 0]), np.nan_to_num(lg.cmd[:, q, 1])) > 1e-3)
        if moving.any():
            first.append(float(lg.t[int(np.argmax(moving))]))
    all_in = len(ttg) == len(res.robots)
    return {"success": bool(res.success), "arrived": sum(m.reached for m in res.robots),
            "robot_contacts": sum(m.robot_collisions for m in res.robots) // 2,
            "wall_contacts": sum(m.wall_collisions for m in res.robots),
            "makespan_s": max(ttg) if all_in and ttg else None, "soc_s": float(sum(ttg)) if all_in else None,
            "max_cmd_gap_s": max(gaps) if gaps else None, "first_move_s": max(first) if first else None,
            "final_states": {str(k): int(v) for k, v in zip(*np.unique(res.final_state, return_counts=True),
                                                            strict=True)} if len(res.final_state) else {}}


def contact_onsets(sc: Scenario, res: Any, limit: int = 50) -> list[dict[str, Any]]:
    """Every wall contact's onset (clearance < 0, as `planning.metrics`) in run ``res`` of ``sc``, at most
    ``limit``: robot, time [s], depth [m] and duration [s], speed [m/s], whether it is inside a passage,
    the age of the robot's newest command [s], the largest gap between fresh commands in the 2 s before, and
    ``over_wall_bound_2s``: of the fresh commands in those 2 s, how many approached the nearest wall
    (along the clearance gradient at the robot's true position) faster than the safety layer's wall rule
    allows at that position (`planning.safety.wall_speed` with the default ``max_accel`` and
    ``safety_gap_walls``, one tick of hold): the node computed them on a pose older than the one they acted
    at."""
    from planning.controller import ControllerParams
    from planning.metrics import _clearance
    from planning.safety import wall_speed
    from planning.traffic.passages import passage_map

    lg = res.log
    pm = passage_map(sc.grid, float(lg.robot_radius.max()))
    cp, hold, e = ControllerParams(), float(sc.dt), 0.5 * sc.grid.resolution
    out = []
    for q, rid in enumerate(lg.robot_ids):
        p = lg.pos[:, q]
        clear = _clearance(sc.grid, p) - lg.robot_radius[q]
        c = clear < 0
        fresh = np.isfinite(lg.cmd[:, q, 0])
        ft = lg.t[fresh]
        for k in np.flatnonzero(c[1:] & ~c[:-1]) + 1:
            win = np.flatnonzero(fresh & (lg.t >= lg.t[k] - 2.0) & (lg.t <= lg.t[k]))
            pw = p[win]
            grad = np.stack([_clearance(sc.grid, pw + d) - _clearance(sc.grid, pw - d)
                             for d in ([e, 0.0], [0.0, e])], axis=1) / (2.0 * e)
            approach = -(lg.cmd[win, q] * grad).sum(axis=1)
            bound = wall_speed(clear[win] - cp.safety_gap_walls, cp.max_accel, hold)
            over = int((approach > bound + 1e-3).sum())
            t = float(lg.t[k])
            end = k
            while end < len(c) - 1 and c[end]:
                end += 1
            j = int(np.searchsorted(ft, t, side="right")) - 1
            before = ft[(ft >= t - 2.0) & (ft <= t)]
            i, jj = sc.grid.world_to_cells(p[k:k + 1])[0]
            inside = 0 <= jj < pm.label.shape[0] and 0 <= i < pm.label.shape[1] and pm.label[jj, i] > 0
            dt = max(float(lg.t[k] - lg.t[k - 1]), 1e-6)
            out.append({"robot": rid, "t_s": round(t, 2), "depth_m": round(float(-clear[k:end + 1].min()), 3),
                        "duration_s": round(float(lg.t[end] - t), 2),
                        "speed_m_s": round(float(np.hypot(*(p[k] - p[k - 1])) / dt), 2),
                        "in_passage": bool(inside),
                        "cmd_age_s": round(t - float(ft[j]), 3) if j >= 0 else None,
                        "max_cmd_gap_2s": round(float(np.diff(before).max()), 3) if len(before) > 1
                        else None, "over_wall_bound_2s": f"{over}/{len(win)}"})
    return sorted(out, key=lambda o: o["t_s"])[:limit]


def robot_contact_onsets(res: Any, limit: int = 50) -> list[dict[str, Any]]:
    """Every robot-robot contact's onset (centre distance below the sum of the radii, as `planning.metrics`)
    in run ``res``, at most ``limit``: the pair, time [s], depth [m], duration [s], both robots' speeds
    [m/s] and controller states at the onset."""
    from planning.simulate import SIM_STATES

    lg = res.log
    p, r = lg.pos, lg.robot_radius
    out = []
    n = len(lg.robot_ids)
    for a in range(n):
        d = np.hypot(*(p[:, a + 1:] - p[:, a:a + 1]).transpose(2, 0, 1))   # (T, n - a - 1)
        c = d < (r[a] + r[a + 1:])[None, :]
        for k, j in zip(*np.nonzero(c[1:] & ~c[:-1]), strict=True):
            k, b = int(k) + 1, a + 1 + int(j)
            end = k
            while end < len(c) - 1 and c[end, j]:
                end += 1
            dt = max(float(lg.t[k] - lg.t[k - 1]), 1e-6)
            sp = [round(float(np.hypot(*(p[k, q] - p[k - 1, q])) / dt), 2) for q in (a, b)]
            st = [SIM_STATES[int(lg.state[k, q])] if lg.state is not None else None for q in (a, b)]
            out.append({"robots": [lg.robot_ids[a], lg.robot_ids[b]], "t_s": round(float(lg.t[k]), 2),
                        "depth_m": round(float((r[a] + r[b] - d[k:end + 1, j]).max()), 3),
                        "duration_s": round(float(lg.t[end] - lg.t[k]), 2), "speeds_m_s": sp, "states": st})
    return sorted(out, key=lambda o: o["t_s"])[:limit]


def save_log(path: Path, res: Any) -> None:
    """Write the run's log to ``path`` (.npz: t, pos, cmd, state, goal, robot_ids, robot_radius,
    final_state), for a post-mortem (`numpy.load`)."""
    lg = res.log
    np.savez_compressed(path, t=lg.t, pos=lg.pos, cmd=lg.cmd, state=lg.state, goal=lg.goal,
                        robot_ids=np.asarray(lg.robot_ids), robot_radius=lg.robot_radius,
                        final_state=np.asarray(res.final_state))


def _controller_counts(log_path: Path) -> dict[str, Any]:
    """Ticks and missed ticks from ``lodestar controller``'s last lines, its tick timing (the interval between
    tick starts and the tick's duration, p50 / p99 / max [ms]), and its latency compensation's mean
    and largest prediction horizon [ms] (None where it did not print them; the prediction line only with
    ``LODESTAR_PREDICT_POSES=true``)."""
    keys = ("tick_interval_p50_ms", "tick_interval_p99_ms", "tick_interval_max_ms", "tick_p50_ms",
            "tick_p99_ms", "tick_max_ms")
    out: dict[str, Any] = {"ticks": None, "missed_ticks": None, "prediction_mean_ms": None,
                           "prediction_max_ms": None, **dict.fromkeys(keys)}
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        return out
    found = _TICKS_RE.findall(text)
    if found:
        out["ticks"], out["missed_ticks"] = (int(v) for v in found[-1])
    timing = _TIMING_RE.findall(text)
    if timing:
        out.update(zip(keys, (float(v) for v in timing[-1]), strict=True))
    pred = _PRED_RE.findall(text)
    if pred:
        out["prediction_mean_ms"], out["prediction_max_ms"] = (float(v) for v in pred[-1])
    return out


def _load() -> float:
    return round(os.getloadavg()[0], 2)


# --------------------------------------------------------------------------- one-shot


def oneshot_live(name: str, *, sim: bool = True, say: Callable[[str], None] = lambda s: None,
                 save: Path | None = None) -> list[dict[str, Any]]:
    """Rows for instance ``name``: the simulator's (if ``sim``) and the live run's (see the module
    docstring); with ``save`` (a directory) the live run's log (`save_log`), the scenario and the
    controller's log go there. Raises `clients.live.LiveError` if a live process does not come up."""
    from clients.live import measured_slack, punctual, run_live
    from planning.simulate import run_scenarios

    rows = []
    with tempfile.TemporaryDirectory(prefix="lodestar-traffic-live-") as tmp:
        work = Path(tmp)
        doc = scenario_doc(name, work)
        sc = load_scenario(doc)
        if sim:
            t0 = time.perf_counter()
            res = run_scenarios([sc], coordination=True)[0]
            rows.append({"instance": name, "run": "simulated", "robots": len(sc.robots), **measure(res),
                         "wall_s": round(time.perf_counter() - t0, 1)})
            say(f"{name}: simulated {rows[-1]['arrived']}/{len(sc.robots)} arrived")
        timing: dict[str, Any] = {}
        load0, t0 = _load(), time.perf_counter()
        # no attraction replay: response_time is not reported here, and the replay (one single-robot step
        # per command) took minutes after a 50-robot run
        live = run_live(doc, workdir=work, timing=timing, coordination=True, progress=say,
                        replay_attraction=False)
        wall = time.perf_counter() - t0
        counts = _controller_counts(work / "controller.log")
        slack = timing.get("slack", measured_slack(sc, live))
        ft = [np.diff(live.log.t[np.isfinite(live.log.cmd[:, q, 0])]) for q in range(len(sc.robots))]
        gaps = np.concatenate(ft) if ft else np.zeros(0)
        rows.append({"instance": name, "run": "live", "robots": len(sc.robots), **measure(live),
                     **counts, "robot_tick_gap_max_s": timing.get("robot_gap_max"),
                     "pose_age_max_s": timing.get("pose_age_max"),
                     "slack_max_s": max(slack.values()) if slack else 0.0, "not_punctual": punctual(timing),
                     "cmd_gap_p99_s": float(np.percentile(gaps, 99)) if len(gaps) else None,
                     "cmd_gaps_over_0_25_s": int((gaps > 0.25).sum()), "cmd_gaps": int(len(gaps)),
                     "wall_contact_onsets": contact_onsets(sc, live),
                     "robot_contact_onsets": robot_contact_onsets(live),
                     "load_before": load0, "load_after": _load(), "wall_s": round(wall, 1)})
        say(f"{name}: live {rows[-1]['arrived']}/{len(sc.robots)} arrived, missed ticks "
            f"{counts['missed_ticks']}")
        if save is not None:
            save.mkdir(parents=True, exist_ok=True)
            stem = re.sub(r"\W+", "-", name) + time.strftime("-%H%M%S")
            save_log(save / f"{stem}.npz", live)
            if "map_file" in doc and Path(doc["map_file"]).parent == work:   # generated: kept (work goes)
                kept = save / f"{stem}-map.json"
                kept.write_text(Path(doc["map_file"]).read_text())
                doc = {**doc, "map_file": str(kept)}
            (save / f"{stem}.json").write_text(json.dumps(doc))
            ctrl = (work / "controller.log").read_text(errors="replace")
            (save / f"{stem}-controller.log").write_text(ctrl)
            rows[-1]["saved"] = str(save / f"{stem}.npz")
    return rows


# --------------------------------------------------------------------------- lifelong


class _Progress:
    """Per robot, the longest time without progress, from the statuses (``distance``, ``goal_id``)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.robots: dict[str, dict[str, Any]] = {}
        self.waits: dict[str, int] = {}
        #: (robot, goal_id) -> when its "reached" status was first heard [monotonic s]
        self.arrivals: dict[tuple[str, str | None], float] = {}
        self.first: float | None = None

    def on_status(self, sample: Any) -> None:
        from clients import protocol as P  # noqa: N812

        try:
            st = P.Status.decode(bytes(sample.payload.to_bytes()))
        except P.ProtocolError:
            return
        rid = str(sample.key_expr).rsplit("/", 1)[-1]
        self.feed(rid, time.monotonic(), st.state, st.goal_id, st.distance)

    def feed(self, rid: str, now: float, state: str, goal_id: str | None, distance: float | None) -> None:
        """One status of ``rid`` received at ``now`` [monotonic s]."""
        with self.lock:
            if self.first is None:
                self.first = now
            if state == "reached":
                self.arrivals.setdefault((rid, goal_id), now)
            r = self.robots.get(rid)
            if r is None:
                r = self.robots[rid] = {"goal": goal_id, "ref": distance, "since": now, "last": now,
                                        "nowait": 0.0, "worst": 0.0, "worst_nowait": 0.0, "state": state}
            prev = r["state"]
            if prev not in ("waiting", "reached"):   # queued for a turn, or parked at its goal: not stuck
                r["nowait"] += now - r["last"]
            r["last"], r["state"] = now, state
            if state == "waiting":
                self.waits[rid] = self.waits.get(rid, 0) + 1
            if prev == "reached":   # parked until now: a new stretch starts here
                r["goal"], r["ref"], r["since"], r["nowait"] = goal_id, distance, now, 0.0
                return
            progressed = goal_id != r["goal"] or state == "reached" or (
                distance is not None and r["ref"] is not None and distance <= r["ref"] - PROGRESS_M)
            if r["ref"] is None:
                r["ref"] = distance
            if progressed:
                r["worst"] = max(r["worst"], now - r["since"])
                r["worst_nowait"] = max(r["worst_nowait"], r["nowait"])
                r["goal"], r["ref"], r["since"], r["nowait"] = goal_id, distance, now, 0.0

    def arrived_within(self, seconds: float) -> int:
        """Goals reached within ``seconds`` of the first status heard."""
        with self.lock:
            return 0 if self.first is None else sum(t - self.first <= seconds for t in self.arrivals.values())

    def summary(self, now: float) -> dict[str, Any]:
        with self.lock:
            worst, nowait = [], []
            for r in self.robots.values():
                open_ = r["state"] != "reached"          # the stretch still running at the end counts too
                worst.append(max(r["worst"], now - r["since"] if open_ else 0.0))
                tail = now - r["last"] if r["state"] != "waiting" else 0.0
                nowait.append(max(r["worst_nowait"], r["nowait"] + tail if open_ else 0.0))
            return {"robots_heard": len(self.robots),
                    "deadlocked": int(sum(w > DEADLOCK_S for w in worst)),
                    "stuck_not_waiting": int(sum(w > DEADLOCK_S for w in nowait)),
                    "longest_without_progress_s": round(max(worst), 1) if worst else None,
                    "robots_that_waited": len(self.waits)}


def _lifelong_grid(name: str) -> Any:
    from bench.traffic import lifelong_world
    from planning.maps import load_map

    if name in ("narrow", "warehouse"):
        return lifelong_world(name)
    return load_map(name)


def lifelong_live(map_name: str, robots: int, duration: float, *, finish: float = 30.0, seed: int = 0,
                  sim: bool = True, say: Callable[[str], None] = lambda s: None) -> list[dict[str, Any]]:
    """Rows of ``lodestar fleet --tasks lifelong`` live and (``sim``) the simulator's lifelong run."""
    import zenoh

    from clients import protocol as P  # noqa: N812
    from clients.procs import child_process, controller_command, lodestar_command
    from clients.zenoh_config import free_port, make_config
    from planning.maps import grid_to_json
    from planning.traffic.instances import RADIUS, SPEED

    grid = _lifelong_grid(map_name)
    label = {"narrow": "narrow 0.9 m aisles"}.get(map_name, map_name)
    rows = []
    if sim:
        from bench.traffic import lifelong_run

        t0 = time.perf_counter()
        s = lifelong_run(grid, robots, duration, True, seed)
        rows.append({"map": label, "run": "simulated", "robots": robots, "duration_s": duration,
                     "tasks": s["tasks"], "tasks_per_min": round(s["tasks_per_min"], 1),
                     "robot_contacts": s["robot_contacts"], "wall_contacts": s["wall_contacts"],
                     "deadlocked": int(s["deadlocked"]), "stuck_not_waiting": int(s["stuck_not_waiting"]),
                     "min_tasks": s["min_tasks"], "max_cmd_gap_s": 0.05,
                     "wall_s": round(time.perf_counter() - t0, 1)})
        say(f"lifelong {label} {robots}: simulated {rows[-1]['tasks_per_min']} tasks/min")
    with tempfile.TemporaryDirectory(prefix="lodestar-traffic-lifelong-") as tmp:
        work = Path(tmp)
        map_file = work / "map.json"
        map_file.write_text(json.dumps(grid_to_json(grid)))
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        watch = _Progress()
        load0 = _load()
        fleet_argv = lodestar_command(
            "fleet", "--connect", endpoint, "--map-file", str(map_file), "--robots", str(robots),
            "--goals", "random", "--tasks", "lifelong", "--duration", repr(float(duration)),
            "--finish", repr(float(finish)), "--rate", "20", "--radius", repr(RADIUS),
            "--max-speed", repr(SPEED), "--seed", str(seed), "--batched", "--json")
        with open(work / "controller.log", "w") as ctrl_log, \
                zenoh.open(make_config("router", listen=[endpoint])) as session:
            sub = session.declare_subscriber(P.STATUS_SUB, watch.on_status)
            try:
                with child_process(controller_command([endpoint], rate_hz=20, mode="predictive",
                                                      default_map=str(map_file), data_dir=work),
                                   stdout=ctrl_log):
                    _wait_for_controller(session, 60.0)
                    say(f"lifelong {label} {robots}: live, fleet for {duration:g} s + {finish:g} s")
                    t0 = time.perf_counter()
                    out = subprocess.run(fleet_argv, capture_output=True, text=True,
                                         timeout=duration + finish + 120, stdin=subprocess.DEVNULL)
                    wall = time.perf_counter() - t0
                    stall = watch.summary(time.monotonic())
                    in_window = watch.arrived_within(duration)
            finally:
                sub.undeclare()
        counts = _controller_counts(work / "controller.log")
        try:
            doc = json.loads(out.stdout)
        except ValueError:
            raise RuntimeError(f"lodestar fleet gave no JSON (exit {out.returncode}): "
                               f"{out.stderr.strip()[-400:]}") from None
        fs = doc["summary"]
        tasks = [r.get("tasks_done", 0) for r in doc["robots"]]
        rows.append({"map": label, "run": "live", "robots": robots, "duration_s": duration,
                     "tasks": in_window, "tasks_per_min": round(60.0 * in_window / duration, 1),
                     "fleet_tasks_done": fs["tasks_done"], "fleet_tasks_per_minute": fs["tasks_per_minute"],
                     "robot_contacts": fs["collisions"]["robot"], "wall_contacts": fs["collisions"]["wall"],
                     **stall, "min_tasks": min(tasks) if tasks else None,
                     "max_cmd_gap_s": fs["max_cmd_gap_s"],
                     "cmd_latency_p99_ms": fs.get("cmd_latency_p99_ms"),
                     "contact_robots": [r["id"] for r in doc["robots"] if r.get("collided")],
                     "dropped_commands": fs.get("dropped_commands"), **counts,
                     "fleet_exit": out.returncode, "load_before": load0, "load_after": _load(),
                     "wall_s": round(wall, 1)})
        say(f"lifelong {label} {robots}: live {rows[-1]['tasks_per_min']} tasks/min, missed ticks "
            f"{counts['missed_ticks']}")
    return rows


def _wait_for_controller(session: Any, timeout_s: float) -> None:
    from clients import protocol as P  # noqa: N812
    from clients.live import LiveError

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if list(session.liveliness().get(P.ALIVE_CONTROLLER_SUB, timeout=1.0)):
            return
        time.sleep(0.2)
    raise LiveError(f"the controller node did not come up within {timeout_s:g} s")


# --------------------------------------------------------------------------- the coordinator beside a tick


def coordinator_replay(stem: Path, period_s: float = 0.05, alone_s: float = 5.0) -> dict[str, Any]:
    """Does a `planning.traffic.Coordinator` on its own thread hold a tick thread up?

    Replays a run kept by ``--save`` (``stem``.npz and ``stem``.json): every robot's global plan, its
    ``set_goal``, then ``update`` every 0.1 s with the recorded positions (as the node's worker does, but as
    fast as it goes: the worst case), while a ticker at ``period_s`` on another thread measures how late it
    wakes; the same ticker alone for ``alone_s`` first. Returns the replay's wall and CPU time [s] and the two
    ticker lateness distributions (p50 / p99 / max [ms])."""
    from planning import guidance
    from planning.traffic import Coordinator, TrafficParams

    d = np.load(stem.with_suffix(".npz"))
    sc = load_scenario(json.loads(stem.with_suffix(".json").read_text()))
    ids, t, pos = [str(v) for v in d["robot_ids"]], d["t"], d["pos"]
    routes = {r.id: np.asarray(guidance.plan_with_clearance(sc.grid, tuple(r.start), tuple(r.goal),
                                                            radius=r.radius, clearance=0.1).waypoints, float)
              for r in sc.robots}

    def ticker(until: Callable[[], bool], out: list[float]) -> None:
        k, t0 = 1, time.perf_counter()
        while not until():
            target = t0 + k * period_s
            time.sleep(max(0.0, target - time.perf_counter()))
            out.append(time.perf_counter() - target)
            k += 1

    def dist(a: list[float]) -> dict[str, float]:
        return {"p50_ms": round(float(np.percentile(a, 50)) * 1e3, 1),
                "p99_ms": round(float(np.percentile(a, 99)) * 1e3, 1), "max_ms": round(max(a) * 1e3, 1),
                "ticks": len(a)}

    alone: list[float] = []
    end = time.perf_counter() + alone_s
    ticker(lambda: time.perf_counter() >= end, alone)
    beside: list[float] = []
    done = threading.Event()
    cpu: list[float] = []

    def coordinate() -> None:
        try:
            co = Coordinator(sc.grid, float(d["robot_radius"].max()), TrafficParams())
            c0 = time.thread_time()
            for r in sc.robots:
                co.set_goal(r.id, routes[r.id], t=0.0, max_speed=float(r.max_speed), radius=float(r.radius))
            for tt in np.arange(0.1, float(t[-1]), 0.1):
                k = int(np.searchsorted(t, tt))
                co.update(float(tt), {rid: pos[k, q] for q, rid in enumerate(ids)})
            cpu.append(time.thread_time() - c0)
        finally:
            done.set()

    tk = threading.Thread(target=ticker, args=(done.is_set, beside), daemon=True)
    w0 = time.perf_counter()
    th = threading.Thread(target=coordinate, daemon=True)
    tk.start()
    th.start()
    th.join()
    tk.join()
    return {"run": stem.name, "robots": len(ids), "run_s": round(float(t[-1]), 1),
            "replay_wall_s": round(time.perf_counter() - w0, 2),
            "replay_cpu_s": round(cpu[0], 2) if cpu else None,
            "ticker_alone": dist(alone), "ticker_beside_coordinator": dist(beside), "load": _load()}


# --------------------------------------------------------------------------- CLI

_ONESHOT_COLS = ["instance", "run", "robots", "success", "arrived", "robot_contacts", "wall_contacts",
                 "makespan_s", "soc_s", "max_cmd_gap_s", "first_move_s", "missed_ticks", "ticks",
                 "tick_interval_p99_ms", "tick_p99_ms", "robot_tick_gap_max_s", "load_before", "load_after",
                 "wall_s"]
_LIFELONG_COLS = ["map", "run", "robots", "duration_s", "tasks_per_min", "tasks", "min_tasks",
                  "robot_contacts", "wall_contacts", "deadlocked", "stuck_not_waiting",
                  "longest_without_progress_s", "max_cmd_gap_s", "missed_ticks", "ticks", "load_before",
                  "load_after"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench traffic-live", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", choices=["oneshot", "lifelong"], default=None, help="run one part only")
    p.add_argument("--instances", default=",".join(INSTANCES), metavar="NAME,...",
                   help=f"one-shot instances (default all of: {', '.join(INSTANCES)}; "
                   "also: short corridor 1+1)")
    p.add_argument("--no-sim", dest="sim", action="store_false", help="skip the simulator's rows")
    p.add_argument("--lifelong-map", default="narrow", metavar="narrow|warehouse|FILE",
                   help="lifelong map (default narrow: the 0.9 m-aisle warehouse of bench traffic)")
    p.add_argument("--lifelong-robots", type=int, default=30, metavar="N",
                   help="lifelong robots (default 30)")
    p.add_argument("--lifelong-duration", type=float, default=120.0, metavar="S",
                   help="lifelong time with new goals [s] (default 120), then --lifelong-finish to finish")
    p.add_argument("--lifelong-finish", type=float, default=30.0, metavar="S", help="default 30 s")
    p.add_argument("--seed", type=int, default=0, help="seed of the lifelong tasks (default 0)")
    p.add_argument("--save", type=Path, default=None, metavar="DIR",
                   help="keep each one-shot live run in DIR: its log (.npz), scenario (.json, and its map) "
                   "and the controller's log")
    p.add_argument("--coordinator-replay", type=Path, default=None, metavar="RUN",
                   help="only replay a run kept by --save (RUN: its path without .npz) through a Coordinator "
                   "on a thread beside a 20 Hz ticker, and report how late the ticker wakes")
    add_json_argument(p)
    args = p.parse_args(argv)
    if args.coordinator_replay is not None:
        stem = args.coordinator_replay
        stem = stem.with_suffix("") if stem.suffix == ".npz" else stem
        if not stem.with_suffix(".npz").is_file() or not stem.with_suffix(".json").is_file():
            print(f"lodestar bench traffic-live: --coordinator-replay: no {stem}.npz and .json (from --save)",
                  file=sys.stderr)
            return 2
        got = coordinator_replay(stem)
        text = (f"{got['run']}: {got['robots']} robots, {got['run_s']} s replayed in "
                f"{got['replay_wall_s']} s ({got['replay_cpu_s']} s CPU); 20 Hz ticker lateness alone "
                f"{got['ticker_alone']}, beside the coordinator {got['ticker_beside_coordinator']} "
                f"(load {got['load']})")
        emit({"benchmark": "traffic-live coordinator replay", **got}, text, args.json)
        return 0
    known = _instances()
    names = [n.strip() for n in args.instances.split(",") if n.strip()]
    bad = [n for n in names if n not in known]
    if bad:
        print(f"lodestar bench traffic-live: unknown instance {bad[0]!r} (known: {', '.join(known)})",
              file=sys.stderr)
        return 2
    if args.lifelong_robots < 1 or not args.lifelong_duration > 0 or not args.lifelong_finish >= 0:
        print("lodestar bench traffic-live: --lifelong-robots must be >= 1, --lifelong-duration > 0 and "
              "--lifelong-finish >= 0", file=sys.stderr)
        return 2
    if args.lifelong_map not in ("narrow", "warehouse") and not Path(args.lifelong_map).is_file():
        print(f"lodestar bench traffic-live: --lifelong-map: no such file {args.lifelong_map!r}",
              file=sys.stderr)
        return 2

    def say(line: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')} load {_load()}] {line}", file=sys.stderr, flush=True)

    started, load0 = time.perf_counter(), _load()
    oneshot, lifelong, errors = [], [], []
    if args.only in (None, "oneshot"):
        for n in names:
            try:
                got = oneshot_live(n, sim=args.sim, say=say, save=args.save)
                oneshot += got
                for row in got:   # every row as soon as it is measured (a long run may be cut short)
                    say("row " + json.dumps(row, default=float))
            except Exception as exc:  # noqa: BLE001 - one instance's failure is reported, the rest still run
                errors.append(f"{n}: {exc}")
                say(f"{n}: {exc}")
    if args.only in (None, "lifelong"):
        try:
            lifelong = lifelong_live(args.lifelong_map, args.lifelong_robots, args.lifelong_duration,
                                     finish=args.lifelong_finish, seed=args.seed, sim=args.sim, say=say)
            for row in lifelong:
                say("row " + json.dumps(row, default=float))
        except Exception as exc:  # noqa: BLE001
            errors.append(f"lifelong: {exc}")
            say(f"lifelong: {exc}")
    parts = []
    if oneshot:
        parts.append(format_table(oneshot, _ONESHOT_COLS, "One-shot, simulated and live (times [s])"))
    if lifelong:
        parts.append(format_table(lifelong, _LIFELONG_COLS, "Lifelong: lodestar fleet --tasks lifelong"))
    parts += [f"ERROR {e}" for e in errors]
    emit({"benchmark": "traffic-live", "oneshot": oneshot, "lifelong": lifelong, "errors": errors,
          "load_before": load0, "load_after": _load(), "loadavg_end": [round(v, 2) for v in os.getloadavg()],
          "seconds": round(time.perf_counter() - started, 1)}, "\n\n".join(parts), args.json)
    return 1 if errors else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
