"""Zenoh's cost of one wildcard pose subscriber against one subscriber per robot (the sharding design choice).

    python -m bench.zenoh_subs [--robots 1000] [--duration 4] [--json out.json]

On one host, in spawned processes: a router on a free loopback port, a publisher with one declared publisher
per robot putting a 88-byte pose on ``lodestar/pose/b{i:04d}`` at 20 Hz, and, one after another, a subscriber
process per variant that *owns* every robot (one worker) or every second robot (one of two workers):

- ``wild-ring``: one ``lodestar/pose/*`` subscriber into a ring, drained every 0.5 ms, samples of robots not
  owned dropped by key (what every worker did before per-owner subscriptions);
- ``per-ring-tick`` / ``per-ring-4ms``: one subscriber per owned robot into a ring of one sample, each ring
  polled once per 50 ms tick / every 4 ms (``service.node_intake.PoseSubscriptions``);
- ``per-cb``, ``per-cb-direct``, ``wild-cb``: Python callbacks per robot (Zenoh's default: each run on a
  separate Python thread; or on Zenoh's own thread) and one wildcard callback.

Reported per variant: the subscriber process's CPU [s/s] (Zenoh's threads included), samples of own and of
other robots received per second, the router's CPU [s/s], and the wall time to declare and undeclare the
subscribers. Then how one declaration's cost grows with the subscribers a session already holds.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import struct
import threading
import time
from typing import Any

from bench._report import add_json_argument, emit, format_table

__all__ = ["main"]

RATE_HZ = 20.0
VARIANTS = ("wild-ring", "per-ring-tick", "per-ring-4ms", "per-cb", "per-cb-direct", "wild-cb")


def _config(mode: str, ep: str) -> Any:
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints", json.dumps([ep]))
    return c


def _router(ep: str, ready: Any, stop: Any) -> None:
    import zenoh

    with zenoh.open(_config("router", ep)):
        ready.set()
        stop.wait(600)


def _publisher(ep: str, n: int, ready: Any, stop: Any) -> None:
    import zenoh

    with zenoh.open(_config("client", ep)) as s:
        pubs = [s.declare_publisher(f"lodestar/pose/b{i:04d}") for i in range(n)]
        ready.set()
        nxt = time.monotonic()
        while not stop.is_set():
            for i, p in enumerate(pubs):
                p.put(struct.pack("<6d", time.time(), i, 0, 0, 0, 0) + b"x" * 40)
            nxt += 1.0 / RATE_HZ
            time.sleep(max(0.0, nxt - time.monotonic()))


def _subscriber(ep: str, n: int, variant: str, share: int, duration: float, q: Any) -> None:
    import zenoh

    owned = {f"lodestar/pose/b{i:04d}" for i in range(n) if i % share == 0}
    got = [0, 0]
    box: dict[str, bytes] = {}
    lock = threading.Lock()
    stop = threading.Event()

    def keep(sample: Any) -> None:
        key = str(sample.key_expr)
        if key in owned:
            b = sample.payload.to_bytes()
            with lock:
                box[key] = b
            got[0] += 1
        else:
            got[1] += 1

    with zenoh.open(_config("client", ep)) as s:
        t0 = time.perf_counter()
        subs: list[Any] = []
        if variant == "wild-ring":
            subs = [s.declare_subscriber("lodestar/pose/*", zenoh.handlers.RingChannel(2 * n))]

            def loop() -> None:
                while not stop.is_set():
                    k = 0
                    while (sample := subs[0].try_recv()) is not None:
                        k += 1
                        keep(sample)
                    if not k:
                        time.sleep(0.0005)
        elif variant.startswith("per-ring"):
            period = 1.0 / RATE_HZ if variant == "per-ring-tick" else 0.004
            subs = [s.declare_subscriber(k, zenoh.handlers.RingChannel(1)) for k in sorted(owned)]

            def loop() -> None:
                nxt = time.monotonic()
                while not stop.is_set():
                    for sub in subs:
                        sample = sub.try_recv()
                        if sample is not None:
                            keep(sample)
                    nxt += period
                    time.sleep(max(0.0, nxt - time.monotonic()))
        else:
            handler = zenoh.handlers.Callback(keep, indirect=False) if variant == "per-cb-direct" else keep
            keys = ["lodestar/pose/*"] if variant == "wild-cb" else sorted(owned)
            subs = [s.declare_subscriber(k, handler) for k in keys]

            def loop() -> None:
                stop.wait()
        declare_s = time.perf_counter() - t0
        th = threading.Thread(target=loop, daemon=True)
        th.start()
        time.sleep(1.0)
        c0, w0, g0 = time.process_time(), time.monotonic(), list(got)
        time.sleep(duration)
        c1, w1, g1 = time.process_time(), time.monotonic(), list(got)
        stop.set()
        th.join(2)
        t0 = time.perf_counter()
        for sub in subs:
            sub.undeclare()
        undeclare_s = time.perf_counter() - t0
    span = w1 - w0
    q.put({"variant": variant, "owned": len(owned), "subscribers": len(subs), "cpu_per_s": (c1 - c0) / span,
           "own_per_s": (g1[0] - g0[0]) / span, "other_per_s": (g1[1] - g0[1]) / span,
           "declare_s": declare_s, "undeclare_s": undeclare_s})


def _proc_cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def _declaration_growth(ep: str, steps: tuple[int, ...] = (100, 400, 500, 1000)) -> list[dict[str, Any]]:
    """Wall and CPU time of one declaration as the session's subscribers grow (the router in its process)."""
    import zenoh

    rows = []
    with zenoh.open(_config("client", ep)) as s:
        subs, held = [], 0
        for step in steps:
            t0, c0 = time.perf_counter(), time.process_time()
            subs += [s.declare_subscriber(f"lodestar/pose/g{held + i}", zenoh.handlers.RingChannel(1))
                     for i in range(step)]
            held += step
            rows.append({"held_after": held, "declare_us": 1e6 * (time.perf_counter() - t0) / step,
                         "declare_cpu_us": 1e6 * (time.process_time() - c0) / step})
        t0 = time.perf_counter()
        for sub in subs[-500:]:
            sub.undeclare()
        rows.append({"held_after": held - 500, "undeclare_us": 1e6 * (time.perf_counter() - t0) / 500})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.zenoh_subs", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, default=1000, help="robots publishing at 20 Hz (default 1000)")
    p.add_argument("--duration", type=float, default=4.0, help="measured seconds per variant (default 4)")
    add_json_argument(p)
    args = p.parse_args(argv)
    from clients.zenoh_config import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    ctx = mp.get_context("spawn")
    stop, r_ready, p_ready = ctx.Event(), ctx.Event(), ctx.Event()
    router = ctx.Process(target=_router, args=(ep, r_ready, stop), daemon=True)
    router.start()
    r_ready.wait(30)
    growth = _declaration_growth(ep)
    pub = ctx.Process(target=_publisher, args=(ep, args.robots, p_ready, stop), daemon=True)
    pub.start()
    p_ready.wait(30)
    load_before = os.getloadavg()[0]
    rows = []
    try:
        for share in (2, 1):
            for v in VARIANTS:
                q = ctx.Queue()
                sp = ctx.Process(target=_subscriber, args=(ep, args.robots, v, share, args.duration, q),
                                 daemon=True)
                sp.start()
                time.sleep(1.2)
                rc0, t0 = _proc_cpu(router.pid), time.monotonic()
                row = q.get(timeout=120)
                row["router_cpu_per_s"] = (_proc_cpu(router.pid) - rc0) / (time.monotonic() - t0)
                sp.join(10)
                rows.append(row)
    finally:
        stop.set()
        pub.join(5)
        router.join(5)
    table = format_table(rows, ["variant", "owned", "subscribers", "cpu_per_s", "own_per_s", "other_per_s",
                                "router_cpu_per_s", "declare_s", "undeclare_s"],
                         title=f"{args.robots} robots at 20 Hz: a wildcard, or a subscriber per owned robot")
    table += "\n" + format_table(growth, ["held_after", "declare_us", "declare_cpu_us", "undeclare_us"],
                                 title="one declaration as the subscribers held grow")
    load = os.getloadavg()[0]
    table += f"\nload average (1 min) before {load_before:.1f}, after {load:.1f}, on {os.cpu_count()} CPUs"
    emit({"benchmark": "zenoh_subs", "rows": rows, "declarations": growth, "loadavg_before": load_before,
          "loadavg_after": load}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
