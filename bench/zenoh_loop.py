"""`lodestar bench loop`: the live Zenoh loop at scale, controller and fleet in separate processes.

For each fleet size (10, 100, 1000 robots), pose transport (one key per robot,
or one batched message per tick answered by one batched command message) and
rate (20, 50 Hz) it starts, with spawn:

- a controller process: `service.node.ControllerNode` in router mode on a free
  loopback port, on an empty map big enough for the fleet;
- a fleet process (a lean load generator, not the full simulated fleet): a Zenoh
  client with N holonomic robots on a lattice 4 m apart, each sent a goal 30 m
  ahead; it publishes every robot's pose at the controller's rate and applies
  the commands it gets back. Batched, it sends one batch per owning worker
  (`clients.owner_batches`; ``batched-shared`` / ``batched-bin-shared``: one
  for all on ``lodestar/poses/fleet``, as before).

Poses carry their send time ``t``; every command echoes the ``pose_t`` it
answers, so the fleet measures pose-to-command latency on its own clock (the
first command answering each pose). By default the fleet is *phase-locked*:
it learns the controller's tick phase from the commands' ``t`` (the scheduled
tick start, same host clock) and publishes a batch of poses so that it has
arrived just before the next tick, as a robot that minimises latency would. With
``--free-running`` it keeps its own phase; a pose then waits up to a whole
period for the next tick (uniform sampling delay), so its p99 is about one
period plus processing: that row is the reference the locked rows compare to.

Reported per configuration: fraction of poses answered; fraction of commands
delivered (sequence numbers without gaps); latency p50/p99 [ms]; controller tick
duration p50/p99 [ms]; missed deadlines (ticks skipped or finished after their
period ended) as a fraction of scheduled ticks. Goals (issue 5): 1000 robots at
20 Hz with every command delivered, latency p99 <= 25 ms and under 0.1 % missed
deadlines; the same for 1000 batched robots at 50 Hz.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table
from clients import protocol as wire
from clients.command_filter import command_hold, command_hold_one, stale_scale

__all__ = ["apply_reply", "held_velocity", "main", "run_config"]

SPACING_M = 4.0
GOAL_AHEAD_M = 30.0
MAX_SPEED = 0.5
LP99_GOAL_MS = 25.0
MISSED_GOAL = 0.001
#: The fleet waits up to 90 s plus this much per robot [s] for every robot to be served (commanded) before
#: measuring anyway: workers plan every robot first (5000 robots on a loaded 2-core box: minutes).
SERVE_S_PER_ROBOT = 0.03


def _layout(n: int) -> tuple[np.ndarray, int, int]:
    side = max(1, math.ceil(math.sqrt(n)))
    k = np.arange(n)
    pos = np.stack([5.0 + SPACING_M * (k % side), 5.0 + SPACING_M * (k // side)], axis=1)
    width = int(10 + SPACING_M * side)
    height = int(10 + SPACING_M * side + GOAL_AHEAD_M + 5)
    return pos, width, height


# --------------------------------------------------------------------------- controller process


#: The name of every `CpuSampler`'s thread (`bench.scale` takes their CPU out of a worker's: the bench's, not
#: the worker's)
SAMPLER_THREAD = "bench-cpu-sampler"


class CpuSampler:
    """This process's CPU time [s] sampled against the monotonic clock every ``every`` s (a thread).

    Subclasses sample something else by overriding `sample` (`bench.scale.ThreadCpu`, `bench.scale.BoxCpu`).
    """

    def __init__(self, every: float = 0.25) -> None:
        self.samples: list[tuple[float, Any]] = []
        self._stop = threading.Event()
        self._every = every
        self._thread = threading.Thread(target=self._run, name=SAMPLER_THREAD, daemon=True)
        self._thread.start()

    def sample(self) -> Any:
        """One sample: this process's CPU time [s]."""
        return time.process_time()

    def _run(self) -> None:
        while True:
            self.samples.append((time.monotonic(), self.sample()))
            if self._stop.wait(self._every):
                self.samples.append((time.monotonic(), self.sample()))
                return

    def stop(self) -> list[tuple[float, Any]]:
        self._stop.set()
        self._thread.join(2)
        return list(self.samples)


