"""A worker's CPU per tick in process: one `service.node.ControllerNode`'s own ``_tick`` driven without Zenoh.

`lodestar bench controller --tick` (docs/sharding.md "A tick's fixed part, cut"). The robots stand on the
scale bench's lattice (`bench.zenoh_loop._layout`: 4 m apart, goals 30 m ahead in y, 0.5 m/s), each sends one
pose a control period on its own key (phase-locked at K = 1, each at its own seeded phase with K sub-ticks),
and
its pose follows its commands (the node's commands, caught at the publishers, move it: a closed loop, so the
controller sees robots driving, turning and meeting). ``--peers`` puts another worker's robots on a second
lattice between them (rows refreshed every 0.1 s, as the peers message comes). Measured with
``time.thread_time`` around each ``_tick`` (the tick thread's CPU; no other thread runs) and around its phases
(`PHASES`: the node's methods, timed by wrapping them on the instance).

Per robot count and K it reports the CPU per tick (sub-tick) and per control period, p50 and mean, and the
phases' shares; over two robot counts the line ``cpu = fixed + per_robot x robots`` per tick (its intercept is
what a tick pays whatever its share). ``digest`` is the sha256 of every command's bytes in order (a change
that must be bit-identical keeps it; the poses follow the commands, so one differing bit changes every later
byte), ``step_digest`` the sha256 of `Controller.step`'s outputs over ``STEP_DIGEST_STEPS`` steps on the
lattice with noisy poses and crowds (`step_digest`).
"""

from __future__ import annotations

import collections
import hashlib
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["PARTS", "PHASES", "PartTimers", "run_tick", "step_digest"]

PERIOD = 0.05
#: Node methods timed as the tick's phases (name -> attribute on the node)
PHASES = {"inbox": "_take_inbox", "poses_in": "_ingest_poses", "peers_near": "_near_peers.rows",
          "step": "step", "commands_out": "_send_commands", "ages": "_pose_ages", "horizons": "_horizons"}
#: A live worker's tick by part (`PartTimers`; ``lodestar bench scale --parts`` and `run_tick`'s ``parts``):
#: name -> what is timed: a node method (``_name``), a method of a node attribute (``attr.method``), a class
#: method (``module:Class.method``) or a module function the tick calls by its module (``module:function``).
#: Each part counts its own CPU (self time): a part called inside another (statuses inside commands out,
#: the peers rows and their encoding inside peers out, the batch encoding inside commands out) is taken out
#: of the outer one, so the parts and ``rest`` (the tick's CPU outside every part) add up to the tick.
PARTS = {
    "inbox": "_take_inbox",                      # the tick's drain of the rings (goals, poses, batches)
    "goals_in": "_ingest_goals", "poses_in": "_ingest_poses", "tracks_in": "_ingest_tracks",
    "peers_in": "_ingest_peers",                 # the other workers' messages decoded
    "plans": "_apply_plans", "sweep": "_sweep",
    "peers_near": "_near_peers.rows",            # candidates kept between looks, aged (node_peers.NearPeers)
    "peers_search": "service.node_tick:_near",   # the exact search of the candidates near own robots
    "peers_sync": "service.node_state:MapControl.sync_peers",  # obstacle rows into the controller
    "resting": "service.node_tick:_resting", "ages": "_pose_ages", "horizons": "_horizons",
    "step": "service.node_state:MapControl.step",  # Controller.step (the map's controller)
    "commands_out": "_send_commands",            # per-robot encode + put; the batches' rows and put
    "statuses": "_publish_status",
    "batch_encode": "clients.protocol:encode_batched_commands",
    "peers_out": "_publish_peers", "peers_rows": "service.node_tick:own_rows",
    "peers_encode": "service.node_tick:encode_peers",
    "traffic_in": "service.node_tick:apply_traffic", "traffic_out": "service.node_tick:submit_positions",
    "gauges": "_update_gauges",
}
STEP_DIGEST_STEPS = 200
#: ticks before the measured run that admit and plan every robot (50 admitted a tick)
SETUP_TICKS = 30


class _Catch:
    """A command publisher that keeps the payloads (bytes, in order)."""

    def __init__(self, log: list, rid: str) -> None:
        self.log, self.rid = log, rid

    def put(self, payload: bytes, **kw: Any) -> None:
        self.log.append((self.rid, payload))


