"""The benchmarks' fleet emulator split over K spawned processes: 5000 robots on one key each at 20 Hz.

One Python process cannot publish 5000 per-robot poses and take 5000 commands at 20 Hz (200 000 Zenoh
messages a second, about 1.3 CPU-seconds a second on the cheapest paths measured here). `run_emulators`
starts K emulator processes with the ``spawn`` start method, each its own Zenoh session in client mode to
the benchmark's router; each publishes the poses of its share of the robots and answers (applies) their
commands. It is a load generator with its own measurement, so it lives in ``bench/`` beside
`bench.zenoh_loop` (whose one-process fleet it generalises), not in ``clients/``, which holds what a user's
fleet runs.

Robots: robot i at the lattice point i of `bench.zenoh_loop`. Process k of K emulates robot i iff
``i % K == k`` (`shard`): a stable rule (a robot's process depends only on its index and K), balanced to one
robot, and blind to ownership (rendezvous hashing of the ids), so every process carries about 1/K of every
worker's robots. Ids (`robot_ids`): batched ``b{i:04d}`` as `bench.zenoh_loop`; one key per robot
``e{k}-b{i:04d}``, the process's number first, so one key expression (`cmd_expr`) matches its robots' command
keys and no other process's.

Per robot keys: each process declares one publisher ``lodestar/pose/{robot}`` per robot it emulates, and one
subscriber on ``lodestar/cmd/e{k}-$*`` (`CommandInbox`): each robot's commands still come on its own key
``lodestar/cmd/{robot}``, Zenoh delivers each to one process only, and the workers' side is as for any fleet.
Poses go out on the cheapest path `bench.publish_paths` measured: declared publishers, plain floats, the
protocol's msgspec JSON encoder on the `Pose` Struct, each pose stamped as it goes out; commands come in
through the subscriber's FIFO, drained by one thread that stamps each as it takes it (in isolation ~5-7 us
of CPU a command against ~13-18 for the per-key direct callbacks used before; in the running emulator the
process's CPU per message fell ~20-45 %: docs/sharding.md, scale5). Batched:
process k is fleet ``fleet{k}``
(``fleet`` when K = 1) with per-owner batches (`clients.owner_batches`); the workers answer each fleet on its
own ``lodestar/cmds/{fleet}``.

With ``phase="locked"`` (the default) each process phase-locks to the ticks as `bench.zenoh_loop` does (the
workers tick on wall-clock multiples of the period, so one phase serves every worker): each pose waits only
the fleet's lead before a tick. With ``phase="random"`` each robot publishes at its own random phase, steady
at the rate (`PhaseSchedule`; batched, each process's batch at a random phase of its own), as the robots of a
real fleet do on their own clocks: a pose then waits up to a period for a once-a-period tick (uniformly:
p99 0.99 of a period), or up to a sub-period with ``--subticks K`` (`service.node_tick`). Until the window
is set it publishes every
`SERVE_EVERY`-th period only (serving: the workers plan every robot first).

The measurement window is common: each process reports when all its robots have been commanded; the parent
sets ``[w0, w1)`` (monotonic s: one clock for every process of the host) to ``warmup`` s after the last of
them (or after the give-up time) and writes it to a shared array every process reads. A pose counts in the
window if it was sent in it. Merge of the K results (`merge`), with ``s_k`` poses sent in the window by
process k, ``a_k`` of them answered, ``L_k`` their latencies (first command echoing the pose's ``t``, minus
``t``, both on the host's wall clock), ``g_k`` commands received and ``e_k`` expected from the sequence
numbers (per robot, or per fleet and worker for batches: ``max - min + 1``), ``C_k(t)`` the process's CPU
time:

- answered = sum a_k / sum s_k;
- latency p50 / p99 = the percentiles of the union L_1 + ... + L_K (pose by pose; never a mean of the K
  p99s);
- delivered = sum g_k / sum e_k;
- emulator CPU [s/s] = sum_k (C_k(w1) - C_k(w0)) / (w1 - w0) (every thread of every process; C_k
  interpolated between its 0.25 s samples);
- per process, beside it: its CPU [s/s], its CPU per message of the window (``us_per_msg``: poses sent plus
  commands received, so runs answered more or less compare) with both counts, publications made in the
  window over ``rate x (w1 - w0)``, and the p99 of how late a publication started after its scheduled time
  [ms]: a process out of CPU publishes late or fewer times.
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.zenoh_loop import (
    SERVE_S_PER_ROBOT,
    CpuSampler,
    _layout,
    answer_stats,
    apply_reply,
    cpu_in,
    held_velocity,
    next_publication,
    send_goals,
    wait_for_workers,
)

__all__ = ["PHASES", "CommandInbox", "PhaseSchedule", "auto_processes", "cmd_expr", "merge", "robot_ids",
           "run_emulators", "shard"]

#: Per-robot messages (poses out plus commands in) `auto_processes` gives one emulator process per second:
#: about half of what one core did here on the chosen paths (`bench.publish_paths`: some 300 000 puts and
#: 100 000 commands received per CPU-second), so a process keeps its 20 Hz with headroom.
MESSAGES_PER_PROCESS_S = 60_000
#: Until the window is set (every robot of every process commanded once, or the give-up time), a process
#: publishes every SERVE_EVERY-th period only (5 Hz at 20 Hz, under the workers' 0.5 s pose timeout), so the
#: workers plan and admit a 5000-robot fleet with CPU to spare instead of taking 100 000 poses a second.
SERVE_EVERY = 4
#: The fleet's publication phases: ``locked`` to the workers' ticks (every pose just before a tick, the
#: latency a fleet that knows the ticks sees), or ``random`` (`PhaseSchedule`: what a real fleet sees).
PHASES = ("locked", "random")


class PhaseSchedule:
    """Publication times of ``m`` robots at one rate, each at its own random phase (a fleet not phase-locked
    to the workers' ticks: each robot on its own clock, as a real fleet).

    Robot ``i`` publishes at ``start + phase_i + j * period`` (wall clock [s], ``phase_i`` uniform in
    ``[0, period)`` on a grid of ``quantum`` [s], seeded: the process wakes once a millisecond, not once a
    robot; each pose is stamped as it goes out), steady: a publication made late moves no later one (a robot
    more than a period behind skips the slots it missed). ``rounds[i]``: publications taken so far.
    """

    def __init__(self, m: int, period: float, *, seed: int = 0, start: float | None = None,
                 quantum: float = 0.001) -> None:
        rng = np.random.default_rng(seed)
        t = time.time() if start is None else start
        self.period = float(period)
        slots = max(1, int(round(period / quantum)))
        self.due = (t - t % period + period) + rng.integers(0, slots, m) * (period / slots)
        self.rounds = np.zeros(m, np.int64)

    def take(self, now: float, early: float = 2e-4) -> tuple[np.ndarray, float, float]:
        """The robots due by ``now`` (+ ``early`` [s]): their indices, the earliest of their due times, and
        the next due time of any robot once they are taken [s]."""
        sel = np.flatnonzero(self.due <= now + early)
        first = math.nan
        if len(sel):
            d = self.due[sel]
            first = float(d.min())
            self.due[sel] = d + self.period * np.maximum(np.floor((now - d) / self.period) + 1.0, 1.0)
            self.rounds[sel] += 1
        return sel, first, float(self.due.min())


def robot_ids(n: int, processes: int | None = None) -> list[str]:
    """The benchmark fleet's robot ids, by robot index: ``b0000 ..`` (``b{i:04d}``, as `bench.zenoh_loop`;
    batched fleets), or with ``processes`` K (one key per robot) ``e{k}-b{i:04d}`` with ``k = i % K`` the
    robot's emulator process (`shard`), so `cmd_expr` (k) matches that process's robots' command keys and no
    other's."""
    if processes is None:
        return [f"b{i:04d}" for i in range(n)]
    return [f"e{i % processes}-b{i:04d}" for i in range(n)]


