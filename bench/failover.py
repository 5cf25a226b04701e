"""`lodestar bench failover`: a worker killed or hung while a sharded fleet drives.

Set-up (all on loopback, multicast scouting off, every session with the 1 s lease):

- a Zenoh router in this process on a free port;
- two (``--workers``) ``lodestar controller --connect ... --id wN`` processes sharing the fleet by rendezvous
  hashing (``service.sharding``);
- a `bench._probe_fleet.ProbeFleet` of ``--robots`` holonomic robots (0.2 m, 1 m/s) crossing a walled map in
  east- and westbound lanes, each following only its owner, recording every command it hears.

Faults, one run each, at ``--fault-at`` seconds after the goals:

- ``kill``: SIGKILL one worker (its token vanishes within milliseconds);
- ``hang``: SIGSTOP one worker, SIGCONT it ``--hang-for`` seconds later (its token vanishes after the lease;
  when it wakes it must not fight the new owners).

Reported per fault: robots arrived, robot-robot and wall collisions, ``max_cmd_gap_s`` (longest gap between
followed commands of any robot, goal >= 0.5 s after a kill and 1.5 s after a hang), the longest time two
workers' command streams for one robot overlapped and how many robots had an overlap of more than one tick
(goal: none), and which workers commanded the robots. The peer in the same run: the fleet before the fault
(the same gaps measured over the seconds before it).

    lodestar bench failover [--robots 50] [--faults kill,hang] [--json out.json]
"""

from __future__ import annotations

import argparse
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

from bench._probe_fleet import ProbeFleet, lane_routes
from bench._report import add_json_argument, emit
from clients import ownership
from clients.procs import stop_child
from clients.zenoh_config import free_port, make_config
from planning.grid import OccupancyGrid

__all__ = ["Worker", "lane_map", "main", "run_fault"]

GOALS = {"kill": 0.5, "hang": 1.5}


