"""`lodestar bench scale`: 1, 2 and 3 sharded controller workers serving 1000 to 5000 robots.

For each worker count, fleet size and pose transport it starts, with spawn, on one host:

- a Zenoh router process on a free loopback port (the same for every worker count, so its routing cost is
  not charged to one of the workers);
- W controller worker processes (`service.node.ControllerNode` in client mode, ids ``w0..``), sharing the
  robots by rendezvous hashing of robot ids (``service.sharding``);
- the lean load-generating fleet of ``bench.zenoh_loop`` (phase-locked to the ticks), one key per robot,
  one batched binary message per owning worker and tick (``batched-bin``, `clients.owner_batches`: each worker
  receives only its robots), or one batched binary message for every worker (``batched-bin-shared``, as
  before per-owner batches: every worker receives and decodes the whole fleet).

Reported per configuration, over the measured window: poses answered, commands delivered, pose-to-command
latency p50 / p99 [ms], missed deadlines (ticks skipped or late over ticks scheduled, all workers), tick
duration p50 / p99 [ms] (all workers), the
workers' CPU [s per s], each worker's CPU [ms] per robot-second of its own robots answered, **robots served
per worker CPU-second** (robot-seconds answered in the window over the workers' CPU-seconds in it) and its
ratio to one worker (printed 1 -> 2 -> 3 under the table), and the fleet's and the router's own CPU beside
them. Goals (issue 12):
robots per worker CPU-second within 10 % from 1 to 3 workers; 1000 robots on one key each at 20 Hz with p99
at most 25 ms and under 0.1 % missed ticks with 2 workers.

    lodestar bench scale [--robots 1000,5000] [--workers 1,2,3] [--keys per-robot,batched-bin]
                         [--json out.json]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import queue
import sys
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table
from bench.zenoh_loop import (
    LP99_GOAL_MS,
    MISSED_GOAL,
    SERVE_S_PER_ROBOT,
    CpuSampler,
    _controller_proc,
    _fleet_proc,
    _layout,
    cpu_in,
)

__all__ = ["main", "run_scale"]


def _router_proc(endpoint: str, out: Any, stop: Any) -> None:
    import zenoh

    from clients.zenoh_config import make_config

    with zenoh.open(make_config("router", listen=[endpoint], extra={"transport/link/tx/lease": 1000})):
        cpu = CpuSampler()
        out.put(("ready", "router"))
        stop.wait(600)
        out.put(("router", {"cpu": cpu.stop()}))


def run_scale(n: int, workers: int, keys: str, *, rate: float = 20.0, warmup: float = 1.0,
              duration: float = 4.0) -> dict[str, Any]:
    """One configuration in fresh spawned processes; returns its table row."""
    from clients.zenoh_config import free_port

    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{free_port()}"
    _, width, height = _layout(n)
    q = ctx.Queue()
    stop = ctx.Event()
    ids = [f"w{k}" for k in range(workers)]
    row: dict[str, Any] = {"workers": workers, "robots": n, "keys": keys, "rate_hz": rate}
    procs = [ctx.Process(target=_router_proc, args=(ep, q, stop), daemon=True)]
    procs[0].start()
    got: dict[str, Any] = {"controller": []}
    try:
        q.get(timeout=60)
        for wid in ids:
            p = ctx.Process(target=_controller_proc, args=(ep, rate, width, height, q, stop),
                            kwargs={"node_id": wid, "listen": False}, daemon=True)
            p.start()
            procs.append(p)
        for _ in ids:
            q.get(timeout=90)
        fleet = ctx.Process(target=_fleet_proc, daemon=True,
                            args=(ep, n, rate, keys, True, warmup, duration, q), kwargs={"workers": ids})
        fleet.start()
        procs.append(fleet)
        kind, got["fleet"] = q.get(timeout=240 + duration + SERVE_S_PER_ROBOT * n)
        stop.set()
        for _ in range(workers + 1):
            kind, val = q.get(timeout=60)
            if kind == "controller":
                got["controller"].append(val)
            else:
                got[kind] = val
    except queue.Empty:
        return {**row, "error": "timeout"}
    finally:
        stop.set()
        for proc in procs:
            proc.join(15)
            if proc.is_alive():
                proc.kill()
                proc.join(5)
    f = got["fleet"]
    w0, w1 = f["window"]
    span = w1 - w0
    missed = scheduled = 0.0
    cpu_workers = 0.0
    per_worker = []
    durs = []
    for c in got["controller"]:
        ticks = np.asarray(c["tick_log"], dtype=float).reshape(-1, 5)
        sel = ticks[(ticks[:, 0] >= w0) & (ticks[:, 0] < w1)]
        durs.append(sel[:, 1])
        scheduled += len(sel) + sel[:, 3].sum()
        missed += sel[:, 3].sum() + sel[:, 4].sum()
        cw = cpu_in(c["cpu"], w0, w1)
        cpu_workers += cw
        per_worker.append(round(cw / span, 3))
    # robots each worker owns (rendezvous over the fleet's ids, as the workers deal them)
    from clients import ownership

    owned = [0] * workers
    for i in range(n):
        owned[ids.index(ownership.owner(f"b{i:04d}", ids))] += 1
    lat = np.asarray(f["lat"]) * 1000.0
    p99 = float(np.percentile(lat, 99)) if len(lat) else None
    answered = f["answered"] / f["sent"] if f["sent"] else 0.0
    row.update({
        "served": f["served"] / n,
        "answered": answered,
        "delivered": f["delivered"],
        "lat_p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
        "lat_p99_ms": p99,
        "missed": float(missed / scheduled) if scheduled else None,
        "tick_p50_ms": float(np.percentile(np.concatenate(durs), 50) * 1000.0) if len(durs) else None,
        "tick_p99_ms": float(np.percentile(np.concatenate(durs), 99) * 1000.0) if len(durs) else None,
        "worker_cpu_per_s": per_worker,
        # robot-seconds actually served (poses answered) per worker CPU-second: a starved worker that skips
        # ticks serves less, and is not credited for the CPU it did not spend
        "robots_per_worker_cpu_s": answered * n * span / cpu_workers if cpu_workers > 0 else None,
        # the inverse, per worker: its CPU [ms] per robot-second of its own robots answered
        "owned": owned,
        "cpu_ms_per_robot_s": [round(1000.0 * c / (answered * k), 3) if answered * k > 0 else None
                               for c, k in zip(per_worker, owned, strict=True)],
        "fleet_cpu_per_s": cpu_in(f["cpu"], w0, w1) / span,
        "router_cpu_per_s": cpu_in(got.get("router", {}).get("cpu", []), w0, w1) / span,
    })
    return row


def ratio_lines(rows: list[dict[str, Any]]) -> str:
    """One line per fleet size and transport: robots per worker CPU-second from 1 to 3 workers, and the ratios
    to one worker (the goal: within 10 %)."""
    out = []
    for n, keys in dict.fromkeys((r["robots"], r["keys"]) for r in rows):
        same = sorted((r for r in rows if r["robots"] == n and r["keys"] == keys), key=lambda r: r["workers"])
        parts = []
        for r in same:
            v = r.get("robots_per_worker_cpu_s")
            ratio = r.get("vs_one_worker")
            parts.append(f"{r['workers']} workers {v:.0f}" + (f" ({ratio:.2f}x)" if ratio and r["workers"] > 1
                                                               else "") if v else f"{r['workers']} workers -")
        out.append(f"robots per worker CPU-second, {n} robots, {keys}: " + " -> ".join(parts))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench scale", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="1000,5000", help="fleet sizes (default 1000,5000)")
    p.add_argument("--workers", default="1,2,3", help="worker counts (default 1,2,3)")
    p.add_argument("--keys", default="per-robot,batched-bin",
                   help="transports: per-robot, batched (JSON), batched-bin (binary; both one batch per "
                   "owning worker), batched-shared, batched-bin-shared (one batch for all workers) "
                   "(default per-robot,batched-bin)")
    p.add_argument("--rate", type=float, default=20.0, help="tick rate [Hz] (default 20)")
    p.add_argument("--duration", type=float, default=4.0, help="measured seconds per run (default 4)")
    p.add_argument("--warmup", type=float, default=1.0, help="seconds after all are served (default 1)")
    add_json_argument(p)
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.robots.split(",") if x]
        counts = [int(x) for x in args.workers.split(",") if x]
    except ValueError as exc:
        print(f"lodestar bench scale: {exc}", file=sys.stderr)
        return 2
    keys = [k for k in args.keys.split(",") if k]
    bad = [k for k in keys if k not in ("per-robot", "batched", "batched-bin", "batched-shared",
                                        "batched-bin-shared")]
    if bad or not sizes or not counts or min(sizes + counts) < 1:
        print("lodestar bench scale: --robots and --workers take positive integers, --keys per-robot, "
              "batched, batched-bin, batched-shared, batched-bin-shared", file=sys.stderr)
        return 2
    load_before = os.getloadavg()[0]
    rows = []
    for kind in keys:
        for n in sizes:
            for w in counts:
                row = run_scale(n, w, kind, rate=args.rate, warmup=args.warmup, duration=args.duration)
                rows.append(row)
                print(f"  {w} workers, {n} robots, {kind}: p99 {row.get('lat_p99_ms')} ms, missed "
                      f"{row.get('missed')}, robots/CPU-s {row.get('robots_per_worker_cpu_s')}",
                      file=sys.stderr)
    # coordination cost: robots per worker CPU-second relative to one worker, same size and transport
    for row in rows:
        base = next((r for r in rows if r["workers"] == 1 and r["robots"] == row["robots"]
                     and r["keys"] == row["keys"] and r.get("robots_per_worker_cpu_s")), None)
        if base and row.get("robots_per_worker_cpu_s"):
            row["vs_one_worker"] = row["robots_per_worker_cpu_s"] / base["robots_per_worker_cpu_s"]
    cols = ["workers", "robots", "keys", "served", "answered", "delivered", "lat_p50_ms", "lat_p99_ms",
            "missed", "tick_p50_ms", "tick_p99_ms", "worker_cpu_per_s", "cpu_ms_per_robot_s",
            "robots_per_worker_cpu_s", "vs_one_worker", "fleet_cpu_per_s", "router_cpu_per_s"]
    title = "sharded controller workers (router, workers and fleet in separate processes)"
    table = format_table(rows, cols, title=title)
    table += "\n" + ratio_lines(rows)
    load = os.getloadavg()
    table += (f"\nload average (1 min) before the run {load_before:.1f}, after {load[0]:.1f}, "
              f"on {os.cpu_count()} CPUs")
    emit({"benchmark": "scale", "goal": {"lat_p99_ms": LP99_GOAL_MS, "missed": MISSED_GOAL, "ratio": 0.9},
          "rows": rows, "loadavg_before": load_before, "loadavg_after": list(load),
          "command": "lodestar bench scale " + " ".join(argv or [])}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