class _Timer:
    """Thread CPU [s] of the calls of one wrapped callable, summed since the last `take`."""

    def __init__(self, fn: Any) -> None:
        self.fn, self.total = fn, 0.0

    def __call__(self, *a: Any, **kw: Any) -> Any:
        c0 = time.thread_time()
        try:
            return self.fn(*a, **kw)
        finally:
            self.total += time.thread_time() - c0

    def take(self) -> float:
        t, self.total = self.total, 0.0
        return t


class PartTimers:
    """Thread CPU [s] of a node's tick by part (`PARTS`), each part's own time (see `PARTS`).

    `install` wraps the parts on a node (instance attributes; class methods and module functions in their
    modules, for this process); ``thread``: count only calls made on the thread of that name (live: the
    tick thread, ``lodestar-node-tick``; the intake thread drains rings too); None: every call. ``totals``
    is read without a lock (a sampler reads floats; a sample may be one call behind). `uninstall` undoes.
    Cost: two ``time.thread_time`` calls and a name look-up per call, about 1 us, some 20 calls a tick.
    """

    def __init__(self, thread: str | None = None) -> None:
        self.thread = thread
        self.totals: dict[str, float] = dict.fromkeys(PARTS, 0.0)
        self._stack: list[list[float]] = []  # per active part: [CPU of the parts called inside it]
        self._undo: list[tuple[Any, str, Any]] = []

    def _wrap(self, name: str, fn: Any) -> Any:
        import functools
        import threading

        totals, stack, want, clock = self.totals, self._stack, self.thread, time.thread_time
        current = threading.current_thread

        @functools.wraps(fn)
        def timed(*a: Any, **kw: Any) -> Any:
            if want is not None and current().name != want:
                return fn(*a, **kw)
            inner = [0.0]
            stack.append(inner)
            c0 = clock()
            try:
                return fn(*a, **kw)
            finally:
                d = clock() - c0
                stack.pop()
                totals[name] += d - inner[0]
                if stack:
                    stack[-1][0] += d

        return timed

    def install(self, node: Any) -> PartTimers:
        import importlib

        for name, where in PARTS.items():
            if ":" in where:
                mod_name, attr = where.split(":")
                owner: Any = importlib.import_module(mod_name)
                if "." in attr:
                    cls, attr = attr.split(".")
                    owner = getattr(owner, cls)
            elif "." in where:
                owner_name, attr = where.split(".")
                owner = getattr(node, owner_name)
            else:
                owner, attr = node, where
            old = owner.__dict__.get(attr) if isinstance(owner, type) else getattr(owner, attr)
            if old is None:  # a class attribute inherited: wrap the bound look-up's function
                old = getattr(owner, attr)
            self._undo.append((owner, attr, owner.__dict__.get(attr, _MISSING)
                               if hasattr(owner, "__dict__") else _MISSING))
            setattr(owner, attr, self._wrap(name, old))
        return self

    def uninstall(self) -> None:
        for owner, attr, old in reversed(self._undo):
            if old is _MISSING:
                delattr(owner, attr)
            else:
                setattr(owner, attr, old)
        self._undo.clear()

    def take(self) -> dict[str, float]:
        """The totals since the last `take` [s], and zero them."""
        out = dict(self.totals)
        for k in self.totals:
            self.totals[k] = 0.0
        return out


_MISSING = object()


