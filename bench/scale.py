"""`lodestar bench scale`: 1, 2 and 3 sharded controller workers serving 1000 to 5000 robots.

For each worker count, fleet size and pose transport it starts, with spawn, on one host:

- a Zenoh router process on a free loopback port (the same for every worker count, so its routing cost is
  not charged to one of the workers);
- W controller worker processes (`service.node.ControllerNode` in client mode, ids ``w0..``), sharing the
  robots by rendezvous hashing of robot ids (``service.sharding``);
- the lean load-generating fleet of ``bench.zenoh_loop`` (phase-locked to the ticks, or each robot at its
  own random phase with ``--phase random``), one key per robot,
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

A second table says where the time went: per worker the tick thread's own CPU per tick (p50 / p99 [ms]),
how long the poses a tick stepped had waited in the worker (their age since receipt: ``wait_mean``, over
every pose, ``wait_max_p99``, the p99 over ticks of a tick's largest [ms]), how long after its start a tick
put its first per-robot command and how long the puts took (``to_cmds``, ``cmds``, p50 / p99 [ms], wall
clock: a pose's latency is the fleet's lead before the tick, or its wait, plus these),
the share of missed ticks that CPU explains (a tick that used 0.8 of the period or more), each thread's CPU
[s/s] (tick, intake, traffic coordination, Zenoh's threads, other), the collector's longest pause and full
collections, and the machine's busy CPU [cores] with the part of it that is not the benchmark's.

    lodestar bench scale [--robots 1000,5000] [--workers 1,2,3] [--keys per-robot,batched-bin]
                         [--phase locked,random] [--subticks 1,2,4] [--nice N] [--json out.json]

``--phase random`` gives each emulated robot its own publication phase (`bench.fleet_emulator.PhaseSchedule`,
as a real fleet: a pose waits up to a tick period), ``--subticks K`` runs the workers with K sub-period ticks
(`service.node_tick`); the tables have a row per phase and K (the phases alternate within each K).
"""

from __future__ import annotations

import argparse
import gc
import math
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table
from bench.fleet_emulator import auto_processes, robot_ids, run_emulators
from bench.zenoh_loop import LP99_GOAL_MS, MAX_SPEED, MISSED_GOAL, SAMPLER_THREAD, CpuSampler, _layout, cpu_in

__all__ = ["main", "run_scale"]


def _renice(nice: int | None) -> None:
    """This process at scheduler nice value ``nice`` (None: unchanged; below 0 needs CAP_SYS_NICE)."""
    if nice is not None:
        os.setpriority(os.PRIO_PROCESS, 0, int(nice))


def _router_proc(endpoint: str, out: Any, stop: Any, nice: int | None = None) -> None:
    import zenoh

    from clients.zenoh_config import make_config

    _renice(nice)
    with zenoh.open(make_config("router", listen=[endpoint], extra={"transport/link/tx/lease": 1000})):
        cpu = CpuSampler()
        out.put(("ready", "router"))
        stop.wait(600)
        out.put(("router", {"cpu": cpu.stop()}))


class ThreadCpu(CpuSampler):
    """CPU [s] of each of this process's threads, sampled against the monotonic clock every ``every`` s.

    Python threads are named by their ``threading`` name (``lodestar-node-tick``, ``-intake``, ``-planner``,
    ``lodestar-traffic``, ...); the others (Zenoh's runtime threads) are summed as ``zenoh``. Linux only
    (``/proc/self/task``); elsewhere no samples. The bench's samplers are ``SAMPLER_THREAD``, this one's own
    thread (`sample` runs on it) by ``time.thread_time``: `run_scale` takes them out of the worker's CPU.
    """

    def __init__(self, every: float = 0.25) -> None:
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        super().__init__(every)

    def sample(self) -> dict[str, float]:
        names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
        row: dict[str, float] = {}
        try:
            tids = os.listdir("/proc/self/task")
        except OSError:
            return row
        me = threading.get_native_id()  # this sampler's own CPU to the nanosecond, not in 10 ms clock ticks:
        row[SAMPLER_THREAD] = time.thread_time()  # what bench.scale takes out of the worker's CPU
        for tid in tids:
            if int(tid) == me:
                continue
            try:  # os.read of the bytes: ~3x cheaper than a text-mode open() (the sampler runs in the worker)
                fd = os.open(f"/proc/self/task/{tid}/stat", os.O_RDONLY)
                try:
                    f = os.read(fd, 4096).rsplit(b")", 1)[1].split()
                finally:
                    os.close(fd)
            except OSError:  # ended meanwhile
                continue
            name = names.get(int(tid), "zenoh")
            row[name] = row.get(name, 0.0) + (int(f[11]) + int(f[12])) / self._hz
        return row


