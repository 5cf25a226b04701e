"""`lodestar bench abuse`: floods against a running controller node while a real fleet drives.

Three processes, started with spawn:

- the node: `service.node.ControllerNode` in router mode on a free loopback
  port, the bundled warehouse map as its default map, default admission limits
  (``--max-robots``, ``--goal-budget``) and, so that the run ends in about two
  minutes, shorter forgetting times (``--no-pose-timeout`` 5 s,
  ``--forget-after`` 10 s; the defaults are 10 s and 60 s);
- a real fleet: `clients.fleet.run_fleet` with 4 robots on the demo's first four
  warehouse routes (about 21 m each at 0.5 m/s), measuring the longest time
  each robot went without a command and whether it arrived;
- a flooder (a Zenoh client) that runs, once every real robot is driving:
  1. *goal flood*: ``--goals`` (10000) puts of ``{"x":5,"y":5}`` on
     ``lodestar/goal/fa{i}`` (robots that never send a pose);
  2. *fake-robot flood*: ``--fakes`` (10000) robots with goals, then poses, all in
     one spot, round-robin as fast as it can for ``--fake-seconds`` (10 s);
  3. *garbage*: malformed payloads (bad JSON, NaN, wrong types, huge ids, binary
     junk, oversize) on every kind of key, new keys each time, for
     ``--garbage-seconds`` (5 s).

Reported: per phase, messages sent, missed ticks (skipped or overrun), the
longest gap between tick starts and the longest tick; then the real robots'
longest command gap and arrivals, the node's RSS before the floods, at its peak
and after every flooded robot was forgotten, tick exceptions, drops by reason
and robots forgotten by reason. Goals (issue 13): command gap <= 0.25 s and all
real robots arrive; RSS after within 10 % of before; 0 tick exceptions.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import queue
import sys
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table

__all__ = ["main", "run"]

GAP_GOAL_S = 0.25
RSS_GOAL = 0.10
#: The demo's first four warehouse routes (start, goal) [m].
ROUTES = (((7.5, 1.75), (29.0, 5.45)), ((29.0, 8.95), (7.5, 12.45)), ((7.5, 15.95), (29.0, 19.45)),
          ((29.0, 22.4), (7.5, 22.4)))
#: Where the fake robots stand, and their goal (the warehouse's free left end aisle) [m].
FAKE_SPOT, FAKE_GOAL = (2.0, 12.0), (2.0, 20.0)


def _warehouse():
    from pathlib import Path

    from planning.maps import load_map

    return load_map(Path(__file__).resolve().parent.parent / "service" / "data" / "warehouse.yaml")


def _rss_bytes(pid: int) -> int:
    """Resident set size of ``pid`` [bytes] (Linux /proc)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


# --------------------------------------------------------------------------- processes


def _node_proc(endpoint: str, opts: dict[str, Any], ctl: Any, out: Any) -> None:
    from service.node import ControllerNode, NodeOptions

    settings = SimpleNamespace(zenoh_listen=[endpoint], zenoh_connect=[], zenoh_config=None,
                               default_map="warehouse")
    node = ControllerNode(settings, None, options=NodeOptions(node_id="abuse", **opts),
                          grids={"warehouse": _warehouse()})
    node.start()
    out.put(("ready", os.getpid()))
    try:
        while True:
            cmd = ctl.get(timeout=600)
            if cmd == "snap":
                out.put(("snap", {**node.health(), "py_blocks": sys.getallocatedblocks()}))
            elif cmd == "trim":
                import ctypes

                ctypes.CDLL("libc.so.6").malloc_trim(0)
                out.put(("trim", None))
            else:
                break
    finally:
        node.close()
        s = node.stats
        out.put(("node", {"tick_log": list(s.tick_log), "tick_errors": s.tick_errors,
                          "dropped": {f"{k}/{r}": n for (k, r), n in sorted(s.dropped.items())},
                          "forgotten": dict(s.forgotten), "plans": dict(s.plans), "commands": s.commands,
                          "received": dict(s.received)}))


