"""`lodestar bench failover`: a worker killed or hung, or the router restarted, while a sharded fleet drives.

Set-up (all on loopback, multicast scouting off, every session with the 1 s lease):

- a Zenoh router on a free port: in this process, or for the ``router`` fault a ``lodestar router``
  process (`Router`);
- two (``--workers``) ``lodestar controller --connect ... --id wN`` processes sharing the fleet by rendezvous
  hashing (``service.sharding``);
- a `bench._probe_fleet.ProbeFleet` of ``--robots`` holonomic robots (0.2 m, 1 m/s), each following only
  its owner and recording every command it hears, on one of two route sets (``--routes``):
  ``lanes`` (east- and westbound lanes across a walled map: robots of the two workers pass, never cross)
  or ``cross`` (random starts and goals 8-16 m apart on the 40 x 25 m warehouse, `cross_routes`: robots
  of different workers meet in the aisles and on the open floor).

Faults, one run each, at ``--fault-at`` seconds after the goals:

- ``kill``: SIGKILL one worker (its token vanishes within milliseconds);
- ``hang``: SIGSTOP one worker, SIGCONT it ``--hang-for`` seconds later (its token vanishes after the lease;
  when it wakes it must not fight the new owners);
- ``router``: SIGKILL the router, start it again on the same port ``--router-down`` seconds later; the
  workers and the fleet are clients nobody restarts (they reconnect, `clients.zenoh_config.RECONNECT`);
- ``stall``: a starved worker, made on purpose: SIGSTOP one worker for ``--stall-for`` seconds (well under
  the lease: nobody takes its robots over), ``--stalls`` times, every ``--stall-every`` seconds. Its robots
  hear nothing meanwhile, and the commands of a tick the stop caught midway arrive that much late: what a
  worker on a box at load 8-18 did now and then (docs/sharding.md "Crossing crowds"), on any box.

Reported per fault: robots arrived, robot-robot and wall collisions (each with its time and the robots'
workers, ``contacts``), ``max_cmd_gap_s`` (longest gap between followed commands of any robot, goal <= 0.5 s
after a kill and 1.5 s after a hang), the longest time two workers' command streams for one robot
overlapped and how many robots had an overlap of more than one tick (goal: none), and which workers
commanded the robots; for the router: how long it was down, and from its restart until every robot that
was driving had a followed command again (``resume_s``, stated bound `ROUTER_RESUME_GOAL_S`). The peer in
the same run: the fleet before the fault (the same gaps measured over the seconds before it).

``--no-horizon`` makes the robots ignore the commands' validity horizons (``Command.hold_s``: each command
held `clients.command_filter.STALE_HOLD_S` after its arrival, as before them), the peer of the same code.
``--trace`` records the wire (`bench._contact_trace`) and adds each contact's last second, step by step, to
the JSON (``traces``, ``wall_traces``, ``trace_summary``, ``membership``); ``--predict-poses`` runs the
workers with latency compensation.

    lodestar bench failover [--robots 50] [--faults kill,hang,router] [--routes lanes,cross] [--trace]
                            [--predict-poses] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench._contact_trace import WireRecorder, pair_traces, wall_traces
from bench._contact_trace import summary as trace_summary
from bench._probe_fleet import ProbeFleet, lane_routes
from bench._report import add_json_argument, emit
from clients import ownership
from clients.procs import stop_child
from clients.zenoh_config import free_port, make_config
from planning.grid import OccupancyGrid

__all__ = ["FAULTS", "Child", "Router", "Worker", "cross_routes", "lane_map", "main", "run_fault"]

GOALS = {"kill": 0.5, "hang": 1.5}
#: the stated bound for the router fault: from the new router up to every robot commanded again [s]
#: (the clients' longest reconnection period, `clients.zenoh_config.RECONNECT`, 1 s, plus 0.5 s)
ROUTER_RESUME_GOAL_S = 1.5


def lane_map(width: float, height: float, resolution: float = 0.1) -> OccupancyGrid:
    """An empty ``width`` x ``height`` m map with a one-cell wall around it."""
    h, w = int(round(height / resolution)), int(round(width / resolution))
    occ = np.zeros((h, w), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return OccupancyGrid(occ, resolution=resolution)


def cross_routes(n: int, *, seed: int = 0, radius: float = 0.2, min_travel: float = 8.0,
                 max_travel: float = 16.0) -> tuple[OccupancyGrid, list[tuple[str, tuple[float, float],
                                                                         tuple[float, float]]]]:
    """``n`` robots with random starts and goals on the warehouse map (40 x 25 m, aisles), seeded.

    Goals ``min_travel``..``max_travel`` m from the start in a straight line, starts and goals 1 m apart,
    0.1 m more wall clearance than the disc needs (`clients.fleet_tasks.random_tasks`): the robots' routes
    cross, so robots owned by different workers meet in the aisles and on the open floor.
    """
    from clients.fleet_tasks import random_tasks
    from planning import load_map

    grid = load_map(Path(__file__).resolve().parents[1] / "service" / "data" / "warehouse.yaml")
    tasks = random_tasks(grid, n, seed=seed, radius=radius, spacing=1.0, min_travel=min_travel,
                         max_travel=max_travel, wall_clearance=0.1, prefix="r")
    return grid, [(f"r{k:03d}", (t.robot.x, t.robot.y), t.goal) for k, t in enumerate(tasks)]


class Child:
    """A child process whose stdout is read by a thread, so every wait is bounded."""

    def __init__(self, cmd: list[str], ready: str) -> None:
        self.ready = ready
        self.proc = subprocess.Popen(cmd, env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._cv = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cv:
                self.lines.append(line)
                self._cv.notify_all()

    def wait_started(self, timeout: float) -> bool:
        """True once a line holds the ready marker (False if the process ended or ``timeout`` s passed)."""
        with self._cv:
            return self._cv.wait_for(lambda: any(self.ready in ln for ln in self.lines)
                                     or self.proc.poll() is not None, timeout) and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def stop(self, timeout: float = 15.0) -> int | None:
        if self.proc.poll() is None:
            self.signal(signal.SIGCONT)  # a hung (stopped) worker cannot act on SIGTERM
            stop_child(self.proc, timeout_s=timeout)
        return self.proc.returncode

    def text(self) -> str:
        return "".join(self.lines)


class Worker(Child):
    """A ``lodestar controller`` process."""

    def __init__(self, endpoint: str, wid: str, map_file: Path, data_dir: Path, *, rate: float = 20.0,
                 group: str = "", lease: float = 1.0, extra: list[str] | None = None) -> None:
        cmd = [sys.executable, "-m", "service.cli", "controller", "--connect", endpoint, "--id", wid,
               "--default-map", str(map_file), "--data-dir", str(data_dir), "--rate", str(rate),
               "--lease", str(lease), "--duration", "3600", *(extra or [])]
        if group:
            cmd += ["--workers-group", group]
        self.id = wid
        super().__init__(cmd, f"lodestar controller {wid}:")


class Router(Child):
    """A ``lodestar router`` process listening on ``endpoint``."""

    def __init__(self, endpoint: str, *, lease: float = 1.0) -> None:
        super().__init__([sys.executable, "-m", "service.cli", "router", "--listen", endpoint, "--lease",
                          str(lease), "--duration", "3600"], "lodestar router ")


FAULTS = ("kill", "hang", "router", "none", "both", "stall")


def run_fault(fault: str, *, robots: int = 50, workers: int = 2, fault_at: float = 3.0,
              hang_for: float = 3.0, router_down: float = 1.0, duration: float = 60.0, rate: float = 20.0,
              lease: float = 1.0, max_speed: float = 1.0, routes: str = "lanes", seed: int = 0,
              spawn_timeout: float = 90.0, tmp: Path | None = None, trace: bool = False,
              worker_args: list[str] | None = None, stall_for: float = 0.4, stall_every: float = 1.5,
              stalls: int = 10, use_horizon: bool = True) -> dict[str, Any]:
    """One fleet run with ``fault``; returns the figures.

    ``fault``: "kill" or "hang" (on worker w0), "router" (the router, a ``lodestar router`` process, killed
    with SIGKILL and started again on the same port ``router_down`` s later), "none", or "both" (three
    workers at least: w0 killed at ``fault_at``, w1 hung 1.5 s later and woken ``hang_for`` after that; one
    fleet run for both faults), or "stall" (w0 stopped ``stall_for`` s, ``stalls`` times, one every
    ``stall_every`` s from ``fault_at``: a starved worker). ``routes``: "lanes" (east- and westbound lanes)
    or "cross" (random goals on a warehouse floor, so robots of different workers meet; seeded by
    ``seed``). ``trace``: record the wire
    (`bench._contact_trace`) and return, under ``traces``, each robot-robot contact's last second step by
    step (what each worker believed about the other robot, how old and how wrong, the commands).
    ``worker_args``: extra ``lodestar controller`` flags (e.g. ``["--predict-poses"]``). ``use_horizon``:
    False makes the robots ignore the commands' validity horizons (the rule before them).
    """
    if fault not in FAULTS:
        raise ValueError(f"unknown fault {fault!r}: expected one of {', '.join(FAULTS)}")
    if routes not in ("lanes", "cross"):
        raise ValueError(f"unknown routes {routes!r}: expected lanes or cross")
    if fault == "both":
        workers = max(workers, 3)
    hang_at = fault_at + 1.5 if fault == "both" else fault_at
    if routes == "lanes":
        lanes = max(2, min(10, robots // 5))
        width, height = 14.0, 1.5 * 2 + (lanes - 1) * 1.0
        grid = lane_map(width, height)
        spacing = max(1.0, 10.0 / math.ceil(robots / lanes))
        plan = lane_routes(robots, width=width, height=height, spacing=spacing)
    else:
        grid, plan = cross_routes(robots, seed=seed)
    ep = f"tcp/127.0.0.1:{free_port()}"
    own_tmp = tempfile.TemporaryDirectory() if tmp is None else None
    base = Path(own_tmp.name) if own_tmp is not None else tmp
    assert base is not None
    map_file = base / "map.json"
    from planning.maps import grid_to_json

    map_file.write_text(json.dumps(grid_to_json(grid)))
    ws: list[Worker] = []
    routers: list[Router] = []
    marks: dict[str, float] = {}
    recorder: WireRecorder | None = None
    router_conf = make_config("router", listen=[ep], extra={"transport/link/tx/lease": int(1000 * lease)})
    try:
        with contextlib.ExitStack() as stack:
            if fault == "router":  # a process of its own, to kill and start again
                routers.append(Router(ep, lease=lease))
                if not routers[0].wait_started(spawn_timeout):
                    raise RuntimeError(f"router did not start:\n{routers[0].text()[-2000:]}")
            else:
                stack.enter_context(zenoh.open(router_conf))
            ws = [Worker(ep, f"w{k}", map_file, base / "data", rate=rate, lease=lease, extra=worker_args)
                  for k in range(workers)]
            for w in ws:
                if not w.wait_started(spawn_timeout):
                    raise RuntimeError(f"worker {w.id} did not start:\n{w.text()[-2000:]}")
            victim = ws[0]
            sleeper = ws[1] if fault == "both" else victim

            def hit() -> None:
                marks["fault"] = time.monotonic()
                if fault == "router":
                    routers[-1].signal(signal.SIGKILL)
                    routers[-1].proc.wait(5.0)
                else:
                    victim.signal(signal.SIGKILL if fault in ("kill", "both") else signal.SIGSTOP)

            def hang() -> None:
                marks["hang"] = time.monotonic()
                sleeper.signal(signal.SIGSTOP)

            def wake() -> None:
                marks["wake"] = time.monotonic()
                sleeper.signal(signal.SIGCONT)

            def restart_router() -> None:  # the ready line is awaited on a thread: the fleet drives on
                marks["router_start"] = time.monotonic()
                r = Router(ep, lease=lease)
                routers.append(r)

                def ready() -> None:
                    if r.wait_started(spawn_timeout):
                        marks["router_up"] = time.monotonic()

                threading.Thread(target=ready, daemon=True).start()

            schedule = []
            if fault != "none":
                schedule.append((fault_at, hit))
            if fault == "both":
                schedule.append((hang_at, hang))
            if fault in ("hang", "both"):
                schedule.append((hang_at + hang_for, wake))
            if fault == "router":
                schedule.append((fault_at + router_down, restart_router))
            if fault == "stall":  # a starved worker: short stops, each well under the lease
                for k in range(stalls):
                    at = fault_at + k * stall_every
                    schedule += [(at, lambda: victim.signal(signal.SIGSTOP)),
                                 (at + stall_for, lambda: victim.signal(signal.SIGCONT))]
            # on the warehouse, half a cell of footprint margin (`ProbeFleet`): aisles pass shelves closely
            margin = 0.5 * grid.resolution if routes == "cross" else 0.0
            fleet = ProbeFleet(ep, plan, grid=grid, rate_hz=rate, max_speed=max_speed, lease_s=lease,
                               margin=margin, trace=trace, use_horizon=use_horizon)
            recorder = stack.enter_context(WireRecorder(ep, lease)) if trace else None
            res = fleet.run(duration, schedule=schedule, workers=workers)
    finally:
        codes = {w.id: w.stop() for w in ws}
        for r in routers:
            r.stop()
        if own_tmp is not None:
            own_tmp.cleanup()
    out = res.summary()
    res_t0 = fleet.t0
    owned = [rid for rid, r in res.robots.items() if r.workers and r.workers[0] == "w0"]
    t_fault = marks.get("fault", math.inf)
    before = ProbeFleetWindow(res, -math.inf, t_fault)
    out.update({
        "fault": fault, "routes": routes, "workers": workers, "rate_hz": rate, "lease_s": lease,
        **({"stall_for_s": stall_for, "stall_every_s": stall_every, "stalls": stalls}
           if fault == "stall" else {}),
        "worker_args": worker_args or [], "use_horizon": use_horizon,
        "victim_robots": len(owned),
        "max_cmd_gap_before_fault_s": round(before.max_gap(), 3),
        "max_cmd_gap_after_fault_s": round(res.gaps_after(t_fault, owned), 3) if owned and fault
        not in ("none", "router") else None,
        "taken_over": sum(len(r.workers) > 1 for r in res.robots.values()),
        "worker_exit_codes": codes,
        # the robots' validity-horizon rule at work (`clients.command_filter.command_hold`)
        "horizon": dict(fleet.horizon_stats),
        # every contact, seconds after the (first) fault: robot(last worker it followed)
        "contacts": [(round(t - (t_fault if math.isfinite(t_fault) else res_t0), 2), what)
                     for t, what in res.events if what.startswith(("contact:", "wall:"))],
    })
    if recorder is not None:
        out["traces"] = pair_traces(fleet, recorder)
        out["wall_traces"] = wall_traces(fleet)
        out["trace_summary"] = trace_summary(out["traces"])
        out["trace_summary"]["walls"] = [(w["t"], w["robot"], w["max_cmd_age_s"]) for w in out["wall_traces"]]
        out["membership"] = [(round(t - res_t0, 3), what) for t, what in res.events
                             if not what.startswith(("action", "contact:", "wall:"))]
    if fault == "router":
        out.update(_router_figures(res, marks, t_fault))
        out["membership_after_fault"] = [(round(t - t_fault, 3), what) for t, what in res.events
                                          if t >= t_fault and not what.startswith("action")]
        out["worker_log_tail"] = {w.id: w.lines[-5:] for w in ws}
    if fault == "both":  # the kill's gaps end when the hang begins; the hang's robots: w1's after the kill
        t_hang = marks.get("hang", math.inf)
        hung = [rid for rid in res.robots if ownership.owner(rid, [w.id for w in ws[1:]]) == "w1"]
        out.update({
            "max_cmd_gap_after_kill_s": round(res.gaps_after(t_fault, owned, until=t_hang), 3),
            "hang_robots": len(hung),
            "max_cmd_gap_after_hang_s": round(res.gaps_after(t_hang, hung), 3) if hung else None,
        })
    if "wake" in marks:
        out["max_dual_after_wake_s"] = round(max((_dual_after(r, marks["wake"]) for r in res.robots.values()),
                                                 default=0.0), 3)
    return out


def _router_figures(res: Any, marks: dict[str, float], t_fault: float) -> dict[str, Any]:
    """Router restart: how long the new router took to come up, and from then until each robot that was
    still driving at the kill had a followed command again (``resume_s``, max and median over robots)."""
    t_up = marks.get("router_up", math.nan)
    driving = [r for r in res.robots.values() if not r.reached_at <= t_fault]
    resumes = []
    for r in driving:
        after = [x for x in r.followed if x > t_fault]
        resumes.append(after[0] - t_up if after and math.isfinite(t_up) else math.inf)
    finite = [x for x in resumes if math.isfinite(x)]
    return {
        "router_down_s": round(t_up - t_fault, 3) if math.isfinite(t_up) else None,
        "router_start_s": round(t_up - marks["router_start"], 3) if math.isfinite(t_up) else None,
        "driving_at_fault": len(driving),
        "resumed": len(finite),
        "resume_s_max": round(max(resumes), 3) if resumes and len(finite) == len(resumes) else None,
        "resume_s_median": round(float(np.median(finite)), 3) if finite else None,
        # the longest gap of any robot across the outage: router down + clients back + first command
        "max_cmd_gap_after_fault_s": round(res.gaps_after(t_fault), 3),
        "max_dual_after_restart_s": round(max((_dual_after(r, t_up) for r in res.robots.values()),
                                              default=0.0), 3) if math.isfinite(t_up) else None,
    }


def _dual_after(rec: Any, t: float) -> float:
    from bench._probe_fleet import RobotRecord

    sub = RobotRecord(rec.id, [(a, w) for a, w in rec.heard if a >= t - 0.5])
    return sub.dual_s()


class ProbeFleetWindow:
    """The fleet's command gaps within a time window (the no-fault peer of the same run)."""

    def __init__(self, res: Any, t0: float, t1: float) -> None:
        self.res, self.t0, self.t1 = res, t0, t1

    def max_gap(self) -> float:
        best = 0.0
        for r in self.res.robots.values():
            end = min(self.t1, r.reached_at if math.isfinite(r.reached_at) else math.inf)
            f = [x for x in r.followed if self.t0 <= x <= end]
            if len(f) > 1:
                best = max(best, float(np.diff(f).max()))
        return best