def _node(n: int, subticks: int, log: list, workers: int = 1,
          batched: bool = False) -> tuple[Any, np.ndarray, list[str]]:
    """A node (not started: no session) with ``n`` lattice robots planned and served at their start, its
    command publishers caught into ``log`` (those of the set-up ticks are not kept). With ``workers`` > 1
    it is worker ``w0`` of ``w0 ... w{workers-1}`` (all of them in its membership) and its robots those of
    the ``n`` it owns (`clients.ownership.owner`); ``batched``: their poses come in one binary batch per
    tick (fleet ``fleet0``, per-owner key) and the commands go back in one batch."""
    from prometheus_client import CollectorRegistry

    from bench.zenoh_loop import GOAL_AHEAD_M, MAX_SPEED, _layout
    from clients import protocol as wire
    from planning.grid import OccupancyGrid
    from service.node import ControllerNode, NodeOptions
    from service.node_state import run_plan_job

    pos, width, height = _layout(n)
    ids = [f"r{k:05d}" for k in range(n)]
    if workers > 1:
        from clients.ownership import owner

        wids = [f"w{k}" for k in range(workers)]
        mine = [k for k, r in enumerate(ids) if owner(r, wids) == "w0"]
        pos, ids = pos[mine], [ids[k] for k in mine]
    grid = OccupancyGrid(np.zeros((height, width), bool), resolution=1.0)
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[], zenoh_config=None, default_map="bench")
    options = NodeOptions(rate_hz=1 / PERIOD, node_id="w0", subticks=subticks, coordination=False,
                          max_speed=MAX_SPEED, max_robots=20_000, goal_budget=20_000)
    node = ControllerNode(settings, None, options=options, grids={"bench": grid},
                          registry=CollectorRegistry())
    node._resolve_default_map()
    node.wait_log = collections.deque(maxlen=node.stats.tick_log.maxlen)  # as the tick loop keeps them
    node.send_log = collections.deque(maxlen=node.stats.tick_log.maxlen)
    t0 = -SETUP_TICKS * PERIOD
    node._drain_start = node._drain_lo = t0
    for k in range(1, workers):
        node._shard.join(f"w{k}")
    node._ingest_goals([(wire.goal_key(r), (wire.Goal(float(pos[k, 0]), float(pos[k, 1] + GOAL_AHEAD_M),
                                                      radius=0.2, max_speed=MAX_SPEED, goal_id="g").encode(),
                                            t0)) for k, r in enumerate(ids)], t0)
    for i in range(SETUP_TICKS):  # robots are admitted a few per tick (service.admission), then planned
        t = t0 + i * PERIOD
        if batched:
            rows = np.column_stack([pos, np.zeros((len(ids), 3))]).astype(np.float64)
            node._inbox["poses"][wire.owner_poses_key("fleet0", "w0")] = (
                wire.BatchedPoses(t, tuple(ids), rows, reply="batched").encode(binary=True), t)
        else:
            for k, r in enumerate(ids):
                node._inbox["pose"][wire.pose_key(r)] = (wire.Pose(t, float(pos[k, 0]), float(pos[k, 1]),
                                                                   0.0, 0.0, 0.0).encode(), t)
        for r in node._robots.values():
            r.publisher = _Catch([], r.id)
        node._tick(t, PERIOD, t)
        while len(node._plans_out):
            node._plans_done.put(run_plan_job(node._plans_out.get(timeout=0.0)))
    return node, pos.astype(np.float64), ids


def _wrap_stages() -> tuple[dict[str, _Timer], Any]:
    """The controller step's stages (`planning.control.pipeline.STAGES`) and the pure step itself timed (the
    step's part outside them: the `Tick`'s set-up and the `StepResult`); returns the timers and an undo."""
    from planning.control import controller as controller_mod
    from planning.control import pipeline

    old_stages, old_step = pipeline.STAGES, controller_mod.step
    timers = {f"stage_{name}": _Timer(fn) for name, fn in old_stages}
    pipeline.STAGES = tuple((name, timers[f"stage_{name}"]) for name, _ in old_stages)
    timers["pure_step"] = controller_mod.step = _Timer(old_step)

    def undo() -> None:
        pipeline.STAGES, controller_mod.step = old_stages, old_step

    return timers, undo


def _wrap(node: Any) -> dict[str, _Timer]:
    timers = {}
    for name, attr in PHASES.items():
        if attr == "step":
            mc = next(iter(node._maps.values()))
            timers[name] = mc.step = _Timer(mc.step)
        elif "." in attr:
            owner_name, meth = attr.split(".")
            owner = getattr(node, owner_name)
            t = timers[name] = _Timer(getattr(owner, meth))
            setattr(owner, meth, t)
        else:
            t = timers[name] = _Timer(getattr(node, attr))
            setattr(node, attr, t)
    return timers