def cmd_expr(k: int) -> str:
    """The key expression of emulator process ``k``'s robots' commands, ``lodestar/cmd/e{k}-$*`` (`robot_ids`
    with processes: ``e1-$*`` is not matched by ``e10-b0001``, whose third character is not ``-``)."""
    from clients.protocol import CMD_PREFIX

    return f"{CMD_PREFIX}/e{int(k)}-$*"


class CommandInbox:
    """One emulator process's commands in (one key per robot): one subscriber on `cmd_expr` (k) into a Zenoh
    FIFO channel, drained by one Python thread that blocks in ``recv`` and takes whatever else has queued
    with ``try_recv``; each command appended to ``inbox`` as ``(arrival, robot row, payload)``, its arrival
    stamped (``time.time()``) as the thread takes it from the FIFO: when the emulator's Python first sees it,
    as a direct callback's stamp was. Each robot still receives its own commands on its own key
    ``lodestar/cmd/{robot}``: the subscriber only matches this process's robots, and the workers put exactly
    as before.

    Why: 500 per-key direct callbacks (``zenoh.handlers.Callback(..., indirect=False)``) cost ~13-18 us of CPU
    a command in isolation (Zenoh's thread taking the GIL once a command); one wildcard direct callback the
    same; the FIFO drained by a thread ~5-7 us (docs/sharding.md, scale5). The thread ends when the session
    closes (its ``recv`` raises): the subscriber is not undeclared while the thread waits in ``recv``
    (zenoh-python refuses: "Already borrowed").
    """

    #: FIFO capacity [samples]: periods of 500 commands; a full FIFO holds Zenoh's thread back (no drop).
    CAPACITY = 8192

    def __init__(self, session: Any, k: int, ids: Sequence[str], inbox: list) -> None:
        import threading

        import zenoh

        from clients import protocol as wire

        rows = {wire.cmd_key(rid): j for j, rid in enumerate(ids)}
        self.sub = session.declare_subscriber(cmd_expr(k), zenoh.handlers.FifoChannel(self.CAPACITY))
        self.foreign = 0  # commands on a key of the prefix that is not one of this process's robots
        self._thread = threading.Thread(target=self._drain, args=(rows, inbox), daemon=True,
                                        name="lodestar-emulator-cmds")
        self._thread.start()

    def _drain(self, rows: dict[str, int], inbox: list) -> None:
        import zenoh

        recv, try_recv, clock, add = self.sub.recv, self.sub.try_recv, time.time, inbox.append
        try:
            while True:
                smp = recv()
                while smp is not None:
                    j = rows.get(str(smp.key_expr))
                    if j is None:
                        self.foreign += 1
                    else:
                        add((clock(), j, smp.payload.to_bytes()))
                    smp = try_recv()
        except zenoh.ZError:  # the session closed: the channel is empty and closed
            return

    def join(self, timeout: float) -> None:
        """Wait for the draining thread (after the session closed) [s]."""
        self._thread.join(timeout)