def _table(rows: list[dict[str, Any]]) -> str:
    head = ("| fault | routes | robots | arrived | collisions robot / wall | max_cmd_gap_s after fault "
            "(goal) | before fault | overlap two workers max [s] | robots > 1 tick | taken over |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        goal = GOALS.get(r["fault"])
        gap = r["max_cmd_gap_after_fault_s"]
        lines.append(f"| {r['fault']} | {r['routes']} | {r['robots']} | {r['arrived']} | "
                     f"{r['robot_collisions']} / {r['wall_collisions']} | {gap if gap is not None else '-'}"
                     f"{f' (<= {goal})' if goal else ''} | {r['max_cmd_gap_before_fault_s']} | "
                     f"{r['max_dual_s']} | {r['robots_dual_over_one_tick']} | {r['taken_over']} |")
    routers = [r for r in rows if r["fault"] == "router"]
    if routers:
        lines += ["", "| router restart | down [s] (kill to new router up) | router start [s] | robots "
                  f"driving | resumed | resume_s max (goal <= {ROUTER_RESUME_GOAL_S:g}) | median | overlap "
                  "after restart [s] |", "|" + "---|" * 8]
        for r in routers:
            lines.append(f"| {r['routes']} | {r['router_down_s']} | {r['router_start_s']} | "
                         f"{r['driving_at_fault']} | {r['resumed']} | {r['resume_s_max']} | "
                         f"{r['resume_s_median']} | {r['max_dual_after_restart_s']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench failover", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--faults", default="kill,hang,router",
                   help="comma-separated: kill, hang, router, both, none, stall")
    p.add_argument("--routes", default="lanes",
                   help="comma-separated: lanes (east- and westbound lanes), cross (random goals on the "
                   "warehouse: robots of different workers meet); every fault runs with every one")
    p.add_argument("--seed", type=int, default=0, help="seed of the cross routes")
    p.add_argument("--fault-at", type=float, default=3.0, metavar="S")
    p.add_argument("--hang-for", type=float, default=3.0, metavar="S")
    p.add_argument("--router-down", type=float, default=1.0, metavar="S",
                   help="seconds between killing the router and starting it again")
    p.add_argument("--stall-for", type=float, default=0.4, metavar="S",
                   help="stall: how long each stop of the worker lasts (under the lease)")
    p.add_argument("--stall-every", type=float, default=1.5, metavar="S", help="stall: one stop every S s")
    p.add_argument("--stalls", type=int, default=10, help="stall: how many stops")
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="longest fleet run")
    p.add_argument("--rate", type=float, default=20.0, metavar="HZ")
    p.add_argument("--lease", type=float, default=1.0, metavar="S")
    p.add_argument("--predict-poses", action="store_true",
                   help="run the workers with --predict-poses (latency compensation, docs/safety.md)")
    p.add_argument("--no-horizon", action="store_true",
                   help="the robots ignore the commands' validity horizons (hold_s): each command held "
                   "0.15 s after its arrival, then braked at 1 m/s^2 (the rule before them), for comparison")
    p.add_argument("--trace", action="store_true",
                   help="record the wire and put each robot contact's last second, tick by tick, in the JSON")
    add_json_argument(p)
    args = p.parse_args(argv)
    if args.robots < 1 or args.workers < 2:
        print("lodestar bench failover: --robots must be >= 1 and --workers >= 2", file=sys.stderr)
        return 2
    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    bad = [f for f in faults if f not in FAULTS]
    if bad:
        print(f"lodestar bench failover: unknown fault {bad[0]!r} ({', '.join(FAULTS)})", file=sys.stderr)
        return 2
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    bad = [r for r in routes if r not in ("lanes", "cross")]
    if bad or not routes:
        print(f"lodestar bench failover: unknown routes {bad[0] if bad else ''!r} (lanes, cross)",
              file=sys.stderr)
        return 2
    if args.router_down < 0 or args.duration <= 0:
        print("lodestar bench failover: --router-down must be >= 0 and --duration > 0", file=sys.stderr)
        return 2
    if not (0 < args.stall_for < args.lease and args.stall_every > args.stall_for and args.stalls >= 1):
        print("lodestar bench failover: --stall-for must be in (0, --lease), --stall-every > --stall-for and "
              "--stalls >= 1", file=sys.stderr)
        return 2
    load_before = os.getloadavg()[0]
    rows = []
    for rt in routes:
        for f in faults:
            load_f = os.getloadavg()[0]
            rows.append(run_fault(f, robots=args.robots, workers=args.workers, fault_at=args.fault_at,
                                  hang_for=args.hang_for, router_down=args.router_down, rate=args.rate,
                                  lease=args.lease, routes=rt, seed=args.seed, duration=args.duration,
                                  trace=args.trace, stall_for=args.stall_for, stall_every=args.stall_every,
                                  stalls=args.stalls, use_horizon=not args.no_horizon,
                                  worker_args=["--predict-poses"] if args.predict_poses else None))
            r = rows[-1]
            r["loadavg"] = [round(load_f, 2), round(os.getloadavg()[0], 2)]  # this run's, 1 min, before/after
            extra = (f", resume_s max {r['resume_s_max']}" if f == "router" else "")
            print(f"  {f} ({rt}): arrived {r['arrived']}/{r['robots']}, collisions {r['robot_collisions']} "
                  f"/ {r['wall_collisions']}, max_cmd_gap_s after the fault {r['max_cmd_gap_after_fault_s']}"
                  f"{extra}",
                  file=sys.stderr, flush=True)
    load = os.getloadavg()
    table = _table(rows) + (f"\n\nload average (1 min) before the run {load_before:.1f}, "
                            f"after {load[0]:.1f}, on {os.cpu_count()} CPUs")
    emit({"benchmark": "failover", "goal": {**GOALS, "router_resume_s": ROUTER_RESUME_GOAL_S}, "rows": rows,
          "loadavg_before": load_before, "loadavg_after": list(load),
          "command": "lodestar bench failover " + " ".join(argv or [])}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
