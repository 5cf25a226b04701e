"""The per-robot publish paths of zenoh-python: poses per CPU-second, for the fleet emulator's choice.

`lodestar bench scale --publish-paths [--robots N] [--json]` (the first fleet size; default 2500, an emulator
process's share of 5000) starts with spawn a router, a sink (one client subscribed to ``lodestar/pose/*``,
counting what arrives) and, for each path, a fresh publisher process (a client) that publishes N robots'
poses at 20 Hz for a few seconds, paced as the emulator is. Reported per path: puts per CPU-second of the
publisher process (every thread: Python's and Zenoh's), the main thread's share, and the fraction of puts the
sink received.

Paths (the bytes on the wire are the protocol's JSON `clients.protocol.Pose`, except the last):

- ``session.put``: ``session.put(key, encode_pose(...))`` with the key string, numpy scalars per robot;
- ``publisher, numpy scalars``: declared publishers, ``encode_pose(time.time(), pos[i, 0], ...)`` (the
  one-process fleet of `bench.zenoh_loop` before the emulator);
- ``publisher, floats``: declared publishers, one stamp per publication, rows as Python floats (``tolist``),
  ``encode_pose``;
- ``publisher, Struct``: the same, the `Pose` Struct encoded by the protocol's msgspec encoder without the
  finiteness check (`bench.fleet_emulator`'s path);
- ``publisher, msgpack``: the same Struct as msgspec MessagePack (binary, 20 bytes shorter): for comparison
  only, no controller decodes a binary per-robot pose (only batches have a binary form, LSP1).
"""

from __future__ import annotations

import multiprocessing as mp
import time
from typing import Any

import numpy as np

PATHS = ("session.put", "publisher, numpy scalars", "publisher, floats", "publisher, Struct",
         "publisher, msgpack")


def _router(endpoint: str, ready: Any, stop: Any) -> None:
    import zenoh

    from clients.zenoh_config import make_config

    with zenoh.open(make_config("router", listen=[endpoint])):
        ready.set()
        stop.wait(600)


def _sink(endpoint: str, ready: Any, stop: Any, count: Any) -> None:
    import zenoh

    from clients import protocol as wire
    from clients.zenoh_config import make_config

    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        sub = s.declare_subscriber(wire.POSE_PREFIX + "/*")  # a FIFO channel, drained here
        ready.set()
        while not stop.is_set():
            got = 0
            while sub.try_recv() is not None:
                got += 1
            with count.get_lock():
                count.value += got
            if not got:
                time.sleep(0.001)


def _publisher(endpoint: str, path: str, n: int, rate: float, seconds: float, out: Any) -> None:
    import msgspec
    import zenoh

    from clients import protocol as wire
    from clients.protocol._codec import ENCODER
    from clients.zenoh_config import make_config

    rng = np.random.default_rng(1)
    pos = rng.uniform(0, 100, (n, 2))
    vel = rng.uniform(-0.5, 0.5, (n, 2))
    keys = [wire.pose_key(f"b{i:04d}") for i in range(n)]
    enc, menc, pose = ENCODER.encode, msgspec.msgpack.Encoder().encode, wire.Pose
    encode_pose = wire.encode_pose
    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        pubs = [s.declare_publisher(k) for k in keys]
        time.sleep(0.5)  # declarations reach the router
        period = 1.0 / rate
        t_next = time.time() + period
        c0, m0, puts = time.process_time(), time.thread_time(), 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(max(0.0, t_next - time.time()))
            t_next += period
            t0 = time.time()
            if path == "session.put":
                for i in range(n):
                    s.put(keys[i], encode_pose(time.time(), pos[i, 0], pos[i, 1], 0.0, vel[i, 0], vel[i, 1]))
            elif path == "publisher, numpy scalars":
                for i in range(n):
                    pubs[i].put(encode_pose(time.time(), pos[i, 0], pos[i, 1], 0.0, vel[i, 0], vel[i, 1]))
            else:
                rows = np.column_stack([pos, vel]).tolist()
                if path == "publisher, floats":
                    for p, (x, y, vx, vy) in zip(pubs, rows, strict=True):
                        p.put(encode_pose(t0, x, y, 0.0, vx, vy))
                elif path == "publisher, Struct":
                    for p, (x, y, vx, vy) in zip(pubs, rows, strict=True):
                        p.put(enc(pose(t0, x, y, 0.0, vx, vy)))
                else:
                    for p, (x, y, vx, vy) in zip(pubs, rows, strict=True):
                        p.put(menc(pose(t0, x, y, 0.0, vx, vy)))
            puts += n
            pos += vel * period
        cpu, main = time.process_time() - c0, time.thread_time() - m0
        time.sleep(0.3)  # the last puts reach the sink
    out.put({"path": path, "puts": puts, "cpu_s": cpu, "main_s": main})


def run_paths(n: int = 2500, rate: float = 20.0, seconds: float = 3.0,
              paths: tuple[str, ...] = PATHS) -> list[dict[str, Any]]:
    """One row per path: ``puts_per_cpu_s`` (all threads), ``main_thread_share``, ``received``."""
    from clients.zenoh_config import free_port

    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{free_port()}"
    stop, r1, r2 = ctx.Event(), ctx.Event(), ctx.Event()
    count = ctx.Value("q", 0)
    helpers = [ctx.Process(target=_router, args=(ep, r1, stop), daemon=True),
               ctx.Process(target=_sink, args=(ep, r2, stop, count), daemon=True)]
    rows = []
    try:
        helpers[0].start()
        r1.wait(60)
        helpers[1].start()
        r2.wait(60)
        for path in paths:
            q = ctx.Queue()
            with count.get_lock():
                count.value = 0
            p = ctx.Process(target=_publisher, args=(ep, path, n, rate, seconds, q), daemon=True)
            p.start()
            r = q.get(timeout=120 + 4 * seconds)
            p.join(15)
            time.sleep(0.2)
            rows.append({"path": path, "robots": n, "rate_hz": rate,
                         "puts_per_cpu_s": round(r["puts"] / r["cpu_s"]) if r["cpu_s"] > 0 else None,
                         "cpu_per_s": round(r["cpu_s"] / seconds, 3),
                         "main_thread_share": round(r["main_s"] / r["cpu_s"], 2) if r["cpu_s"] > 0 else None,
                         "received": round(count.value / r["puts"], 4) if r["puts"] else None})
    finally:
        stop.set()
        for h in helpers:
            h.join(10)
            if h.is_alive():
                h.kill()
    return rows