def thread_cpu_in(samples: list[tuple[float, dict[str, float]]], t0: float, t1: float) -> dict[str, float]:
    """CPU [s/s] of each thread between monotonic ``t0`` and ``t1`` (the `ThreadCpu` samples nearest)."""
    if len(samples) < 2:
        return {}
    a = min(samples, key=lambda r: abs(r[0] - t0))
    b = min(samples, key=lambda r: abs(r[0] - t1))
    span = b[0] - a[0]
    if span <= 0:
        return {}
    return {k: round((v - a[1].get(k, 0.0)) / span, 4) for k, v in b[1].items()}


def _box_busy() -> float:
    """CPU seconds the whole machine spent busy (every core, every process) since boot (``/proc/stat``)."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return float("nan")
    idle = f[3] + (f[4] if len(f) > 4 else 0)  # idle + iowait
    return (sum(f[:8]) - idle) / (os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100)


class BoxCpu(CpuSampler):
    """The machine's busy CPU [s] (all processes) sampled like `CpuSampler` (this process's)."""

    def sample(self) -> float:
        return _box_busy()


class PartsCpu(CpuSampler):
    """The tick thread's CPU [s] by part of the tick (`bench.tick_cost.PartTimers` totals), sampled like
    `ThreadCpu`."""

    def __init__(self, timers: Any, every: float = 0.25) -> None:
        self._timers = timers
        super().__init__(every)

    def sample(self) -> dict[str, float]:
        return dict(self._timers.totals)


def _worker_proc(endpoint: str, rate: float, width: int, height: int, out: Any, stop: Any,
                 node_id: str, nice: int | None = None, subticks: int = 1, parts: bool = False) -> None:
    """One controller worker (client of the router), as `bench.zenoh_loop`'s, reporting besides its tick log
    the tick thread's CPU per tick, every thread's CPU and the collector's pauses (monotonic s); with
    ``parts`` the tick thread's CPU by part of the tick (`bench.tick_cost.PARTS`)."""
    from planning.grid import OccupancyGrid
    from service.node import ControllerNode, NodeOptions

    _renice(nice)
    grid = OccupancyGrid(np.zeros((height, width), bool), resolution=1.0)
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[endpoint], zenoh_config=None,
                               default_map="bench")
    options = NodeOptions(rate_hz=rate, node_id=node_id, max_speed=MAX_SPEED, max_robots=20_000,
                          goal_budget=2000, subticks=subticks)
    pauses: list[tuple[float, float, int]] = []  # (start, duration [s], generation)
    started = [0.0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses.append((time.monotonic(), time.perf_counter() - started[0], int(info["generation"])))

    gc.callbacks.append(on_gc)
    node = ControllerNode(settings, None, options=options, grids={"bench": grid})
    timers = None
    if parts:
        from bench.tick_cost import PartTimers

        timers = PartTimers("lodestar-node-tick").install(node)
    node.start()
    cpu = CpuSampler()
    threads = ThreadCpu()
    part_cpu = PartsCpu(timers) if timers is not None else None
    try:
        out.put(("ready", node_id))
        stop.wait(600)
    finally:
        node.close()
        gc.callbacks.remove(on_gc)
        s = node.stats
        out.put(("controller", {"tick_log": list(s.tick_log),
                                "tick_cpu": list(getattr(node, "tick_cpu_log", ())),
                                "send": list(getattr(node, "send_log", ())),
                                "wait": list(getattr(node, "wait_log", ())),
                                "dropped": s.dropped_total(), "errors": s.tick_errors, "commands": s.commands,
                                "node_id": node_id, "cpu": cpu.stop(), "threads": threads.stop(),
                                "parts": part_cpu.stop() if part_cpu is not None else [],
                                "gc": pauses, "leads": node.traffic.leads()}))


def _spread(name: str, parts: list[np.ndarray]) -> dict[str, float | None]:
    """``{name}_p50_ms`` and ``{name}_p99_ms`` of the durations [s] in ``parts`` (None without any)."""
    x = np.concatenate(parts) if parts else np.zeros(0)
    if not len(x):
        return {f"{name}_p50_ms": None, f"{name}_p99_ms": None}
    return {f"{name}_p50_ms": float(np.percentile(x, 50) * 1000.0),
            f"{name}_p99_ms": float(np.percentile(x, 99) * 1000.0)}


def _waits(parts: list[np.ndarray]) -> dict[str, float | None]:
    """The poses' wait in the workers (their age since receipt when stepped; rows (tick start, mean, max [s],
    poses) per tick): ``wait_mean_ms``, over every pose, and ``wait_max_p99_ms``, the p99 over ticks of a
    tick's largest."""
    x = np.concatenate(parts) if parts else np.zeros((0, 4))
    if not len(x) or x[:, 3].sum() <= 0:
        return {"wait_mean_ms": None, "wait_max_p99_ms": None}
    return {"wait_mean_ms": float(1000.0 * (x[:, 1] * x[:, 3]).sum() / x[:, 3].sum()),
            "wait_max_p99_ms": float(1000.0 * np.percentile(x[:, 2], 99))}


def run_scale(n: int, workers: int, keys: str, *, rate: float = 20.0, warmup: float = 1.0,
              duration: float = 4.0, nice: int | None = None, emulators: int | None = None,
              phase: str = "locked", subticks: int = 1, parts: bool = False) -> dict[str, Any]:
    """One configuration in fresh spawned processes; returns its table row.

    ``phase``: the fleet's publication phases (`bench.fleet_emulator.PHASES`: ``locked`` to the ticks, or
    ``random``, each robot its own); ``subticks``: the workers' sub-period ticks (`NodeOptions.subticks`).

    ``nice``: the router, workers and fleet run at this scheduler nice value (an experiment: below the other
    processes' 0, they get the cores first, which shows how much of a miss rate the machine's other load is).
    ``parts``: each worker's tick thread CPU [s/s] by part of the tick (``parts_cpu_per_s``, one dict per
    worker: `bench.tick_cost.PARTS`, each part's own time, and ``rest``: the tick thread's CPU outside them,
    the tick loop's own included).
    """
    from clients.zenoh_config import free_port

    ctx = mp.get_context("spawn")
    ep = f"tcp/127.0.0.1:{free_port()}"
    _, width, height = _layout(n)
    q = ctx.Queue()
    stop = ctx.Event()
    ids = [f"w{k}" for k in range(workers)]
    row: dict[str, Any] = {"workers": workers, "robots": n, "keys": keys, "phase": phase,
                           "subticks": subticks, "rate_hz": rate, "nice": nice}
    procs = [ctx.Process(target=_router_proc, args=(ep, q, stop, nice), daemon=True)]
    procs[0].start()
    got: dict[str, Any] = {"controller": []}
    try:
        q.get(timeout=60)
        for wid in ids:
            p = ctx.Process(target=_worker_proc,
                            args=(ep, rate, width, height, q, stop, wid, nice, subticks, parts), daemon=True)
            p.start()
            procs.append(p)
        for _ in ids:
            q.get(timeout=90)
        box = BoxCpu()
        k = emulators or auto_processes(n, rate, keys)
        row["emulators"] = k
        got["fleet"] = run_emulators(ctx, ep, n, rate, keys, processes=k, workers=ids, warmup=warmup,
                                     duration=duration, procs=procs, nice=nice, phase=phase)
        got["box"] = box.stop()
        stop.set()
        for _ in range(workers + 1):
            kind, val = q.get(timeout=60)
            if kind == "controller":
                got["controller"].append(val)
            else:
                got[kind] = val
    except (queue.Empty, TimeoutError) as exc:
        return {**row, "error": f"timeout: {exc}" if str(exc) else "timeout"}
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
    cpu_workers = cpu_gross = 0.0  # the workers' CPU [s] in the window without and with the bench's samplers
    per_worker = []
    durs = []
    tick_cpu = []
    to_cmds, cmds_dur = [], []  # per tick: its start -> its first per-robot command put, first -> last put
    waits = []  # per tick: the stepped poses' mean and largest age since receipt [s], and how many
    bound = 0.0  # missed ticks whose tick thread's own CPU filled the period: the code's, not the machine's
    threads = []
    part_cpu: list[dict[str, float]] = []
    gc_max = []
    gc_total = []
    gc_full = []
    got["controller"].sort(key=lambda c: c["node_id"])
    period = 1.0 / (rate * subticks)  # the workers' tick period (a sub-period with sub-ticks)
    for c in got["controller"]:
        ticks = np.asarray(c["tick_log"], dtype=float).reshape(-1, 5)
        cpu_t = np.asarray(c.get("tick_cpu", ()), dtype=float).reshape(-1, 2)
        inside = (ticks[:, 0] >= w0) & (ticks[:, 0] < w1)
        sel = ticks[inside]
        durs.append(sel[:, 1])
        scheduled += len(sel) + sel[:, 3].sum()
        missed += sel[:, 3].sum() + sel[:, 4].sum()
        if len(cpu_t) == len(ticks) and len(ticks):
            tick_cpu.append(cpu_t[inside, 1])
            # an overrun tick, or the tick before a skip, that used at least 0.8 of the period on its own
            prev = np.concatenate([[0.0], cpu_t[:-1, 1]])[inside]
            own = cpu_t[inside, 1]
            bound += float(((own >= 0.8 * period) * sel[:, 4]).sum()
                           + ((prev >= 0.8 * period) * sel[:, 3]).sum())
        send = np.asarray(c.get("send", ()), dtype=float).reshape(-1, 3)
        send = send[(send[:, 0] >= w0) & (send[:, 0] < w1)]
        wl = np.asarray(c.get("wait", ()), dtype=float).reshape(-1, 4)
        waits.append(wl[(wl[:, 0] >= w0) & (wl[:, 0] < w1)])
        to_cmds.append(send[:, 1] - send[:, 0])
        cmds_dur.append(send[:, 2] - send[:, 1])
        cw = cpu_in(c["cpu"], w0, w1)
        th = thread_cpu_in(c.get("threads", []), w0, w1)
        # the bench's own samplers in the worker's process (`ThreadCpu` reads every thread's /proc entry
        # four times a second: ~0.3 ms a sample at 30 threads, docs/sharding.md scale6) are not the worker's
        sampler = th.pop(SAMPLER_THREAD, 0.0) * span
        cpu_gross += cw
        cw -= sampler if math.isfinite(cw) else 0.0
        cpu_workers += cw
        per_worker.append(round(cw / span, 3))
        main = {"tick": th.pop("lodestar-node-tick", 0.0), "intake": th.pop("lodestar-node-intake", 0.0),
                "traffic": th.pop("lodestar-traffic", 0.0), "zenoh": th.pop("zenoh", 0.0),
                "bench": round(sampler / span, 4)}
        main["other"] = round(sum(th.values()), 4)
        threads.append(main)
        if c.get("parts"):
            pc = thread_cpu_in(c["parts"], w0, w1)
            pc["rest"] = round(main["tick"] - sum(pc.values()), 4)  # 10 ms clock ticks: about +-0.003
            part_cpu.append(pc)
        gp = [d for t, d, _ in c.get("gc", ()) if w0 <= t < w1]
        gc_max.append(round(1000.0 * max(gp, default=0.0), 2))
        gc_total.append(round(1000.0 * sum(gp) / span, 2))
        gc_full.append(sum(1 for t, _, g in c.get("gc", ()) if w0 <= t < w1 and g == 2))
    box_cpu = cpu_in(got.get("box", []), w0, w1) / span
    # robots each worker owns (rendezvous over the fleet's ids, as the workers deal them)
    from clients import ownership

    owned = [0] * workers
    for rid in robot_ids(n, row["emulators"] if keys == "per-robot" else None):
        owned[ids.index(ownership.owner(rid, ids))] += 1
    lat = np.asarray(f["lat"]) * 1000.0
    p99 = float(np.percentile(lat, 99)) if len(lat) else None
    # where a pose's latency goes: before the answering tick's scheduled start (the fleet's lead, or a tick
    # missed) and after it (the worker's tick to the put, the router, the fleet's receive); and, for the
    # poses at or over the p99, the two parts' means (which one the tail is)
    to_t = np.asarray(f.get("lat_to_tick", ()), dtype=float) * 1000.0
    from_t = np.asarray(f.get("lat_from_tick", ()), dtype=float) * 1000.0
    split: dict[str, float | None] = {}
    if len(to_t) == len(lat) and len(lat):
        tail = lat >= p99
        split = {"to_tick_p50_ms": float(np.percentile(to_t, 50)),
                 "to_tick_p99_ms": float(np.percentile(to_t, 99)),
                 "from_tick_p50_ms": float(np.percentile(from_t, 50)),
                 "from_tick_p99_ms": float(np.percentile(from_t, 99)),
                 "tail_to_tick_ms": float(to_t[tail].mean()), "tail_from_tick_ms": float(from_t[tail].mean())}
    answered = f["answered"] / f["sent"] if f["sent"] else 0.0
    row.update({
        "served": f["served"] / n,
        "answered": answered,
        "delivered": f["delivered"],
        "lat_p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
        "lat_p99_ms": p99,
        **split,
        "missed": float(missed / scheduled) if scheduled else None,
        "tick_p50_ms": float(np.percentile(np.concatenate(durs), 50) * 1000.0) if len(durs) else None,
        "tick_p99_ms": float(np.percentile(np.concatenate(durs), 99) * 1000.0) if len(durs) else None,
        "worker_cpu_per_s": per_worker,
        # robot-seconds actually served (poses answered) per worker CPU-second: a starved worker that skips
        # ticks serves less, and is not credited for the CPU it did not spend
        "robots_per_worker_cpu_s": answered * n * span / cpu_workers if cpu_workers > 0 else None,
        # the same with the bench's samplers counted as the worker's (the figure before scale6)
        "robots_per_worker_cpu_s_gross": answered * n * span / cpu_gross if cpu_gross > 0 else None,
        # the inverse, per worker: its CPU [ms] per robot-second of its own robots answered
        "owned": owned,
        "cpu_ms_per_robot_s": [round(1000.0 * c / (answered * k), 3) if answered * k > 0 else None
                               for c, k in zip(per_worker, owned, strict=True)],
        "fleet_cpu_per_s": f["cpu_per_s"],
        "emulator_processes": f["per_process"],
        "router_cpu_per_s": cpu_in(got.get("router", {}).get("cpu", []), w0, w1) / span,
        # where the workers' time went: the tick thread's own CPU per tick, the missed ticks that CPU
        # explains, each worker's threads [CPU s/s], the collector's pauses [ms], the machine's CPU beside
        "tick_cpu_p50_ms": float(np.percentile(np.concatenate(tick_cpu), 50) * 1000.0) if tick_cpu else None,
        "tick_cpu_p99_ms": float(np.percentile(np.concatenate(tick_cpu), 99) * 1000.0) if tick_cpu else None,
        "missed_cpu_bound": float(bound / missed) if missed and tick_cpu else (0.0 if tick_cpu else None),
        # a pose's latency: the fleet's lead before the tick, then these (wall clock, all workers' ticks)
        **_spread("to_cmds", to_cmds), **_spread("cmds", cmds_dur), **_waits(waits),
        "threads_cpu_per_s": threads,
        **({"parts_cpu_per_s": part_cpu} if part_cpu else {}),
        "gc_max_ms": gc_max,
        "gc_ms_per_s": gc_total,
        "gc_full": gc_full,
        "leader": [c.get("leads") for c in got["controller"]].index(True)
        if any(c.get("leads") for c in got["controller"]) else None,
        "box_cpu_per_s": box_cpu,
    })
    row["others_cpu_per_s"] = box_cpu - cpu_workers / span - row["fleet_cpu_per_s"] - row["router_cpu_per_s"]
    return row


def ratio_lines(rows: list[dict[str, Any]]) -> str:
    """One line per fleet size and transport: robots per worker CPU-second from 1 to 3 workers, and the ratios
    to one worker (the goal: within 10 %)."""
    out = []
    for n, keys, phase, sk in dict.fromkeys((r["robots"], r["keys"], r.get("phase", "locked"),
                                             r.get("subticks", 1)) for r in rows):
        same = sorted((r for r in rows if r["robots"] == n and r["keys"] == keys
                       and r.get("phase", "locked") == phase and r.get("subticks", 1) == sk),
                      key=lambda r: r["workers"])
        label = f"{keys}" + (f", {phase}, K={sk}" if (phase, sk) != ("locked", 1) else "")
        parts = []
        for r in same:
            v = r.get("robots_per_worker_cpu_s")
            ratio, gross = r.get("vs_one_worker"), r.get("vs_one_worker_gross")
            more = f"; {gross:.2f}x with the bench's samplers" if gross else ""
            tail = f" ({ratio:.2f}x{more})" if ratio and r["workers"] > 1 else ""
            parts.append(f"{r['workers']} workers {v:.0f}{tail}" if v else f"{r['workers']} workers -")
        out.append(f"robots per worker CPU-second, {n} robots, {label}: " + " -> ".join(parts))
    return "\n".join(out)


def emulator_lines(rows: list[dict[str, Any]]) -> str:
    """Per configuration, each fleet emulator process: robots, CPU [s/s], CPU per message [us] (poses sent
    and commands received), publications made over those due, the p99 of its publications' start lateness
    and duration [ms] (one out of CPU publishes late or less)."""
    out = ["fleet emulator processes (robots, CPU s/s, us/message, published/due, late p99 ms, "
           "publish p99 ms):"]
    for r in rows:
        parts = [f"{e['robots']} r, {e['cpu_per_s']:.2f}, {e.get('us_per_msg')}, {e['published']:.2f}, "
                 f"{e['late_p99_ms']}, {e['publish_p99_ms']}" for e in r.get("emulator_processes") or []]
        head = (f"  {r['workers']} workers, {r['robots']} robots, {r['keys']}, {r.get('phase', 'locked')}, "
                f"K={r.get('subticks', 1)}: ")
        out.append(head + (" | ".join(parts) or "-"))
    return "\n".join(out)


def parts_table(rows: list[dict[str, Any]]) -> str:
    """With ``--parts``: per configuration, the tick thread's CPU by part of the tick, summed over the
    workers [ms/s] (what the fleet pays for each part; a part paid once per worker grows with the count),
    the parts under 0.5 ms/s in every row left out."""
    sel = [r for r in rows if r.get("parts_cpu_per_s")]
    if not sel:
        return ""
    names = [k for k in sel[0]["parts_cpu_per_s"][0]
             if any(sum(p.get(k, 0.0) for p in r["parts_cpu_per_s"]) >= 0.0005 for r in sel)]
    out = []
    for r in sel:
        row = {"workers": r["workers"], "robots": r["robots"], "keys": r["keys"],
               "tick": round(1000.0 * sum(t["tick"] for t in r["threads_cpu_per_s"]), 1)}
        for k in names:
            row[k] = round(1000.0 * sum(p.get(k, 0.0) for p in r["parts_cpu_per_s"]), 1)
        out.append(row)
    return format_table(out, ["workers", "robots", "keys", "tick", *names],
                        title="the tick thread's CPU by part, all workers together [ms/s] (--parts)")


def _publish_paths(n: int, rate: float, argv: list[str] | None, json_out: Any) -> int:
    from bench.publish_paths import run_paths

    load_before = os.getloadavg()[0]
    rows = run_paths(n, rate)
    load = os.getloadavg()
    cols = ["path", "robots", "rate_hz", "puts_per_cpu_s", "cpu_per_s", "main_thread_share", "received"]
    table = format_table([r for r in rows if "puts_per_cpu_s" in r], cols,
                         title="per-robot publish paths (one publisher process, paced)")
    cols = ["path", "robots", "rate_hz", "received_per_cpu_s", "cpu_per_s", "received"]
    table += "\n\n" + format_table([r for r in rows if "received_per_cpu_s" in r], cols,
                                   title="per-robot command receive paths (one receiver process)")
    table += f"\nload average (1 min) before {load_before:.1f}, after {load[0]:.1f}, on {os.cpu_count()} CPUs"
    emit({"benchmark": "scale-publish-paths", "rows": rows, "loadavg_before": load_before,
          "loadavg_after": list(load), "command": "lodestar bench scale " + " ".join(argv or [])}, table,
         json_out)
    return 0


def cost_fits(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A worker's CPU as a line in its share: per transport and worker count, the least-squares fit of each
    worker's CPU [s/s] against the robots it owns over every run (``intercept_cpu_per_s``: what a worker
    pays whatever its share, its fixed cost; ``slope_ms_per_robot_s``: CPU [ms] per second per robot it
    owns), and the same line for each of its threads (``threads``: tick, intake, traffic, zenoh, other ->
    [intercept, slope]). Only where the shares span at least 50 robots (``lodestar bench scale --robots
    100,500,1000``)."""
    out = []
    for keys, w in dict.fromkeys((r["keys"], r["workers"]) for r in rows):
        pts = [(k, c) for r in rows if r["keys"] == keys and r["workers"] == w and not r.get("error")
               for k, c in zip(r.get("owned") or (), r.get("worker_cpu_per_s") or (), strict=False)]
        if len(pts) < 2 or max(k for k, _ in pts) - min(k for k, _ in pts) < 50:
            continue
        slope, icpt = np.polyfit([k for k, _ in pts], [c for _, c in pts], 1)
        fit = {"keys": keys, "workers": w, "points": len(pts), "robots": [min(k for k, _ in pts),
               max(k for k, _ in pts)], "intercept_cpu_per_s": round(float(icpt), 4),
               "slope_ms_per_robot_s": round(1000.0 * float(slope), 4)}
        # the tick thread's CPU per tick (p50) against the robots per worker: CPU used, not CPU-seconds in
        # the window, so a worker starved of a core (missed ticks) does not bend the line
        tk = [(r["robots"] / w, r["tick_cpu_p50_ms"]) for r in rows
              if r["keys"] == keys and r["workers"] == w and r.get("tick_cpu_p50_ms") is not None]
        if len(tk) >= 2 and len({k for k, _ in tk}) >= 2:
            b, a = np.polyfit([k for k, _ in tk], [c for _, c in tk], 1)
            fit.update({"tick_intercept_ms": round(float(a), 3),
                        "tick_slope_us_per_robot": round(1000.0 * float(b), 3)})
        # the same line per thread of the worker (tick, intake, traffic, zenoh, other): where the intercept is
        th = [(k, t) for r in rows if r["keys"] == keys and r["workers"] == w and not r.get("error")
              for k, t in zip(r.get("owned") or (), r.get("threads_cpu_per_s") or (), strict=False)]
        if len(th) >= 2 and len({k for k, _ in th}) >= 2:
            parts = {}
            for name in th[0][1]:
                b, a = np.polyfit([k for k, _ in th], [t.get(name, 0.0) for _, t in th], 1)
                parts[name] = [round(float(a), 4), round(1000.0 * float(b), 4)]
            fit["threads"] = parts  # thread -> [intercept CPU s/s, slope ms/s per robot]
        # and per part of the tick (`--parts`): which parts a worker pays whatever its share
        pp = [(k, t) for r in rows if r["keys"] == keys and r["workers"] == w and not r.get("error")
              for k, t in zip(r.get("owned") or (), r.get("parts_cpu_per_s") or (), strict=False)]
        if len(pp) >= 2 and len({k for k, _ in pp}) >= 2:
            fit["parts"] = {}
            for name in pp[0][1]:
                b, a = np.polyfit([k for k, _ in pp], [t.get(name, 0.0) for _, t in pp], 1)
                fit["parts"][name] = [round(float(a), 4), round(1000.0 * float(b), 4)]
        out.append(fit)
    return out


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
    p.add_argument("--phase", default="locked",
                   help="the fleet's publication phases, comma-separated: locked (every pose just before the "
                        "workers' tick) and/or random (each robot its own phase, as a real fleet) "
                        "(default locked)")
    p.add_argument("--subticks", default="1",
                   help="the workers' sub-period ticks per control period, comma-separated, 1-8 (default 1)")
    p.add_argument("--nice", type=int, default=None,
                   help="run the router, workers and fleet at this nice value (an experiment: -10 puts them "
                        "ahead of the machine's other processes; below 0 needs root)")
    p.add_argument("--emulators", type=int, default=None,
                   help="fleet emulator processes (bench.fleet_emulator; default: per-robot keys "
                        "ceil(2 x robots x rate / 40000) up to the CPU count, batched 1)")
    p.add_argument("--publish-paths", action="store_true",
                   help="instead: measure zenoh-python's per-robot publish paths (puts per CPU-second, "
                        "bench.publish_paths) for the first --robots size")
    p.add_argument("--parts", action="store_true",
                   help="time each worker's tick by part (bench.tick_cost.PARTS: poses in, peers out / in / "
                        "near, the controller step, commands out, statuses, ...; ~1 us a part a tick)")
    add_json_argument(p)
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.robots.split(",") if x]
        counts = [int(x) for x in args.workers.split(",") if x]
        subticks = [int(x) for x in args.subticks.split(",") if x]
    except ValueError as exc:
        print(f"lodestar bench scale: {exc}", file=sys.stderr)
        return 2
    phases = [x for x in args.phase.split(",") if x]
    from bench.fleet_emulator import PHASES
    from service.node_options import MAX_SUBTICKS

    if not phases or any(x not in PHASES for x in phases):
        print(f"lodestar bench scale: --phase takes {' and/or '.join(PHASES)}, got {args.phase!r}",
              file=sys.stderr)
        return 2
    if not subticks or any(not 1 <= k <= MAX_SUBTICKS for k in subticks):
        print(f"lodestar bench scale: --subticks takes integers 1-{MAX_SUBTICKS}, got {args.subticks!r}",
              file=sys.stderr)
        return 2
    if args.emulators is not None and args.emulators < 1:
        print("lodestar bench scale: --emulators takes a positive integer", file=sys.stderr)
        return 2
    if args.publish_paths:
        n = 2500 if args.robots == p.get_default("robots") else sizes[0]  # an emulator's share of 5000
        return _publish_paths(n, args.rate, argv, args.json)
    keys = [k for k in args.keys.split(",") if k]
    bad = [k for k in keys if k not in ("per-robot", "batched", "batched-bin", "batched-shared",
                                        "batched-bin-shared")]
    if bad or not sizes or not counts or min(sizes + counts) < 1:
        print("lodestar bench scale: --robots and --workers take positive integers, --keys per-robot, "
              "batched, batched-bin, batched-shared, batched-bin-shared", file=sys.stderr)
        return 2
    if args.nice is not None:
        try:
            _renice(os.getpriority(os.PRIO_PROCESS, 0))  # may this user set priorities at all
            if args.nice < 0 and os.geteuid() != 0:
                raise PermissionError("a negative --nice needs root (CAP_SYS_NICE)")
        except (OSError, AttributeError) as exc:
            print(f"lodestar bench scale: --nice {args.nice}: {exc}", file=sys.stderr)
            return 2
    load_before = os.getloadavg()[0]
    rows = []
    for kind in keys:
        for n in sizes:
            for w in counts:
                for sk in subticks:  # the phases alternate within each K, the K within each size
                    for phase in phases:
                        row = run_scale(n, w, kind, rate=args.rate, warmup=args.warmup,
                                        duration=args.duration, nice=args.nice, emulators=args.emulators,
                                        phase=phase, subticks=sk, parts=args.parts)
                        row["loadavg"] = round(os.getloadavg()[0], 1)
                        rows.append(row)
                        print(f"  {w} workers, {n} robots, {kind}, {phase}, K={sk}: p50/p99 "
                              f"{row.get('lat_p50_ms')}/{row.get('lat_p99_ms')} ms, missed "
                              f"{row.get('missed')}, robots/CPU-s {row.get('robots_per_worker_cpu_s')}",
                              file=sys.stderr)
    # coordination cost: robots per worker CPU-second relative to one worker, same size and transport
    for row in rows:
        base = next((r for r in rows if r["workers"] == 1 and r["robots"] == row["robots"]
                     and r["keys"] == row["keys"] and r["phase"] == row["phase"]
                     and r["subticks"] == row["subticks"] and r.get("robots_per_worker_cpu_s")), None)
        if base and row.get("robots_per_worker_cpu_s"):
            row["vs_one_worker"] = row["robots_per_worker_cpu_s"] / base["robots_per_worker_cpu_s"]
        if base and row.get("robots_per_worker_cpu_s_gross") and base.get("robots_per_worker_cpu_s_gross"):
            row["vs_one_worker_gross"] = (row["robots_per_worker_cpu_s_gross"]
                                          / base["robots_per_worker_cpu_s_gross"])
    cols = ["workers", "robots", "keys", "phase", "subticks", "served", "answered", "delivered", "lat_p50_ms",
            "lat_p99_ms",
            "missed", "tick_p50_ms", "tick_p99_ms", "worker_cpu_per_s", "cpu_ms_per_robot_s",
            "robots_per_worker_cpu_s", "vs_one_worker", "vs_one_worker_gross", "emulators", "fleet_cpu_per_s",
            "router_cpu_per_s"]
    title = "sharded controller workers (router, workers and fleet in separate processes)"
    table = format_table(rows, cols, title=title)
    table += "\n" + ratio_lines(rows)
    table += "\n\n" + emulator_lines(rows)
    for r in rows:  # each worker's threads, one column per thread kind
        for th in r.get("threads_cpu_per_s") or []:
            for name, v in th.items():
                r.setdefault(f"{name}_cpu_per_s", []).append(v)
    where = ["workers", "robots", "keys", "phase", "subticks", "loadavg", "missed", "missed_cpu_bound",
             "tick_cpu_p50_ms", "tick_cpu_p99_ms", "wait_mean_ms", "wait_max_p99_ms", "to_tick_p50_ms",
             "to_tick_p99_ms", "from_tick_p50_ms", "from_tick_p99_ms", "tail_to_tick_ms", "tail_from_tick_ms",
             "to_cmds_p50_ms", "to_cmds_p99_ms", "cmds_p50_ms", "cmds_p99_ms",
             "tick_cpu_per_s", "intake_cpu_per_s", "traffic_cpu_per_s", "zenoh_cpu_per_s", "other_cpu_per_s",
             "bench_cpu_per_s", "gc_max_ms", "gc_full", "leader", "box_cpu_per_s", "others_cpu_per_s"]
    table += "\n\n" + format_table(rows, where, title="where the time went (per worker: CPU s/s by thread; "
                                   "the machine's CPU [cores busy] and the part of it not ours)")
    if args.parts:
        table += "\n\n" + parts_table(rows)
    fits = cost_fits(rows)
    for f in fits:
        table += (f"\nworker CPU against its share, {f['keys']}, {f['workers']} workers: "
                  f"{f['intercept_cpu_per_s']:.3f} CPU s/s + {f['slope_ms_per_robot_s']:.3f} ms/s per robot "
                  f"({f['points']} workers' runs, {f['robots'][0]}-{f['robots'][1]} robots each)"
                  + (f"; tick thread {f['tick_intercept_ms']:.2f} ms + {f['tick_slope_us_per_robot']:.2f} "
                     "us per robot a tick (p50)" if "tick_intercept_ms" in f else "")
                  + ("; by thread [CPU s/s + ms/s per robot]: " + ", ".join(
                      f"{k} {a:.4f} + {b:.4f}" for k, (a, b) in f["threads"].items())
                     if "threads" in f else "")
                  + ("; by part [CPU s/s + ms/s per robot]: " + ", ".join(
                      f"{k} {a:.4f} + {b:.4f}" for k, (a, b) in f["parts"].items() if abs(a) + abs(b) > 1e-3)
                     if "parts" in f else ""))
    load = os.getloadavg()
    table += (f"\nload average (1 min) before the run {load_before:.1f}, after {load[0]:.1f}, "
              f"on {os.cpu_count()} CPUs")
    emit({"benchmark": "scale", "goal": {"lat_p99_ms": LP99_GOAL_MS, "missed": MISSED_GOAL, "ratio": 0.9},
          "rows": rows, "cost_fits": fits, "loadavg_before": load_before, "loadavg_after": list(load),
          "command": "lodestar bench scale " + " ".join(argv or [])}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