def shard(n: int, k: int, processes: int) -> np.ndarray:
    """Indices of the robots that emulator process ``k`` of ``processes`` emulates (``i % K == k``)."""
    if not 0 <= k < processes:
        raise ValueError(f"emulator process {k} is not one of 0..{processes - 1}")
    return np.arange(k, n, processes)


def auto_processes(n: int, rate: float, keys: str, cpus: int | None = None) -> int:
    """How many emulator processes to start: batched, one; per robot keys, enough that each carries at most
    `MESSAGES_PER_PROCESS_S` messages (2 per robot and tick), and at most the machine's CPU count (a process
    beyond that buys no CPU)."""
    if keys != "per-robot":
        return 1
    import os

    want = math.ceil(2.0 * n * rate / MESSAGES_PER_PROCESS_S)
    return max(1, min(want, cpus or os.cpu_count() or 1, n))


def _emulator_proc(endpoint: str, n: int, k: int, processes: int, rate: float, keys: str, phase: str,
                   window: Any, out: Any, workers: Sequence[str], nice: int | None = None) -> None:
    """Emulator process k, robots ``shard(n, k, processes)``: puts ("served", k, t), then its figures."""
    import os

    import zenoh

    from clients import protocol as wire
    from clients.command_filter import ALIVE_WATCH, CommandFilter
    from clients.owner_batches import OwnerBatchPublisher
    from clients.zenoh_config import make_config

    if nice is not None:
        os.setpriority(os.PRIO_PROCESS, 0, int(nice))
    batched = keys != "per-robot"
    binary = keys.startswith("batched-bin")
    per_owner = batched and not keys.endswith("-shared")
    locked = phase == "locked"
    fleet = "fleet" if processes == 1 else f"fleet{k}"
    mine = shard(n, k, processes)
    m = len(mine)
    all_ids = robot_ids(n, None if batched else processes)
    ids = [all_ids[i] for i in mine]
    index = {rid: j for j, rid in enumerate(ids)}
    pos = _layout(n)[0][mine].copy()
    vel = np.zeros((m, 2))
    horizon = np.full((m, 3), np.nan)  # each robot's command's validity horizon (apply_reply)
    period = 1.0 / rate
    inbox: list[tuple[float, int, bytes]] = []  # (arrival, local robot index or -1 for a batch, payload)
    encode, clock = _pose_encoder(), time.time

    sent_t: list[Any] = []  # per publication in the window: its stamp (batches) or every robot's (an array)
    raw: list[tuple[float, int, bytes]] = []
    heard = np.zeros(m, bool)
    late: list[float] = []
    pub_s: list[float] = []
    rounds = 0
    served_at: float | None = None
    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        subs = []
        if batched:
            subs.append(s.declare_subscriber(
                wire.cmds_key(fleet), lambda smp: inbox.append((time.time(), -1, smp.payload.to_bytes()))))
        else:  # one subscriber on the process's own prefix, its FIFO drained by one thread (CommandInbox)
            cmd_in = CommandInbox(s, k, ids, inbox)
        wait_for_workers(s, len(workers or [1]))
        cpu = CpuSampler()
        send_goals(s, ids, pos)
        pubs = [] if batched else [s.declare_publisher(wire.pose_key(rid)) for rid in ids]
        bpub = s.declare_publisher(wire.poses_key(fleet)) if batched and not per_owner else None
        members = CommandFilter(ids)  # only its membership is used: the live workers, as robots see them
        alive = s.liveliness().declare_subscriber(ALIVE_WATCH, members.on_alive, history=True)
        opub = OwnerBatchPublisher(s, fleet, ids) if per_owner else None
        tick_phase: float | None = None
        pub_dur = 0.0
        loops = 0
        t_next = time.time()
        give_up = time.monotonic() + 90 + SERVE_S_PER_ROBOT * n
        # random phases: each robot its own (batched: the process's batch one of its own), steady at the rate
        sched = PhaseSchedule(1 if batched else m, period, seed=k) if not locked else None
        while True:
            mono = time.monotonic()
            w0, w1 = window[0], window[1]
            if mono >= w1 + 0.5:  # trailing commands collected
                break
            # ---- commands: kept from the window's start for the analysis, the newest per robot applied
            got = inbox[:len(inbox)]
            del inbox[:len(got)]
            if mono >= w0:
                raw.extend(got)
            t_cmd = None
            for at, j, b in got:
                t_cmd = apply_reply(b, j, index, vel, heard, horizon, at)
            if locked and t_cmd is not None and tick_phase is None:
                # locked once: the workers tick on wall-clock multiples of their (sub-)period, so one phase
                # holds; followed command by command, it would move between a period's K sub-tick phases
                tick_phase = t_cmd % period
            if served_at is None and (heard.all() or mono > give_up):
                served_at = mono
                out.put(("served", k, mono))
            if sched is not None:  # random phases: the robots (or the batch) due now
                sel, t_due, t_next = sched.take(time.time())
                if not len(sel):
                    time.sleep(min(max(0.0, t_next - time.time()), 0.005))
                    continue
                t_next = t_due
            if sched is not None and not batched:
                if time.monotonic() >= w1:
                    continue
                if w0 == math.inf:  # serving: every SERVE_EVERY-th of each robot's publications
                    sel = sel[sched.rounds[sel] % SERVE_EVERY == 1]
                    if not len(sel):
                        continue
                t0 = time.time()
                drive = held_velocity(vel[sel], horizon[sel], t0)  # braked past their horizon
                pos[sel] += drive * period * (SERVE_EVERY if w0 == math.inf else 1)
                stamps = []
                for j, (x, y, vx, vy) in zip(sel.tolist(), np.column_stack([pos[sel], drive]).tolist(),
                                             strict=True):
                    stamps.append(t := clock())
                    pubs[j].put(encode(t, x, y, vx, vy))
                t1 = time.time()
                if w0 <= time.monotonic() < w1:
                    sent_t.append((sel, np.asarray(stamps)))
                    rounds += len(sel) / m
                    late.append(max(0.0, t0 - t_next))
                    pub_s.append(t1 - t0)
                continue
            if sched is None:  # ---- next publication: phase-locked to the ticks, or on its own schedule
                t_next = next_publication(time.time(), t_next, period, tick_phase if locked else None,
                                          pub_dur)
                time.sleep(max(0.0, t_next - time.time()))
            loops += 1
            if time.monotonic() >= w1 or (w0 == math.inf and loops % SERVE_EVERY):
                continue
            drive = held_velocity(vel, horizon, time.time())  # the commands, braked past their horizon
            pos += drive * period * (SERVE_EVERY if w0 == math.inf else 1)
            t0 = time.time()
            if opub is not None:
                opub.publish(t0, np.column_stack([pos, np.zeros(m), drive]), members.workers,
                             now=time.monotonic(), reply="batched", binary=binary)
            elif batched:
                bpub.put(wire.BatchedPoses(t0, tuple(ids), np.column_stack([pos, np.zeros(m), drive]),
                                           "batched").encode(binary=binary))
            else:
                # the cheapest per-robot path measured (bench.publish_paths): declared publishers, plain
                # floats, one msgspec encode per robot; each pose stamped as it goes out, so its latency is
                # not charged the robots published before it in this round
                stamps = []
                rows = np.column_stack([pos, drive]).tolist()
                for p, (x, y, vx, vy) in zip(pubs, rows, strict=True):
                    stamps.append(t := clock())
                    p.put(encode(t, x, y, vx, vy))
            t1 = time.time()
            pub_dur = 0.8 * pub_dur + 0.2 * (t1 - t0)
            mono = time.monotonic()
            if w0 <= mono < w1:
                sent_t.append(t0 if batched else np.asarray(stamps))
                rounds += 1
                late.append(max(0.0, t0 - t_next))
                pub_s.append(t1 - t0)
        for sub in subs:
            sub.undeclare()
        alive.undeclare()
        if opub is not None:
            opub.close()
    if not batched:  # the session closed: its FIFO with it, so the draining thread has left recv
        cmd_in.join(5.0)
    out.put(("emulator", k, _analyse(raw, sent_t, ids, index, heard, cpu.stop(), rounds, late, pub_s,
                                              list(workers))))