def cpu_in(samples: list[tuple[float, float]], t0: float, t1: float) -> float:
    """CPU seconds spent between monotonic ``t0`` and ``t1``, interpolated from `CpuSampler` samples."""
    if len(samples) < 2:
        return math.nan
    a = np.asarray(samples, dtype=float)
    return float(np.interp(t1, a[:, 0], a[:, 1]) - np.interp(t0, a[:, 0], a[:, 1]))


def next_publication(now: float, t_next: float, period: float, tick_phase: float | None,
                     pub_dur: float) -> float:
    """Wall time [s] of the fleet's next pose publication after ``now``: phase-locked ``pub_dur`` plus a
    margin before the controller's tick (its phase ``tick_phase`` in [0, ``period``), learnt from its
    commands' stamps), or, with no phase, the next of its own schedule ``t_next + k * period``."""
    if tick_phase is not None:
        lead = pub_dur + max(0.002, 0.15 * period)
        t_next = now - (now % period) + (tick_phase - lead) % period
        while t_next <= now + 0.3 * period:
            t_next += period
        return t_next
    while t_next <= now:
        t_next += period
    return t_next


def wait_for_workers(s: Any, n: int, timeout: float = 60.0) -> None:
    """Wait (at most ``timeout`` s) until ``n`` controller tokens are alive on session ``s``: every worker
    is up before the goals go (each hears them all)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if sum(r.ok is not None for r in s.liveliness().get(wire.ALIVE_CONTROLLER_SUB, timeout=1.0)) >= n:
            return
        time.sleep(0.1)


def send_goals(s: Any, ids: Sequence[str], pos: np.ndarray) -> None:
    """Give each robot ``ids[i]`` (at ``pos[i]`` [m], world frame) a goal ``GOAL_AHEAD_M`` ahead in y."""
    for i, rid in enumerate(ids):
        s.put(wire.goal_key(rid), wire.Goal(float(pos[i, 0]), float(pos[i, 1] + GOAL_AHEAD_M), radius=0.2,
                                            max_speed=MAX_SPEED).encode())


def apply_reply(payload: bytes, row: int, index: dict[str, int], vel: np.ndarray, heard: np.ndarray,
                horizon: np.ndarray | None = None, at: float | None = None) -> float:
    """Apply one command reply to the emulated robots: a `clients.protocol.Command` for robot ``row``, or for
    ``row`` -1 a `clients.protocol.BatchedCommands` (its robots' rows by ``index``); sets their velocity
    ``vel`` (N, 2) [m/s, world frame] and marks them ``heard``. Returns the reply's tick stamp ``t`` [s].

    ``horizon`` (N, 3), with the reply's arrival ``at`` (wall clock, as the poses' stamps [s]): per robot
    ``[arrival, hold, decel]`` of its command's validity horizon (`clients.command_filter.command_hold`:
    held until ``arrival + hold``, then braked at ``decel``), ``hold`` NaN for a command without one (held
    unchanged, the old rule); `held_velocity` applies it."""
    if row < 0:
        m = wire.BatchedCommands.decode(payload)
        rows = [index[r] for r in m.ids]
        vel[rows] = m.cmds[:, 0:2]
        heard[rows] = True
        if horizon is not None:
            horizon[rows, 0] = at
            if m.hold_s is None:
                horizon[rows, 1] = np.nan
            else:
                hold, decel = command_hold(at, m.pose_t, m.hold_s, m.brake)
                horizon[rows, 1] = np.where(np.isnan(m.hold_s), np.nan, hold)
                horizon[rows, 2] = decel
        return float(m.t)
    c = wire.Command.decode(payload)
    vel[row] = (c.vx, c.vy)
    heard[row] = True
    if horizon is not None:  # one command: Python floats (command_hold's 0-d numpy: ~20 us a command)
        has = c.hold_s is not None and c.brake is not None and c.pose_t is not None
        hold, decel = command_hold_one(at, c.pose_t, c.hold_s, c.brake) if has else (math.nan, math.nan)
        horizon[row] = (at, hold, decel)
    return float(c.t)


def held_velocity(vel: np.ndarray, horizon: np.ndarray, now: float) -> np.ndarray:
    """The velocities (N, 2) [m/s] the robots drive at ``now`` (wall clock [s]): each command ``vel`` held to
    its validity horizon, then braked along it (`clients.command_filter.stale_scale`; ``horizon`` as
    `apply_reply` fills it); a command without a horizon is held unchanged (no timeout in this lean fleet)."""
    has = np.isfinite(horizon[:, 1])
    if not has.any():
        return vel
    scale = stale_scale(np.hypot(vel[:, 0], vel[:, 1]), now - horizon[:, 0], timeout_s=math.inf,
                        hold_s=np.where(has, horizon[:, 1], 0.0), decel=np.where(has, horizon[:, 2], 1.0))
    return vel * np.where(has, scale, 1.0)[:, None]


def answer_stats(raw: Sequence[tuple[float, int, bytes]], sent_t: Sequence[Any], n: int,
                 index: dict[str, int], workers: Sequence[str] | None) -> dict[str, Any]:
    """The first answer of every pose a fleet of ``n`` robots sent, and the gaps in the commands' numbers.

    ``raw``: every command heard, ``(arrival wall [s], robot row, payload)``, row -1 for a
    `clients.protocol.BatchedCommands` (its rows by ``index``, robot id -> row); ``sent_t``: per
    publication, every robot's pose stamp (an (n,) array), one stamp for all, or ``(rows, stamps)`` (two
    arrays) for a publication of some robots only (`bench.fleet_emulator.PhaseSchedule`). Sequence numbers are
    checked per robot, and per worker for batches (each worker numbers its batches to a fleet; a batch's
    worker is the owner of its first row among ``workers``). Returns ``sent``, ``answered``, ``lat``
    (answer latencies [s]), ``got`` and ``expected`` (commands heard, and the count without gaps), and
    each latency split at the answering tick's scheduled start (the command's ``t``, wall clock):
    ``lat_to_tick`` (pose stamp -> that start: the fleet's lead, or a tick missed) and ``lat_from_tick``
    (that start -> the command's arrival: the worker's tick to the put, the router, the fleet's receive).
    """
    from clients import ownership

    answers: dict[tuple[int, float], tuple[float, float]] = {}  # (row, pose t) -> (arrival, command t)
    seqs: dict[Any, list[int]] = {}
    for at, j, b in raw:
        if j < 0:
            c = wire.BatchedCommands.decode(b)
            w = ownership.owner(c.ids[0], workers) if workers and c.ids else ""
            seqs.setdefault(("batch", w), []).append(c.seq)
            for rid, pt in zip(c.ids, c.pose_t.tolist(), strict=True):
                answers.setdefault((index[rid], pt), (at, c.t))
        else:
            c = wire.Command.decode(b)
            seqs.setdefault(j, []).append(c.seq)
            if c.pose_t is not None:
                answers.setdefault((j, c.pose_t), (at, c.t))
    lat = []
    to_tick, from_tick = [], []
    sent = answered = 0
    for stamp in sent_t:
        if isinstance(stamp, tuple):  # some robots only (each its own phase): (rows, their stamps)
            pairs_ = zip(stamp[0].tolist(), stamp[1].tolist(), strict=True)
        else:
            ts = stamp.tolist() if isinstance(stamp, np.ndarray) else [stamp] * n
            pairs_ = enumerate(ts)
        for j, t in pairs_:
            sent += 1
            got = answers.get((j, t))
            if got is not None:
                answered += 1
                lat.append(got[0] - t)
                to_tick.append(got[1] - t)
                from_tick.append(got[0] - got[1])
    return {"sent": sent, "answered": answered, "lat": lat, "lat_to_tick": to_tick,
            "lat_from_tick": from_tick, "got": sum(len(v) for v in seqs.values()),
            "expected": sum(max(v) - min(v) + 1 for v in seqs.values() if v)}


def _controller_proc(endpoint: str, rate: float, width: int, height: int, out: Any, stop: Any,
                     node_id: str = "bench", listen: bool = True) -> None:
    from planning.grid import OccupancyGrid
    from service.node import ControllerNode, NodeOptions

    grid = OccupancyGrid(np.zeros((height, width), bool), resolution=1.0)
    settings = SimpleNamespace(zenoh_listen=[endpoint] if listen else [],
                               zenoh_connect=[] if listen else [endpoint], zenoh_config=None,
                               default_map="bench")
    options = NodeOptions(rate_hz=rate, node_id=node_id, max_speed=MAX_SPEED, max_robots=20_000,
                          goal_budget=2000)
    node = ControllerNode(settings, None, options=options, grids={"bench": grid})
    node.start()
    cpu = CpuSampler()
    try:
        out.put(("ready", node_id))
        stop.wait(600)
    finally:
        node.close()
        s = node.stats
        out.put(("controller", {"tick_log": list(s.tick_log), "dropped": s.dropped_total(),
                                "errors": s.tick_errors, "commands": s.commands, "node_id": node_id,
                                "cpu": cpu.stop(), "handovers": dict(s.handovers)}))


# --------------------------------------------------------------------------- fleet process


def _fleet_proc(endpoint: str, n: int, rate: float, keys: str, locked: bool, warmup: float,
                duration: float, out: Any, workers: Any = None) -> None:
    import zenoh

    from clients.command_filter import ALIVE_WATCH, CommandFilter
    from clients.owner_batches import OwnerBatchPublisher
    from clients.protocol._codec import ENCODER
    from clients.zenoh_config import make_config

    encode, pose, clock = ENCODER.encode, wire.Pose, time.time
    batched = keys != "per-robot"
    binary = keys.startswith("batched-bin")
    # per-owner batches (clients.owner_batches, the workers learnt from their liveliness tokens) unless
    # "-shared": one batch for every worker on lodestar/poses/fleet, as before per-owner batches
    per_owner = batched and not keys.endswith("-shared")
    ids = [f"b{i:04d}" for i in range(n)]
    index = {rid: i for i, rid in enumerate(ids)}
    pos, _, _ = _layout(n)
    vel = np.zeros((n, 2))
    horizon = np.full((n, 3), np.nan)  # per robot [arrival, hold, decel] of its command (apply_reply)
    period = 1.0 / rate
    lock = threading.Lock()
    inbox: list[list[tuple[float, str, bytes]]] = [[]]

    def on_cmd(sample: zenoh.Sample) -> None:  # store and return
        item = (time.time(), str(sample.key_expr), sample.payload.to_bytes())
        with lock:
            inbox[0].append(item)

    sent_t: list[np.ndarray] = []  # per publication, every robot's pose t (window only)
    raw: list[tuple[float, str, bytes]] = []  # every command heard from the window's start (decoded after)
    heard = np.zeros(n, bool)
    window = [math.inf, math.inf]  # monotonic s, comparable with the controller's tick log (same host)
    with zenoh.open(make_config("client", connect=[endpoint])) as s:
        sub = s.declare_subscriber(wire.cmds_key("fleet") if batched else wire.CMD_SUB, on_cmd)
        wait_for_workers(s, len(workers or [1]))
        cpu = CpuSampler()
        send_goals(s, ids, pos)
        pubs = [] if batched else [s.declare_publisher(wire.pose_key(rid)) for rid in ids]
        bpub = s.declare_publisher(wire.poses_key("fleet")) if batched and not per_owner else None
        members = CommandFilter(ids)  # only its membership is used: the live workers, as robots see them
        alive = s.liveliness().declare_subscriber(ALIVE_WATCH, members.on_alive, history=True)
        opub = OwnerBatchPublisher(s, "fleet", ids) if per_owner else None
        tick_phase: float | None = None
        pub_dur = 0.0
        t_next = time.time()
        stop_at = math.inf
        give_up = time.monotonic() + 90 + SERVE_S_PER_ROBOT * n  # 5000 robots: planning them takes a while
        while time.monotonic() < stop_at:
            mono = time.monotonic()
            # ---- commands: keep them all for the analysis, apply the newest per robot
            with lock:
                got, inbox[0] = inbox[0], []
            if mono >= window[0]:
                raw.extend(got)
            newest: dict[str, tuple[float, bytes]] = {}
            for at, key, b in got:
                newest[key] = (at, b)
            # batched: every worker's batch (each answers its own robots on the one key), in arrival order
            for key, (at, b) in [(k, (a, b)) for a, k, b in got] if batched else newest.items():
                t_cmd = apply_reply(b, -1 if batched else index[wire.robot_from_key(key, wire.CMD_PREFIX)],
                                    index, vel, heard, horizon, at)
                if locked:
                    tick_phase = t_cmd % period
            # ---- measurement window: starts `warmup` s after every robot was served
            if window[0] == math.inf and (heard.all() or mono > give_up):
                window[0] = mono + warmup
                window[1] = window[0] + duration
            if mono >= window[1] and stop_at == math.inf:
                stop_at = mono + 0.5  # collect trailing commands, publish no more
            # ---- next publication: phase-locked to the ticks, or on its own schedule
            t_next = next_publication(time.time(), t_next, period, tick_phase if locked else None, pub_dur)
            time.sleep(max(0.0, t_next - time.time()))
            if stop_at != math.inf:
                continue
            drive = held_velocity(vel, horizon, time.time())  # the commands, braked past their horizon
            pos += drive * period
            t0 = time.time()
            if opub is not None:
                opub.publish(t0, np.column_stack([pos, np.zeros(n), drive]), members.workers,
                             now=time.monotonic(), reply="batched", binary=binary)
                ts = np.full(n, t0)
            elif batched:
                bpub.put(wire.BatchedPoses(t0, tuple(ids), np.column_stack([pos, np.zeros(n), drive]),
                                           "batched").encode(binary=binary))
                ts = np.full(n, t0)
            else:  # the cheapest per-robot path (bench.publish_paths): floats, the Struct encoder; each pose
                # stamped as it goes out (latency is not charged the robots published before it)
                stamps = []
                for p, (x, y, vx, vy) in zip(pubs, np.column_stack([pos, drive]).tolist(), strict=True):
                    stamps.append(t := clock())
                    p.put(encode(pose(t, x, y, 0.0, vx, vy)))
                ts = np.asarray(stamps)
            pub_dur = 0.8 * pub_dur + 0.2 * (time.time() - t0)
            if window[0] <= time.monotonic() < window[1]:
                sent_t.append(ts)
        sub.undeclare()
        alive.undeclare()
        if opub is not None:
            opub.close()

    # ---- analysis: first answer of every pose sent in the window; gaps in sequence numbers
    rows = [(at, -1 if batched else index[wire.robot_from_key(key, wire.CMD_PREFIX)], b)
            for at, key, b in raw]
    st = answer_stats(rows, sent_t, n, index, workers)
    sent, answered, lat = st["sent"], st["answered"], st["lat"]
    got_cmds, expected = st["got"], st["expected"]
    out.put(("fleet", {"sent": sent, "answered": answered, "lat": lat, "window": window,
                       "delivered": got_cmds / expected if expected else 0.0, "served": int(heard.sum()),
                       "cpu": cpu.stop()}))


def run_config(n: int, rate: float, keys: str, *, locked: bool = True, warmup: float = 1.0,
               duration: float = 4.0) -> dict[str, Any]:
    """Run one configuration in two fresh spawned processes; returns its table row."""
    from clients.zenoh_config import free_port

    ctx = mp.get_context("spawn")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    _, width, height = _layout(n)
    q = ctx.Queue()
    stop = ctx.Event()
    row: dict[str, Any] = {"robots": n, "keys": keys, "rate_hz": rate,
                           "phase": "locked" if locked else "free"}
    ctrl = ctx.Process(target=_controller_proc, args=(endpoint, rate, width, height, q, stop), daemon=True)
    ctrl.start()
    fleet = None
    got: dict[str, Any] = {}
    try:
        kind, _ = q.get(timeout=60)
        fleet = ctx.Process(target=_fleet_proc, daemon=True,
                            args=(endpoint, n, rate, keys, locked, warmup, duration, q))
        fleet.start()
        kind, got["fleet"] = q.get(timeout=150 + duration)
        stop.set()
        kind, got["controller"] = q.get(timeout=30)
    except queue.Empty:
        return {**row, "error": "timeout"}
    finally:
        stop.set()
        for proc in (fleet, ctrl):
            if proc is not None:
                proc.join(15)
                if proc.is_alive():
                    proc.kill()
                    proc.join(5)
    f, c = got["fleet"], got["controller"]
    w0, w1 = f["window"]
    ticks = np.asarray(c["tick_log"], dtype=float).reshape(-1, 5)
    sel = ticks[(ticks[:, 0] >= w0) & (ticks[:, 0] < w1)]
    scheduled = len(sel) + sel[:, 3].sum()
    missed = sel[:, 3].sum() + sel[:, 4].sum()
    dur = sel[:, 1] * 1000.0 if len(sel) else np.full(1, np.nan)
    lat = np.asarray(f["lat"]) * 1000.0
    p99 = float(np.percentile(lat, 99)) if len(lat) else None
    row.update({
        "served": f["served"] / n,
        "answered": f["answered"] / f["sent"] if f["sent"] else 0.0,
        "delivered": f["delivered"],
        "lat_p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
        "lat_p99_ms": p99,
        "tick_p50_ms": float(np.percentile(dur, 50)),
        "tick_p99_ms": float(np.percentile(dur, 99)),
        "missed": float(missed / scheduled) if scheduled else None,
        "p99_vs_goal": p99 / LP99_GOAL_MS if p99 is not None else None,
        "dropped": c["dropped"], "tick_errors": c["errors"],
    })
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="10,100,1000", help="fleet sizes (default 10,100,1000)")
    p.add_argument("--rates", default="20,50", help="controller rates [Hz] (default 20,50)")
    p.add_argument("--keys", default="per-robot,batched,batched-bin",
                   help="transports: per-robot, batched (JSON), batched-bin (binary both ways)")
    p.add_argument("--duration", type=float, default=4.0, help="measured seconds per run (default 4)")
    p.add_argument("--warmup", type=float, default=1.0, help="seconds after all are served (default 1)")
    p.add_argument("--free-running", action="store_true",
                   help="also run each 1000-robot configuration with a free-running (unlocked) fleet")
    add_json_argument(p)
    args = p.parse_args(argv)
    load_before = os.getloadavg()[0]
    sizes = [int(x) for x in args.robots.split(",") if x]
    rates = [float(x) for x in args.rates.split(",") if x]
    keys = [k for k in args.keys.split(",") if k]
    rows = []
    for rate in rates:
        for kind in keys:
            for n in sizes:
                variants = [True] + ([False] if args.free_running and n == max(sizes) else [])
                for locked in variants:
                    row = run_config(n, rate, kind, locked=locked, warmup=args.warmup, duration=args.duration)
                    rows.append(row)
                    print(f"  {n} robots, {kind}, {rate:g} Hz, {'locked' if locked else 'free'}: "
                          f"p99 {row.get('lat_p99_ms')} ms, missed {row.get('missed')}", file=sys.stderr)
    cols = ["robots", "keys", "rate_hz", "phase", "served", "answered", "delivered", "lat_p50_ms",
            "lat_p99_ms", "tick_p50_ms", "tick_p99_ms", "missed", "p99_vs_goal"]
    table = format_table(rows, cols, title="live Zenoh loop (controller and fleet in separate processes)")
    load = os.getloadavg()
    table += (f"\nload average (1 min) before the run {load_before:.1f}, after {load[0]:.1f}, "
              f"on {os.cpu_count()} CPUs")
    emit({"benchmark": "loop", "goal": {"lat_p99_ms": LP99_GOAL_MS, "missed": MISSED_GOAL}, "rows": rows,
          "loadavg_before": load_before, "loadavg_after": list(load),
          "command": "lodestar bench loop " + " ".join(argv or [])}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