def run_tick(n: int, subticks: int = 1, periods: int = 60, peers: int = 0, seed: int = 1,
             warmup: int = 10, stages: bool = True, *, workers: int = 1, keys: str = "per-robot",
             parts: bool = False) -> dict[str, Any]:
    """``periods`` control periods of one worker with ``n`` robots at K = ``subticks`` (see the module).

    Returns the CPU per tick [ms] (p50, mean) and per period, the phases' mean CPU per tick [ms] and the
    commands' ``digest``. The first ``warmup`` periods are driven but not measured (compiles, caches). With
    ``stages`` the controller step is split too: its pipeline stages (``stage_*``), the pure step's own part
    (``pure_step``: the `Tick` and the `StepResult`) and ``gather_scatter`` (`Controller.step` around it).

    A worker of a fleet (``workers`` > 1): ``n`` is the fleet, on one lattice; the worker is ``w0`` and steps
    the robots it owns, each other worker's robots come as that worker's binary peers message through the
    inbox every 0.1 s (decoded by the tick, as live: worker k's at the ticks of parity k, so with 3 workers
    one arrives every tick), and the worker's own message goes out every 0.1 s (encoded, not sent).
    ``keys``: ``per-robot`` (a pose per robot on its own key, a command per robot) or ``batched-bin`` (the
    own robots' poses in one binary batch per period on the per-owner key, the commands in one binary batch:
    its bytes make the digest). ``parts``: the tick by part (`PARTS`, each part's own CPU per tick [ms] as
    ``part_*_ms``, and ``part_rest_ms``); with ``parts`` the phases and stages are not timed (one set of
    wrappers at a time).
    """
    from clients import protocol as wire
    from service.node_state import run_plan_job
    from service.sharding import encode_peers

    batched = keys == "batched-bin"
    if keys not in ("per-robot", "batched-bin"):
        raise ValueError(f"keys: per-robot or batched-bin, got {keys!r}")
    rng = np.random.default_rng(seed)
    log: list[tuple[str, bytes]] = []
    node, pos, ids = _node(n, subticks, log, workers, batched)
    fleet = n
    n = len(ids)
    index = {r: k for k, r in enumerate(ids)}
    for r in node._robots.values():
        r.publisher = _Catch(log, r.id)
    if batched:  # the batch's put (no session): caught, in order
        def publish(cache: Any, key: str, payload: bytes, attachment: bytes | None = None) -> None:
            if key.startswith(wire.CMDS_PREFIX):
                log.append((key, payload))
        node._publish = publish
    keys_ = [wire.pose_key(r) for r in ids]
    xy = pos.copy()
    vel = np.zeros_like(xy)
    yaw = np.zeros(n)
    other_msgs: list[tuple[str, list[str], np.ndarray]] = []
    if workers > 1:  # the other workers' robots: their share of the same lattice, driving as the own ones
        from bench.zenoh_loop import _layout
        from clients.ownership import owner

        fpos, _, _ = _layout(fleet)
        wids = [f"w{k}" for k in range(workers)]
        for w in wids[1:]:
            sel = [k for k in range(fleet) if owner(f"r{k:05d}", wids) == w]
            rows = np.column_stack([fpos[sel].astype(np.float64), np.zeros((len(sel), 2)),
                                    np.full((len(sel), 1), 0.2)])
            other_msgs.append((w, [f"r{k:05d}" for k in sel], rows))
    phase = np.zeros(n) if subticks == 1 else rng.uniform(0.0, PERIOD, n)
    noise = rng.normal(0.0, 0.005, (periods + warmup + 1, n, 2))
    sent = np.zeros(n, np.int64)  # poses sent per robot
    peer_rows = None
    if peers:
        from bench.zenoh_loop import _layout

        ppos, _, _ = _layout(peers)
        peer_rows = np.column_stack([ppos + 2.0, np.zeros((peers, 1)), np.full((peers, 1), 0.3),
                                     np.full((peers, 1), 0.2)])
        peer_ids = [f"p{k:05d}" for k in range(peers)]
    h = PERIOD / subticks
    part_timers = PartTimers() if parts else None
    timers: dict[str, _Timer] = {}
    cpu_ticks: list[float] = []
    phase_sum: dict[str, float] = {}
    undo = None
    for j in range(1, (periods + warmup) * subticks + 1):
        now = j * h
        if j == warmup * subticks + 1 and part_timers is not None:
            part_timers.install(node)
            timers = {"_parts": _Timer(lambda: None)}  # measured ticks from here
        elif j == warmup * subticks + 1:
            timers = _wrap(node)
            if stages:
                more, undo = _wrap_stages()
                timers.update(more)
        due = np.flatnonzero(phase + sent * PERIOD <= now - 1e-12)
        if len(due):
            p = sent[due] % (periods + warmup + 1)
            xy[due] += vel[due] * PERIOD + noise[p, due]
            if batched:  # one batch of every robot due (phase-locked at K = 1: all of them)
                t = float(phase[due[0]] + sent[due[0]] * PERIOD)
                rows = np.column_stack([xy[due], yaw[due], vel[due]])
                node._inbox["poses"][wire.owner_poses_key("fleet0", "w0")] = (
                    wire.BatchedPoses(t, tuple(ids[k] for k in due.tolist()), rows,
                                      reply="batched").encode(binary=True), t)
            else:
                for k in due.tolist():
                    t = float(phase[k] + sent[k] * PERIOD)
                    node._inbox["pose"][keys_[k]] = (wire.Pose(t, float(xy[k, 0]), float(xy[k, 1]),
                                                               float(yaw[k]), float(vel[k, 0]),
                                                               float(vel[k, 1])).encode(), t)
            sent[due] += 1
        if peer_rows is not None and j % max(1, 2 * subticks) == 1:
            peer_rows[:, 1] += 0.3 * PERIOD * 2
            node._peers["w1"] = (peer_ids, peer_rows.copy(), now)
        for q, (w, pids, prow) in enumerate(other_msgs, start=1):  # every 0.1 s, worker q at parity q
            if (j // subticks) % 2 == q % 2 and j % subticks == 0:
                prow[:, 2:4] = v_mean = vel.mean(axis=0) if n else 0.0  # driving as this worker's robots do
                prow[:, 0:2] += v_mean * 2 * PERIOD
                node._inbox["peers"][f"lodestar/peers/{w}"] = (encode_peers(now, pids, prow), now)
        for r in node._robots.values():  # robots served since (promoted a few per tick): caught too
            if r.publisher is None:
                r.publisher = _Catch(log, r.id)
        if j % (5 * subticks) == 0:  # now and then two robots get a new goal: a plan pending, then driving
            regoal = rng.choice(n, size=min(2, n), replace=False)
            goals = []
            for k in regoal.tolist():
                g = wire.Goal(float(xy[k, 0] + 1.0), float(xy[k, 1] + 5.0), radius=0.2, max_speed=0.5,
                              goal_id=f"g{j}")
                goals.append((wire.goal_key(ids[k]), (g.encode(), now)))
            node._ingest_goals(goals, now)
        mark = len(log)
        if part_timers is not None:
            part_timers.take()  # the harness's own calls (new goals) are no part of a tick
        c0 = time.thread_time()
        node._tick(now, PERIOD, now)
        c1 = time.thread_time()
        while len(node._plans_out):  # planned at once (the node's planner threads, outside the tick)
            node._plans_done.put(run_plan_job(node._plans_out.get(timeout=0.0)))
        if timers:
            cpu_ticks.append((c1 - c0) * 1e3)
            for name, t in timers.items():
                phase_sum[name] = phase_sum.get(name, 0.0) + t.take() * 1e3
            if part_timers is not None:
                for name, v in part_timers.take().items():
                    phase_sum[f"part_{name}"] = phase_sum.get(f"part_{name}", 0.0) + v * 1e3
        for rid, payload in log[mark:]:  # the robot moves at its command until its next pose
            if batched:
                bc = wire.BatchedCommands.decode(payload)
                kk = [index[r] for r in bc.ids]
                vel[kk] = np.asarray(bc.cmds, np.float64)[:, :2]
                continue
            c = wire.Command.decode(payload)
            vel[index[rid]] = (c.vx, c.vy)
    if undo is not None:
        undo()
    if part_timers is not None:
        part_timers.uninstall()
        phase_sum.pop("_parts", None)
        phase_sum["part_rest"] = float(np.sum(cpu_ticks)) - sum(v for k, v in phase_sum.items()
                                                                 if k.startswith("part_"))
        stages = False
    ticks = len(cpu_ticks)
    if stages:  # Controller.step around the pure step: gather, batch, scatter, the StepOutput
        phase_sum["gather_scatter"] = phase_sum["step"] - phase_sum["pure_step"]
        phase_sum["pure_step"] -= sum(v for k, v in phase_sum.items() if k.startswith("stage_"))
    digest = hashlib.sha256(b"".join(p for _, p in log)).hexdigest()
    node.close()
    return {"robots": n, "fleet": fleet, "workers": workers, "keys": keys, "subticks": subticks,
            "peers": peers, "ticks": ticks, "commands": len(log),
            "cpu_tick_p50_ms": float(np.median(cpu_ticks)), "cpu_tick_mean_ms": float(np.mean(cpu_ticks)),
            "cpu_period_ms": float(np.sum(cpu_ticks)) / periods,
            **{f"{name}_ms": v / ticks for name, v in phase_sum.items()},
            "digest": digest}


def fixed_and_per_robot(rows: list[dict[str, Any]], key: str = "cpu_tick_p50_ms") -> list[dict[str, Any]]:
    """Per K, the line ``key = fixed + per_robot x robots`` through the rows' robot counts (least squares:
    fixed [ms], per robot [us]; a robot counts with its share of the peers, so with ``peers`` equal to the
    robots "per robot" is one own robot and one other worker's), and the same for each phase (and each
    part of `PARTS`, ``part_*``, from runs with ``parts``)."""
    out = []
    for k in sorted({r["subticks"] for r in rows}):
        sel = [r for r in rows if r["subticks"] == k]
        if len({r["robots"] for r in sel}) < 2:
            continue
        x = np.array([r["robots"] for r in sel], float)
        fits: dict[str, Any] = {"subticks": k}
        parts = [c for c in sel[0] if c.startswith("part_")]  # run_tick(parts=True): each part's line
        for col in (key, *[f"{name}_ms" for name in PHASES], "gather_scatter_ms", *parts):
            if not all(col in r for r in sel):
                continue
            b, a = np.polyfit(x, np.array([r[col] for r in sel]), 1)
            fits[f"{col.removesuffix('_ms')}_fixed_ms"] = float(a)
            fits[f"{col.removesuffix('_ms')}_per_robot_us"] = float(b) * 1e3
        out.append(fits)
    return out


def step_digest(n: int = 500, steps: int = STEP_DIGEST_STEPS, seed: int = 3) -> dict[str, Any]:
    """The sha256 of ``steps`` `Controller.step` outputs (commands, diff-drive commands, states, anchors,
    force terms, threat and safety flags, replans) for ``n`` lattice robots, elliptic mode, safety layer on:
    noisy poses, every 7th step the robots crowded into half the spacing, tracks every other step, rows
    alternately arrays and lists, a tenth of the robots diff-drive; and the step's CPU [ms] p50."""
    from bench.zenoh_loop import GOAL_AHEAD_M, _layout
    from planning.controller import Controller, ControllerParams, Tracks
    from planning.grid import OccupancyGrid

    rng = np.random.default_rng(seed)
    pos, width, height = _layout(n)
    occ = np.zeros((height, width), bool)
    occ[height // 2, 2: width // 3] = True  # one wall: the static field matters
    grid = OccupancyGrid(occ, resolution=1.0)
    c = Controller(ControllerParams(mode="elliptic"), grid)
    ids = [f"r{k}" for k in range(n)]
    for k, r in enumerate(ids):
        c.set_robot(r, radius=0.2, max_speed=0.5, kinematics="diff-drive" if k % 10 == 0 else "holonomic")
        c.set_path(r, np.array([pos[k], pos[k] + [0.0, GOAL_AHEAD_M / 2], pos[k] + [3.0, GOAL_AHEAD_M]]))
    h = hashlib.sha256()
    xy = pos.astype(float).copy()
    vel = np.zeros_like(xy)
    cpu = []
    for s in range(steps):
        p = xy + rng.normal(0.0, 0.02, xy.shape)
        if s % 7 == 3:
            p = pos[0] + (p - pos[0]) * 0.5
        yaw = np.arctan2(vel[:, 1], vel[:, 0] + 1e-9)
        rows = np.column_stack([p, yaw, vel])
        poses = {r: (rows[k] if s % 2 else rows[k].tolist()) for k, r in enumerate(ids)}
        if s % 2:
            m = 20
            tr = Tracks(rng.uniform(0, width, (m, 2)), rng.uniform(-1, 1, (m, 2)), np.full(m, 0.3),
                        [f"t{i}" for i in range(m)])
        else:
            tr = Tracks.empty()
        age = {r: 0.01 * (k % 5) for k, r in enumerate(ids)} if s % 3 else None
        c0 = time.thread_time()
        out = c.step(0.05 * s, poses, tr, 0.05, age)
        cpu.append((time.thread_time() - c0) * 1e3)
        for a in (out.cmd_xy, out.cmd_vw, out.anchor_index, out.anchor, out.f_att, out.f_rep, out.f_escape,
                  out.f_static, out.threat, out.safety_changed):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((out.ids, out.state, out.replan)).encode())
        vel = np.asarray(out.cmd_xy, float)
        xy = xy + vel * 0.05
    return {"robots": n, "steps": steps, "step_digest": h.hexdigest(),
            "step_cpu_p50_ms": float(np.median(cpu))}