def _pose_encoder() -> Any:
    """``(t, x, y, vx, vy) -> bytes`` of a `clients.protocol.Pose` (yaw 0), the protocol's JSON, without the
    finiteness check (the emulator's numbers are finite)."""
    from clients import protocol as wire
    from clients.protocol._codec import ENCODER

    enc, pose = ENCODER.encode, wire.Pose
    return lambda t, x, y, vx, vy: enc(pose(t, x, y, 0.0, vx, vy))


def _analyse(raw: list[tuple[float, int, bytes]], sent_t: list[Any], ids: list[str], index: dict[str, int],
             heard: np.ndarray, cpu: list, rounds: int, late: list[float], pub_s: list[float],
             workers: list[str]) -> dict[str, Any]:
    """One process's figures (`bench.zenoh_loop.answer_stats`: the first answer of every pose sent in the
    window, sequence gaps per robot, or per worker for the batches), with its CPU and publishing."""
    return {**answer_stats(raw, sent_t, len(ids), index, workers), "robots": len(ids),
            "served": int(heard.sum()), "cpu": cpu, "rounds": rounds, "late": late, "pub_s": pub_s}


def merge(parts: list[dict[str, Any]], window: tuple[float, float], rate: float) -> dict[str, Any]:
    """The K processes' results as one fleet's (the formulas in the module docstring)."""
    w0, w1 = window
    span = w1 - w0
    sent = sum(p["sent"] for p in parts)
    got = sum(p["got"] for p in parts)
    expected = sum(p["expected"] for p in parts)
    cpus = [cpu_in(p["cpu"], w0, w1) / span for p in parts]
    return {
        "sent": sent, "answered": sum(p["answered"] for p in parts),
        "lat": [x for p in parts for x in p["lat"]],
        "lat_to_tick": [x for p in parts for x in p.get("lat_to_tick", ())],
        "lat_from_tick": [x for p in parts for x in p.get("lat_from_tick", ())],
        "served": sum(p["served"] for p in parts),
        "delivered": got / expected if expected else 0.0,
        "window": [w0, w1],
        "cpu_per_s": float(sum(cpus)),
        "per_process": [{"robots": p["robots"], "cpu_per_s": round(c, 3),
                         # CPU per message of the window (poses sent, commands received) [us]: comparable
                         # between runs that published or were answered more or less
                         "us_per_msg": round(1e6 * c * span / (p["sent"] + p["got"]), 2)
                         if p["sent"] + p["got"] else None,
                         "poses": p["sent"], "cmds": p["got"],
                         "published": round(p["rounds"] / (rate * span), 3),
                         "late_p99_ms": round(1000.0 * float(np.percentile(p["late"], 99)), 1) if p["late"]
                         else None,
                         "publish_p99_ms": round(1000.0 * float(np.percentile(p["pub_s"], 99)), 1)
                         if p["pub_s"] else None}
                        for p, c in zip(parts, cpus, strict=True)],
    }


