"""The per-robot publish and receive paths of zenoh-python: messages per CPU-second, for the fleet emulator.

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
  finiteness check, each pose stamped as it goes out (`bench.fleet_emulator`'s path);
- ``publisher, msgpack``: the same Struct as msgspec MessagePack (binary, 20 bytes shorter): for comparison
  only, no controller decodes a binary per-robot pose (only batches have a binary form, LSP1).

Then the commands' way back: a process publishes ``min(N, 500)`` robots' `Command` at 20 Hz on
``lodestar/cmd/{robot}``, and a fresh receiver process per path takes them for a few seconds (decoding
each): received per CPU-second of the receiver (all threads):

- ``subscriber per robot, callback``: zenoh-python's default `Callback` (``indirect=True``: each subscriber's
  callback runs in its own Python thread);
- ``subscriber per robot, direct callback``: ``Callback(f, indirect=False)``, run on Zenoh's thread (the
  emulator's choice);
- ``subscriber per robot, channel``: the default FIFO channels, drained by the main loop each period (a
  command is stamped when drained, up to a period late);
- ``one wildcard, callback``: ``lodestar/cmd/*``, one subscriber (each emulator process would receive
  every robot's commands, K times the traffic);
- ``own prefix, FIFO and thread``: `bench.fleet_emulator.CommandInbox`, the emulator's path: one subscriber
  on the process's own ``lodestar/cmd/e0-$*`` into a FIFO, drained by one thread stamping each command;
- ``own prefix, callback``: the same expression with zenoh-python's default callback (its own Python thread).

The commands go to the ids of emulator process 0 of 2 (`bench.fleet_emulator.robot_ids`: ``e0-b0000``,
``e0-b0002``, ..), on their own keys, for every path.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from typing import Any

import numpy as np

PATHS = ("session.put", "publisher, numpy scalars", "publisher, floats", "publisher, Struct",
         "publisher, msgpack")
#: Robots of the receive paths: zenoh-python's default callbacks start a Python thread per subscriber, so
#: thousands of them load the shared machine (2500 took the load average to 500 here); 500 show the cost.
RECEIVE_ROBOTS = 500
RECEIVE = ("subscriber per robot, callback", "subscriber per robot, direct callback",
           "subscriber per robot, channel", "one wildcard, callback", "own prefix, FIFO and thread",
           "own prefix, callback")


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
                        p.put(enc(pose(time.time(), x, y, 0.0, vx, vy)))
                else:
                    for p, (x, y, vx, vy) in zip(pubs, rows, strict=True):
                        p.put(menc(pose(t0, x, y, 0.0, vx, vy)))
            puts += n
            pos += vel * period
        cpu, main = time.process_time() - c0, time.thread_time() - m0
        time.sleep(0.3)  # the last puts reach the sink
    out.put({"path": path, "puts": puts, "cpu_s": cpu, "main_s": main})


def _commander(endpoint: str, n: int, rate: float, ready: Any, stop: Any, sent: Any) -> None:
    import zenoh

    from bench.fleet_emulator import robot_ids
    from clients import protocol as wire
    from clients.zenoh_config import make_config

    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        pubs = [s.declare_publisher(wire.cmd_key(rid)) for rid in robot_ids(2 * n, 2)[0::2]]
        ready.set()
        seq, period = 0, 1.0 / rate
        t_next = time.time()
        while not stop.is_set():
            seq += 1
            t = time.time()
            for p in pubs:
                p.put(wire.encode_command(t, 0.1, 0.2, 0.0, 0.0, seq, pose_t=t, state="navigating",
                                          worker="w0"))
            sent.value += n
            t_next = max(t_next + period, time.time())  # late (a loaded box): no burst to catch up
            time.sleep(max(0.0, t_next - time.time()))


def _receiver(endpoint: str, path: str, n: int, rate: float, seconds: float, out: Any, sent: Any) -> None:
    import zenoh

    from bench.fleet_emulator import CommandInbox, cmd_expr, robot_ids
    from clients import protocol as wire
    from clients.zenoh_config import make_config

    inbox: list[tuple[float, Any, bytes]] = []
    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        subs = []
        ids = robot_ids(2 * n, 2)[0::2]
        keys = [wire.cmd_key(rid) for rid in ids]
        if path == "subscriber per robot, callback":
            subs = [s.declare_subscriber(k, lambda smp, j=j: inbox.append(
                (time.time(), j, smp.payload.to_bytes()))) for j, k in enumerate(keys)]
        elif path == "subscriber per robot, direct callback":
            subs = [s.declare_subscriber(k, zenoh.handlers.Callback(
                lambda smp, j=j: inbox.append((time.time(), j, smp.payload.to_bytes())), indirect=False))
                for j, k in enumerate(keys)]
        elif path == "subscriber per robot, channel":
            subs = [s.declare_subscriber(k) for k in keys]
        elif path == "own prefix, FIFO and thread":
            CommandInbox(s, 0, ids, inbox)  # its thread ends with the session
        elif path == "own prefix, callback":
            rows = {k: j for j, k in enumerate(keys)}
            subs = [s.declare_subscriber(cmd_expr(0), lambda smp: inbox.append(
                (time.time(), rows.get(str(smp.key_expr)), smp.payload.to_bytes())))]
        else:
            subs = [s.declare_subscriber(wire.CMD_SUB, lambda smp: inbox.append(
                (time.time(), str(smp.key_expr), smp.payload.to_bytes())))]
        time.sleep(1.0)  # declarations reach the router
        drain = path == "subscriber per robot, channel"
        c0, got, s0 = time.process_time(), 0, sent.value
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if drain:
                now = time.time()
                for j, sub in enumerate(subs):
                    while (smp := sub.try_recv()) is not None:
                        inbox.append((now, j, smp.payload.to_bytes()))
            batch = inbox[:len(inbox)]
            del inbox[:len(batch)]
            for _, _, b in batch:
                wire.Command.decode(b)
            got += len(batch)
            time.sleep(1.0 / rate)
        cpu, s1 = time.process_time() - c0, sent.value
        for sub in subs:
            sub.undeclare()
    out.put({"path": path, "got": got, "cpu_s": cpu, "sent": s1 - s0})


def run_receive(endpoint: str, ctx: Any, n: int, rate: float, seconds: float,
                paths: tuple[str, ...] = RECEIVE) -> list[dict[str, Any]]:
    """One row per receive path: ``received_per_cpu_s`` (all threads), ``received`` (of those sent)."""
    stop, ready = ctx.Event(), ctx.Event()
    sent = ctx.Value("q", 0, lock=False)  # one writer
    cmd = ctx.Process(target=_commander, args=(endpoint, n, rate, ready, stop, sent), daemon=True)
    cmd.start()
    rows = []
    try:
        ready.wait(60)
        for path in paths:
            q = ctx.Queue()
            p = ctx.Process(target=_receiver, args=(endpoint, path, n, rate, seconds, q, sent), daemon=True)
            p.start()
            r = q.get(timeout=120 + 4 * seconds)
            p.join(15)
            rows.append({"path": path, "robots": n, "rate_hz": rate,
                         "received_per_cpu_s": round(r["got"] / r["cpu_s"]) if r["cpu_s"] > 0 else None,
                         "cpu_per_s": round(r["cpu_s"] / seconds, 3),
                         # of the commands sent while it measured (a few in flight at either end)
                         "received": round(r["got"] / r["sent"], 3) if r["sent"] else None})
    finally:
        stop.set()
        cmd.join(10)
        if cmd.is_alive():
            cmd.kill()
    return rows


def run_paths(n: int = 2500, rate: float = 20.0, seconds: float = 3.0,
              paths: tuple[str, ...] = PATHS, receive: tuple[str, ...] = RECEIVE) -> list[dict[str, Any]]:
    """One row per publish path (``puts_per_cpu_s`` of all threads, ``main_thread_share``, ``received``),
    then one per receive path (`run_receive`)."""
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
        rows += run_receive(ep, ctx, min(n, RECEIVE_ROBOTS), rate, seconds, receive)
    finally:
        stop.set()
        for h in helpers:
            h.join(10)
            if h.is_alive():
                h.kill()
    return rows