def lane_map(width: float, height: float, resolution: float = 0.1) -> OccupancyGrid:
    """An empty ``width`` x ``height`` m map with a one-cell wall around it."""
    h, w = int(round(height / resolution)), int(round(width / resolution))
    occ = np.zeros((h, w), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return OccupancyGrid(occ, resolution=resolution)


class Worker:
    """A ``lodestar controller`` process (stdout read by a thread, so every wait is bounded)."""

    def __init__(self, endpoint: str, wid: str, map_file: Path, data_dir: Path, *, rate: float = 20.0,
                 group: str = "", lease: float = 1.0, extra: list[str] | None = None) -> None:
        cmd = [sys.executable, "-m", "service.cli", "controller", "--connect", endpoint, "--id", wid,
               "--default-map", str(map_file), "--data-dir", str(data_dir), "--rate", str(rate),
               "--lease", str(lease), "--duration", "3600", *(extra or [])]
        if group:
            cmd += ["--workers-group", group]
        self.id = wid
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
        with self._cv:
            return self._cv.wait_for(lambda: any(f"lodestar controller {self.id}:" in ln for ln in self.lines)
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


def run_fault(fault: str, *, robots: int = 50, workers: int = 2, fault_at: float = 3.0,
              hang_for: float = 3.0, duration: float = 60.0, rate: float = 20.0, lease: float = 1.0,
              max_speed: float = 1.0,
              spawn_timeout: float = 90.0, tmp: Path | None = None) -> dict[str, Any]:
    """One fleet run with ``fault`` on worker w0; returns the figures.

    ``fault``: "kill", "hang", "none", or "both" (three workers at least: w0 killed at ``fault_at``, w1 hung
    1.5 s later and woken ``hang_for`` after that; one fleet run for both faults).
    """
    if fault not in ("kill", "hang", "none", "both"):
        raise ValueError(f"unknown fault {fault!r}: expected kill, hang, both or none")
    if fault == "both":
        workers = max(workers, 3)
    hang_at = fault_at + 1.5 if fault == "both" else fault_at
    lanes = max(2, min(10, robots // 5))
    width, height = 14.0, 1.5 * 2 + (lanes - 1) * 1.0
    grid = lane_map(width, height)
    spacing = max(1.0, 10.0 / math.ceil(robots / lanes))
    routes = lane_routes(robots, width=width, height=height, spacing=spacing)
    ep = f"tcp/127.0.0.1:{free_port()}"
    own_tmp = tempfile.TemporaryDirectory() if tmp is None else None
    base = Path(own_tmp.name) if own_tmp is not None else tmp
    assert base is not None
    map_file = base / "lanes.json"
    from planning.maps import grid_to_json

    map_file.write_text(json.dumps(grid_to_json(grid)))
    ws: list[Worker] = []
    router_conf = make_config("router", listen=[ep], extra={"transport/link/tx/lease": int(1000 * lease)})
    try:
        with zenoh.open(router_conf):
            ws = [Worker(ep, f"w{k}", map_file, base / "data", rate=rate, lease=lease)
                  for k in range(workers)]
            for w in ws:
                if not w.wait_started(spawn_timeout):
                    raise RuntimeError(f"worker {w.id} did not start:\n{w.text()[-2000:]}")
            victim = ws[0]
            marks: dict[str, float] = {}

            sleeper = ws[1] if fault == "both" else victim

            def hit() -> None:
                marks["fault"] = time.monotonic()
                victim.signal(signal.SIGKILL if fault in ("kill", "both") else signal.SIGSTOP)

            def hang() -> None:
                marks["hang"] = time.monotonic()
                sleeper.signal(signal.SIGSTOP)

            def wake() -> None:
                marks["wake"] = time.monotonic()
                sleeper.signal(signal.SIGCONT)

            schedule = []
            if fault != "none":
                schedule.append((fault_at, hit))
            if fault == "both":
                schedule.append((hang_at, hang))
            if fault in ("hang", "both"):
                schedule.append((hang_at + hang_for, wake))
            fleet = ProbeFleet(ep, routes, grid=grid, rate_hz=rate, max_speed=max_speed, lease_s=lease)
            res = fleet.run(duration, schedule=schedule, workers=workers)
    finally:
        codes = {w.id: w.stop() for w in ws}
        if own_tmp is not None:
            own_tmp.cleanup()
    out = res.summary()
    owned = [rid for rid, r in res.robots.items() if r.workers and r.workers[0] == "w0"]
    t_fault = marks.get("fault", math.inf)
    before = ProbeFleetWindow(res, -math.inf, t_fault)
    out.update({
        "fault": fault, "workers": workers, "rate_hz": rate, "lease_s": lease,
        "victim_robots": len(owned),
        "max_cmd_gap_before_fault_s": round(before.max_gap(), 3),
        "max_cmd_gap_after_fault_s": round(res.gaps_after(t_fault, owned), 3) if owned and fault != "none"
        else None,
        "taken_over": sum(len(r.workers) > 1 for r in res.robots.values()),
        "worker_exit_codes": codes,
    })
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
    head = ("| fault | robots | arrived | collisions robot / wall | max_cmd_gap_s after fault (goal) | "
            "before fault | overlap two workers max [s] | robots > 1 tick | taken over |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        goal = GOALS.get(r["fault"])
        gap = r["max_cmd_gap_after_fault_s"]
        lines.append(f"| {r['fault']} | {r['robots']} | {r['arrived']} | {r['robot_collisions']} / "
                     f"{r['wall_collisions']} | {gap if gap is not None else '-'}"
                     f"{f' (<= {goal})' if goal else ''} | {r['max_cmd_gap_before_fault_s']} | "
                     f"{r['max_dual_s']} | {r['robots_dual_over_one_tick']} | {r['taken_over']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench failover", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--faults", default="kill,hang", help="comma-separated: kill, hang, none")
    p.add_argument("--fault-at", type=float, default=3.0, metavar="S")
    p.add_argument("--hang-for", type=float, default=3.0, metavar="S")
    p.add_argument("--rate", type=float, default=20.0, metavar="HZ")
    p.add_argument("--lease", type=float, default=1.0, metavar="S")
    add_json_argument(p)
    args = p.parse_args(argv)
    if args.robots < 1 or args.workers < 2:
        print("lodestar bench failover: --robots must be >= 1 and --workers >= 2", file=sys.stderr)
        return 2
    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    bad = [f for f in faults if f not in ("kill", "hang", "none", "both")]
    if bad:
        print(f"lodestar bench failover: unknown fault {bad[0]!r} (kill, hang, both, none)", file=sys.stderr)
        return 2
    load_before = os.getloadavg()[0]
    rows = []
    for f in faults:
        rows.append(run_fault(f, robots=args.robots, workers=args.workers, fault_at=args.fault_at,
                              hang_for=args.hang_for, rate=args.rate, lease=args.lease))
        print(f"  {f}: arrived {rows[-1]['arrived']}/{rows[-1]['robots']}, max_cmd_gap_s after the fault "
              f"{rows[-1]['max_cmd_gap_after_fault_s']}", file=sys.stderr, flush=True)
    load = os.getloadavg()
    table = _table(rows) + (f"\n\nload average (1 min) before the run {load_before:.1f}, "
                            f"after {load[0]:.1f}, on {os.cpu_count()} CPUs")
    emit({"benchmark": "failover", "goal": GOALS, "rows": rows, "loadavg_before": load_before,
          "loadavg_after": list(load), "command": "lodestar bench failover " + " ".join(argv or [])},
         table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