def run_emulators(ctx: Any, endpoint: str, n: int, rate: float, keys: str, *, processes: int,
                  workers: Sequence[str], phase: str = "locked", warmup: float = 1.0, duration: float = 4.0,
                  procs: list | None = None, timeout: float | None = None,
                  nice: int | None = None) -> dict[str, Any]:
    """Emulate ``n`` robots in ``processes`` spawned processes against the router at ``endpoint``; returns the
    merged figures (`merge`). Raises `TimeoutError` if a process does not report in time.

    ``ctx``: the ``spawn`` multiprocessing context; ``procs``: a list the started processes are appended to
    (the caller joins them); ``workers``: the worker ids the emulators wait for (liveliness) before sending
    goals; ``nice``: the processes' scheduler nice value (None: unchanged).
    """
    if processes < 1:
        raise ValueError("processes must be at least 1")
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {', '.join(PHASES)}, got {phase!r}")
    out = ctx.Queue()
    window = ctx.Array("d", [math.inf, math.inf], lock=False)
    started = []
    for k in range(processes):
        p = ctx.Process(target=_emulator_proc, daemon=True,
                        args=(endpoint, n, k, processes, rate, keys, phase, window, out, list(workers),
                              nice))
        p.start()
        started.append(p)
    if procs is not None:
        procs.extend(started)
    limit = timeout if timeout is not None else 240 + duration + SERVE_S_PER_ROBOT * n
    end = time.monotonic() + limit
    served: list[float] = []
    parts: dict[int, dict[str, Any]] = {}
    try:
        while len(served) < processes:
            kind, k, val = out.get(timeout=max(0.1, end - time.monotonic()))
            if kind == "served":
                served.append(val)
        w0 = max(served) + warmup
        window[0], window[1] = w0, w0 + duration  # w0 first: a reader seeing w1 finite sees w0 too
        while len(parts) < processes:
            kind, k, val = out.get(timeout=max(0.1, end + duration - time.monotonic()))
            if kind == "emulator":
                parts[k] = val
    except queue.Empty:
        raise TimeoutError(f"emulator processes: {len(served)} served, {len(parts)} of {processes} "
                           "reported in time") from None
    finally:
        if len(parts) < processes:  # let every process leave its loop
            now = time.monotonic()
            window[0], window[1] = min(window[0], now), min(window[1], now)
    return merge([parts[k] for k in range(processes)], (window[0], window[1]), rate)