def _routes(scale: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """`ROUTES` with each goal moved to ``scale`` of the way from its start (1: the whole route)."""
    return [(s, (s[0] + scale * (g[0] - s[0]), s[1] + scale * (g[1] - s[1]))) for s, g in ROUTES]


def _fleet_proc(endpoint: str, speed: float, scale: float, duration: float, out: Any) -> None:
    import zenoh

    from clients.fleet import FleetTask, run_fleet
    from clients.sim_robot import SimRobot
    from clients.zenoh_config import make_config

    tasks = [FleetTask(SimRobot(f"real{k + 1}", s[0], s[1], yaw=math.atan2(g[1] - s[1], g[0] - s[0]),
                                max_speed=speed, radius=0.2), g) for k, (s, g) in enumerate(_routes(scale))]

    def progress(p: Any) -> None:
        out.put(("progress", dict(p.states)))

    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        res = run_fleet(s, tasks, grid=_warehouse(), map_id=None, duration=duration, rate_hz=20.0,
                        progress=progress, progress_every_s=0.5, wait_controller_s=20.0)
    out.put(("fleet", res.to_json()))


_GARBAGE = (b"{not json", b'{"t": 1, "x": NaN, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', b'{"x": "5", "y": 5}',
            b'{"t": true}', b"[" * 5000 + b"]" * 5000, b"\xff\xfe\x00garbage", b"LSP1\x00\x00\x00\xff",
            b'{"x": 1e999, "y": 0}', b'{"t": 1, "tracks": {}}', b'{"t": 1, "ids": ["a b"], "poses": [[0]]}',
            b" " * (64 * 1024 + 1))


def _flood_proc(endpoint: str, ctl: Any, out: Any) -> None:
    import zenoh

    from clients import protocol as wire
    from clients.zenoh_config import make_config

    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        end = time.monotonic() + 30
        while time.monotonic() < end and not any(
                r.ok for r in s.liveliness().get(wire.ALIVE_CONTROLLER_SUB, timeout=1.0)):
            time.sleep(0.1)
        out.put(("ready", None))
        while True:
            cmd = ctl.get(timeout=600)
            if cmd[0] == "stop":
                break
            t0 = time.monotonic()
            sent = 0
            if cmd[0] == "goals":
                for i in range(cmd[1]):
                    s.put(wire.goal_key(f"fa{i}"), b'{"x":5,"y":5}')
                sent = cmd[1]
            elif cmd[0] == "fakes":
                n, secs = cmd[1], cmd[2]
                goal = wire.Goal(*FAKE_GOAL).encode()
                keys = [f"fk{i}" for i in range(n)]
                for rid in keys:
                    s.put(wire.goal_key(rid), goal)
                sent = n
                stop_at = time.monotonic() + secs
                while time.monotonic() < stop_at:
                    for rid in keys:
                        s.put(wire.pose_key(rid), wire.encode_pose(time.time(), *FAKE_SPOT, 0.0, 0.0, 0.0))
                        sent += 1
                        if sent % 512 == 0 and time.monotonic() >= stop_at:
                            break
            elif cmd[0] == "garbage":
                stop_at = time.monotonic() + cmd[1]
                prefixes = (wire.POSE_PREFIX, wire.POSES_PREFIX, wire.TRACKS_PREFIX, wire.GOAL_PREFIX)
                while time.monotonic() < stop_at:
                    for payload in _GARBAGE:
                        for prefix in prefixes:
                            s.put(f"{prefix}/g{sent % 5000}", payload)
                            sent += 1
                    s.put(f"{wire.GOAL_PREFIX}/{'x' * 80}", b"{}")
                    sent += 1
            out.put(("done", {"phase": cmd[0], "sent": sent, "t0": t0, "t1": time.monotonic()}))


# --------------------------------------------------------------------------- run


def _get(q: Any, kind: str, timeout: float, on_other: Any = None) -> Any:
    """The next message of ``kind`` from ``q`` (others go to ``on_other``); raises TimeoutError."""
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no {kind!r} message within {timeout:g} s")
        try:
            k, v = q.get(timeout=min(left, 1.0))
        except queue.Empty:
            continue
        if k == kind:
            return v
        if on_other is not None:
            on_other(k, v)


def _ticks_in(ticks: np.ndarray, t0: float, t1: float) -> dict[str, Any]:
    sel = ticks[(ticks[:, 0] >= t0) & (ticks[:, 0] <= t1)]
    if len(sel) < 2:
        return {"ticks": int(len(sel)), "missed": None, "max_tick_gap_s": None, "max_tick_ms": None}
    return {"ticks": int(len(sel)), "missed": int(sel[:, 3].sum() + sel[:, 4].sum()),
            "max_tick_gap_s": float(np.diff(sel[:, 0]).max()), "max_tick_ms": float(sel[:, 1].max() * 1e3)}


def run(*, goals: int = 10_000, fakes: int = 10_000, fake_seconds: float = 10.0, garbage_seconds: float = 5.0,
        speed: float = 0.5, route_scale: float = 1.0, pause: float = 2.0, max_robots: int = 1000,
        goal_budget: int = 200, no_pose_timeout: float = 5.0, forget_after: float = 10.0,
        settle_timeout: float = 60.0, log: Any = None) -> dict[str, Any]:
    """Run the three floods once; returns the report (see the module docstring)."""
    from clients.zenoh_config import free_port

    say = log or (lambda msg: None)
    ctx = mp.get_context("spawn")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    node_ctl, node_out, flood_ctl, flood_out, fleet_out = (ctx.Queue() for _ in range(5))
    opts = {"max_robots": max_robots, "goal_budget": goal_budget, "no_pose_timeout_s": no_pose_timeout,
            "forget_after_s": forget_after}
    procs = [ctx.Process(target=_node_proc, args=(endpoint, opts, node_ctl, node_out), daemon=True)]
    procs[0].start()
    progress: dict[str, int] = {}
    phases: list[dict[str, Any]] = []
    rss: dict[str, int] = {}
    peak = [0]
    try:
        pid = _get(node_out, "ready", 120)
        procs.append(ctx.Process(target=_flood_proc, args=(endpoint, flood_ctl, flood_out), daemon=True))
        procs[-1].start()
        _get(flood_out, "ready", 60)
        route = max(math.dist(s, g) for s, g in _routes(route_scale))
        fleet_duration = 3 * route / speed + 60 + fake_seconds + garbage_seconds
        fleet_args = (endpoint, speed, route_scale, fleet_duration, fleet_out)
        procs.append(ctx.Process(target=_fleet_proc, args=fleet_args, daemon=True))
        procs[-1].start()

        def note_progress(kind: str, v: Any) -> None:
            if kind == "progress":
                progress.clear()
                progress.update(v)

        end = time.monotonic() + 60
        while progress.get("navigating", 0) < len(ROUTES):
            if time.monotonic() > end:
                raise TimeoutError(f"the real fleet did not start driving: {progress}")
            note_progress("progress", _get(fleet_out, "progress", 60))
        time.sleep(2.0)

        def snap() -> dict[str, Any]:
            node_ctl.put("snap")
            h = _get(node_out, "snap", 30)
            r = _rss_bytes(pid)
            peak[0] = max(peak[0], r)
            h["rss"] = r
            return h

        h_before = snap()
        rss["before"] = h_before["rss"]
        say(f"fleet driving, node RSS {rss['before'] / 2**20:.1f} MiB")
        for cmd in (("goals", goals), ("fakes", fakes, fake_seconds), ("garbage", garbage_seconds)):
            flood_ctl.put(cmd)
            while True:
                try:
                    done = _get(flood_out, "done", 1.0)
                    break
                except TimeoutError:
                    snap()
            end = time.monotonic() + pause  # the node drains what the flooder left: part of the phase
            while time.monotonic() < end:
                snap()
                time.sleep(0.25)
            h = snap()
            phases.append({**done, "rss_mib": h["rss"] / 2**20, "robots": h["robots"],
                           "waiting": h["waiting_for_pose"]})
            say(f"{cmd[0]}: {done['sent']} sent in {done['t1'] - done['t0']:.1f} s; node holds "
                f"{h['robots']} served + {h['waiting_for_pose']} waiting robots, "
                f"RSS {h['rss'] / 2**20:.1f} MiB")
        fleet = _get(fleet_out, "fleet", fleet_duration + 30)
        say(f"real fleet: {fleet['summary']['reached']}/{len(ROUTES)} arrived")
        # every flooded robot forgotten (the real ones too, once they stopped): the node is back to idle
        end = time.monotonic() + settle_timeout
        while True:
            h = snap()
            if h["robots"] + h["waiting_for_pose"] == 0 or time.monotonic() > end:
                break
            time.sleep(0.5)
        time.sleep(1.0)
        h_after = snap()
        rss["after"] = h_after["rss"]
        say(f"python blocks before {h_before['py_blocks']}, after {h_after['py_blocks']}")
        node_ctl.put("trim")
        _get(node_out, "trim", 30)
        rss["trimmed"] = snap()["rss"]
        say(f"RSS after malloc_trim {rss['trimmed'] / 2**20:.1f} MiB")
        settled = h["robots"] + h["waiting_for_pose"] == 0
        node_ctl.put("stop")
        flood_ctl.put(("stop",))
        node = _get(node_out, "node", 60)
    finally:
        node_ctl.put("stop")
        flood_ctl.put(("stop",))
        for p in procs:
            p.join(15)
            if p.is_alive():
                p.kill()
                p.join(5)
    ticks = np.asarray(node["tick_log"], dtype=float).reshape(-1, 5)
    rows = []
    for ph in phases:
        # a phase's effect lasts until the next starts (the node drains what the flooder left)
        nxt = [p["t0"] for p in phases if p["t0"] > ph["t0"]]
        t_end = min(nxt) if nxt else ph["t1"] + pause
        rows.append({"phase": ph["phase"], "sent": ph["sent"], "flood_s": ph["t1"] - ph["t0"],
                     **_ticks_in(ticks, ph["t0"], t_end), "served_after": ph["robots"],
                     "waiting_after": ph["waiting"], "rss_mib_after": ph["rss_mib"]})
    if phases:  # the whole run: from the first flood until every flooded robot was forgotten
        rows.append({"phase": "whole run", "sent": sum(p["sent"] for p in phases),
                     **_ticks_in(ticks, phases[0]["t0"], float(ticks[-1, 0]) if len(ticks) else 0.0)})
    summary = fleet["summary"]
    gap = max(r["max_cmd_gap_s"] for r in fleet["robots"])
    growth = rss["after"] / rss["before"] - 1.0
    result = {
        "phases": rows,
        "real_robots": len(ROUTES), "arrived": summary["reached"], "collided": summary["collided"],
        "max_cmd_gap_s": gap, "rss_before_mib": rss["before"] / 2**20, "rss_peak_mib": peak[0] / 2**20,
        "rss_after_mib": rss["after"] / 2**20, "rss_after_trim_mib": rss["trimmed"] / 2**20,
        "rss_growth": growth, "settled": settled,
        "tick_errors": node["tick_errors"], "dropped": node["dropped"], "forgotten": node["forgotten"],
        "plans": node["plans"],
        "goals_met": {"cmd_gap": gap <= GAP_GOAL_S, "all_arrived": summary["reached"] == len(ROUTES),
                      "rss": growth <= RSS_GOAL, "no_tick_errors": node["tick_errors"] == 0},
        "options": opts,
    }
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench abuse", description=__doc__.split("\n\n")[0])
    p.add_argument("--goals", type=int, default=10_000, help="goal-flood size (default 10000)")
    p.add_argument("--fakes", type=int, default=10_000,
                   help="fake robots with goals and poses (default 10000)")
    p.add_argument("--fake-seconds", type=float, default=10.0,
                   help="fake robots' pose flood [s] (default 10)")
    p.add_argument("--garbage-seconds", type=float, default=5.0, help="garbage flood [s] (default 5)")
    p.add_argument("--speed", type=float, default=0.5, help="real robots' speed limit [m/s] (default 0.5)")
    p.add_argument("--route-scale", type=float, default=1.0,
                   help="fraction of each real route to drive (default 1: about 21 m)")
    p.add_argument("--pause", type=float, default=2.0,
                   help="seconds after each flood before the next, counted in its phase (default 2)")
    p.add_argument("--max-robots", type=int, default=1000, help="node's robot limit (default 1000)")
    p.add_argument("--goal-budget", type=int, default=200, help="node's goals per tick (default 200)")
    p.add_argument("--no-pose-timeout", type=float, default=5.0,
                   help="node's no-pose timeout [s] (default 5)")
    p.add_argument("--forget-after", type=float, default=10.0, help="node's forget-after [s] (default 10)")
    add_json_argument(p)
    args = p.parse_args(argv)
    load_before = os.getloadavg()
    res = run(goals=args.goals, fakes=args.fakes, fake_seconds=args.fake_seconds,
              garbage_seconds=args.garbage_seconds, speed=args.speed, route_scale=args.route_scale,
              pause=args.pause, max_robots=args.max_robots,
              goal_budget=args.goal_budget, no_pose_timeout=args.no_pose_timeout,
              forget_after=args.forget_after,
              log=lambda msg: print("  " + msg, file=sys.stderr))
    load = os.getloadavg()
    table = format_table(res["phases"], ["phase", "sent", "flood_s", "ticks", "missed", "max_tick_gap_s",
                                         "max_tick_ms", "served_after", "waiting_after", "rss_mib_after"],
                         title="floods against a controller node while 4 real robots drive")
    g = res["goals_met"]
    table += (f"\nreal robots: {res['arrived']}/{res['real_robots']} arrived, {res['collided']} collided, "
              f"longest command gap {res['max_cmd_gap_s']:.3f} s (goal <= {GAP_GOAL_S} s: "
              f"{'met' if g['cmd_gap'] else 'NOT met'})"
              f"\nnode RSS: {res['rss_before_mib']:.1f} MiB before, {res['rss_peak_mib']:.1f} peak, "
              f"{res['rss_after_mib']:.1f} after ({res['rss_growth']:+.1%}; goal <= +{RSS_GOAL:.0%}: "
              f"{'met' if g['rss'] else 'NOT met'}{'' if res['settled'] else ', robots still held'})"
              f"\ntick exceptions: {res['tick_errors']}; forgotten: {res['forgotten']}"
              f"\ndropped: {res['dropped']}"
              f"\nload average (1 min) {load_before[0]:.1f} before, {load[0]:.1f} after, "
              f"on {os.cpu_count()} CPUs")
    goal = {"max_cmd_gap_s": GAP_GOAL_S, "rss_growth": RSS_GOAL, "tick_errors": 0}
    emit({"benchmark": "abuse", "goal": goal,
          **res, "loadavg_before": list(load_before), "loadavg_after": list(load),
          "command": "lodestar bench abuse " + " ".join(argv or [])}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
