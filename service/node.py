"""The Zenoh controller node: poses and tracks in, velocity commands out, at a fixed rate.

`ControllerNode` hosts the local controller of ``planning.controller`` (the one
control law, shared with the simulator) in real time over the keys of
``clients.protocol`` (docs/architecture.md section 5). It runs inside `lodestar serve` (the
service's lifespan starts and closes it) or alone as `lodestar controller`.

Threads
-------
- Each subscriber hands its samples to a Zenoh ring buffer (``_RING``: a few
  thousand per kind; beyond, Zenoh drops the oldest), so Zenoh's threads never
  run Python. One intake thread drains the rings between ticks, at a few instants
  before each (``service.node_intake``; the tick drains them once more at its start;
  it pauses while a tick runs, so the tick never waits for the interpreter behind a flood) and
  keeps the latest sample per key (with the node's monotonic receive time)
  under a lock; the first sample of a key since the last tick is decoded there
  (bounded: 64 KiB per robot message), later ones are only stored, so a flood
  costs one parse per key and tick.
- One planner thread turns goals into pruned global paths (A* + pruning of
  ``planning.guidance``) so a long plan never delays a tick.
- One tick thread runs a drift-free schedule: tick k starts at ``t0 + k / rate_hz`` (with
  ``subticks`` K > 1 at ``t0 + k / (K rate_hz)``, each sub-tick stepping the robots with a new pose);
  a tick that starts more than one period late skips the ticks it missed (they
  are counted as missed deadlines, never run in a burst), as is a tick that
  ends after its period. Each tick takes the newest samples, runs one
  vectorised ``Controller.step`` per map for all fresh
  robots, publishes one command per robot (one declared publisher per robot, or
  one batched message per fleet that asked for it) and the states.

Decisions (documented here and in the README)
---------------------------------------------
- Clocks: message ``t`` fields are the sender's clock and are never compared with
  the node's. A pose's age is measured on the node's own monotonic clock from
  the moment it was received: older than ``pose_timeout_s`` (default 0.5 s)
  means state ``stale`` and zero commands. Tracks likewise expire
  ``track_ttl_s`` (default 1.0 s) after their message was received; a source's
  newest message replaces its whole track list.
- Robot parameters (radius, max speed, kinematics) come from optional fields of
  the robot's `Goal`; missing ones take the node's defaults (``robot_radius``
  0.2 m, ``max_speed`` 0.5 m/s, ``kinematics`` holonomic; settings or
  `NodeOptions`).
- Robots the node has no goal for are ignored: no command, no status, no token
  (their poses are discarded in the callback, unparsed).
- Admission (``service.admission``, docs/node-admission.md): a tick takes at most
  ``goal_budget`` goals (default 200; one per robot key, the newest wins; goals
  of known robots first); a robot is *served* (command publisher and token
  declared) from its first pose, at most ``max_robots`` (default 1000) at once:
  one more gets a ``failed`` status with code ``ROBOT_LIMIT``, is counted and
  logged, and is admitted when it re-sends its goal once there is room. A robot
  without a pose ``no_pose_timeout_s`` (default 10 s) after its goal, or without
  a pose for ``forget_after_s`` (default 60 s) in any state (failed and reached
  included), is forgotten. Plans: one pending per robot, served robots first.
- Health (``service.watchdog``): when no tick has started or ended for
  ``watchdog_s`` (default 1 s, at least 3 periods) the node withdraws its
  liveliness token and `health()` says why; the token comes back with the ticks.
- Restart: goals are not persisted. Robots re-publish their unfinished goal when
  a controller's liveliness token (``lodestar/alive/controller/{node_id}``)
  appears; a goal equal to the current one is a no-op, so that is always safe.
- Robots whose poses came batched with ``"reply": "batched"`` get one
  ``lodestar/cmds/{fleet}`` message per tick (binary if the poses were).
- The node sets the interpreter's GIL switch interval to 1 ms (default 5 ms),
  so the tick thread is not kept waiting by callback threads.
- Malformed payloads are dropped, counted per kind and reason
  (``lodestar_controller_dropped_messages_total``) and logged at most once a
  second per kind; an exception inside a tick is counted and the loop goes on.

Modules
-------
``service.node`` holds `ControllerNode` (construction, lifetime, health, maps, the planner thread); its
parts live beside it, one idea each: ``service.node_options`` (`NodeOptions`, `NodeStats`),
``service.node_state`` (per-robot record, plan jobs, per-map controller), ``service.node_intake`` (Zenoh
callbacks, the intake thread, decoding, drops), ``service.node_ingest`` (goals, poses, tracks and plans
applied in a tick, forgetting), ``service.node_tick`` (the tick loop, control and publishing),
``service.node_metrics`` (Prometheus), ``service.admission`` and ``service.watchdog``.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import logging
import math
import os
import queue
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from clients import protocol as wire
from clients.zenoh_config import node_config
from planning.errors import LodestarError, MapNotFound
from service.admission import MAX_NEW_ROBOTS_PER_TICK, GoalIntake, PlanQueue
from service.map_share import MapCache, MapServer
from service.node_ingest import IngestMixin
from service.node_intake import RING, IntakeMixin, Item, PoseSubscriptions
from service.node_metrics import NodeMetrics, RateLimitedLog
from service.node_options import KINDS, NodeOptions, NodeStats
from service.node_peers import NearPeers
from service.node_state import MapControl, PlanDone, PlanJob, RobotEntry, grid_id, run_plan_job, warm_up
from service.node_tick import TickMixin
from service.sharding import PEERS_PREFIX, PEERS_SUB, Shard
from service.watchdog import TickWatchdog

__all__ = ["ControllerNode", "NodeOptions", "NodeStats"]

log = logging.getLogger(__name__)

#: How long the planner thread waits for an answer on lodestar/map/{id} [s].
MAP_FETCH_TIMEOUT_S = 5.0
_MAP_SUFFIXES = frozenset({".yaml", ".yml", ".map", ".png", ".pgm", ".npy", ".json"})

class ControllerNode(IntakeMixin, IngestMixin, TickMixin):
    """The controller node. ``start()`` opens the Zenoh session and the threads; ``close()`` stops them.

    Parameters
    ----------
    settings : service.settings.Settings or any object with its Zenoh fields
        ``zenoh_listen``, ``zenoh_connect``, ``zenoh_config``, ``rate_hz``,
        ``default_map`` (and optionally the `NodeOptions` names).
    store : object with ``get(map_id) -> OccupancyGrid`` or None
        The service's map store (raises `planning.errors.MapNotFound`).
    options : NodeOptions, optional
        Overrides the options read from ``settings``.
    grids : dict, optional
        Extra ``map_id -> OccupancyGrid`` known without the store (a map file
        given as default map lands here as well).
    registry : prometheus_client.CollectorRegistry, optional
        Where metrics go (default: ``service.metrics.REGISTRY``).

    Examples
    --------
    ::

        with ControllerNode(settings, store) as node:   # start() ... close()
            ...
    """

    def __init__(self, settings: Any, store: Any = None, *, options: NodeOptions | None = None,
                 grids: dict[str, Any] | None = None, registry: Any = None) -> None:
        self.settings = settings
        self.store = store
        self.options = options or NodeOptions.from_settings(settings)
        self.node_id = wire.check_id(self.options.node_id or uuid.uuid4().hex[:12], "node id")
        self.stats = NodeStats()
        from planning.controller import ControllerParams

        # raises InvalidRequest on a bad mode
        self._params = ControllerParams.from_dict(self.options.mode, safety=bool(self.options.safety))
        from service.coordination import NodeTraffic

        # fleet traffic coordination (planning.traffic) on its own thread, every mode but apf
        self.traffic = NodeTraffic(path_clearance=self._params.path_clearance,
                                   enabled=bool(self.options.coordination) and self._params.mode != "apf")
        self._metrics = NodeMetrics.get(registry)
        self._grids: dict[str, Any] = dict(grids or {})
        self.default_map: str | None = None
        self._default_map_arg = getattr(settings, "default_map", None)
        self._lock = threading.Lock()
        self._inbox: dict[str, dict[str, Item]] = {k: {} for k in KINDS}
        self._robots: dict[str, RobotEntry] = {}
        self._maps: dict[str, MapControl] = {}
        # source -> (M x 5 rows [x, y, vx, vy, radius], ids "source/id", receive time [monotonic s])
        self._tracks: dict[str, tuple[np.ndarray, list[str], float]] = {}
        self._fleets: dict[str, str] = {}  # fleet -> reply mode
        self._fleet_pubs: dict[str, Any] = {}
        self._fleet_seq: dict[str, int] = {}
        self._plans_out: PlanQueue[PlanJob] = PlanQueue()
        o = self.options
        self._goals: GoalIntake[Item] = GoalIntake(10 * o.goal_budget)
        self._waiting: collections.OrderedDict[str, float] = collections.OrderedDict()  # no pose yet: goal rx
        self._served = 0
        self._new_keys = dict.fromkeys(("poses", "tracks"), 0)  # keys new to the node this tick
        self._promotions = MAX_NEW_ROBOTS_PER_TICK  # robots a tick may still start serving
        self._in_tick = False  # the intake thread pauses while a tick runs
        self._next_tick_at = 0.0  # monotonic start of the next tick (the intake wakes a few times before it)
        self._drain_lock = threading.Lock()  # one pass over the rings at a time (intake thread or tick)
        self._ignored = 0  # poses of unknown robots since the last tick (discarded in the callback)
        self._drop_lock = threading.Lock()
        #: Called at the start of every tick (tests use it to stall the tick deterministically).
        self.tick_hook: Callable[[], None] | None = None
        self._watchdog: TickWatchdog | None = None
        self._token_lock = threading.Lock()
        self._plans_done: queue.Queue[PlanDone] = queue.Queue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._subs: list[Any] = []
        self._poses = PoseSubscriptions(max(RING["pose"], 2 * o.max_robots))  # wildcard alone, per robot else
        self._token: Any = None
        self.ros2: Any = None   # service.node_ros2.Ros2Adapter with options.ros2
        self._warn = RateLimitedLog()
        self._key_ids: dict[str, str] = {}
        self._gauges_at = -math.inf
        self._swept_at = -math.inf
        self._note = RateLimitedLog(level=logging.INFO)
        #: live workers of the group, ownership, other workers' goals (service.sharding)
        self._shard = Shard(self.node_id, o.workers_group, shelf_size=max(20_000, 10 * o.max_robots))
        self._shard_version = -1  # the membership version the robots were last dealt under
        self._alive_sub: Any = None
        self._foreign = 0  # poses of other workers' robots since the last tick (dropped unread)
        self._last_tick_start = math.nan
        self._fetched = MapCache()  # maps fetched over Zenoh, by id
        self._map_server: MapServer | None = None
        self._worker_attachment = self.node_id.encode()  # on every batched commands message
        #: other workers' robots: worker -> (ids, rows [x, y, vx, vy, radius], receive time [monotonic s])
        self._peers: dict[str, tuple[list[str], np.ndarray, float]] = {}
        self._near_peers = NearPeers()  # which of them may be near (service.node_peers)
        self._handback_since = 0.0  # after a resume: commands wait for the survivors' word (_hold_handback)
        self._handback_until = 0.0
        self._peers_key = f"{PEERS_PREFIX}/{self.node_id}"

    # ------------------------------------------------------------------ lifetime

    def zenoh_config(self) -> zenoh.Config:
        """Client of ``zenoh_connect``, router on ``zenoh_listen``, else the config file's (`node_config`)."""
        s = self.settings
        return node_config(list(getattr(s, "zenoh_connect", None) or []),
                           list(getattr(s, "zenoh_listen", None) or []), getattr(s, "zenoh_config", None))

    def session_config(self) -> zenoh.Config:
        """`zenoh_config` with the worker's lease (``transport/link/tx/lease`` = ``lease_s``, default 1 s):
        a hung worker is dropped by its router after it and its robots taken over (docs/sharding.md)."""
        conf = self.zenoh_config()
        conf.insert_json5("transport/link/tx/lease", str(int(round(1000 * self.options.lease_s))))
        return conf

    def start(self) -> ControllerNode:
        """Open the session, declare subscribers and the liveliness token, start the threads."""
        if self._session is not None:
            raise RuntimeError("node already started")
        warm_up()
        # A thread waiting for the GIL waits up to the switch interval (5 ms by default): a
        # quarter of a 50 Hz period. 1 ms keeps the tick punctual while callbacks run.
        if sys.getswitchinterval() > 0.001:
            sys.setswitchinterval(0.001)

        self._resolve_default_map()
        conf = self.session_config()
        try:
            self._session = zenoh.open(conf)
        except Exception as exc:
            raise OSError(f"cannot open the Zenoh session: {exc}") from exc
        try:
            s = self._session
            self._poses.open(s, self._make_callback("pose"))
            # batches: shared ones, and the per-owner ones of this worker (clients.owner_batches)
            for kind, pattern in (("poses", wire.POSES_SUB),
                                  ("poses", wire.owner_poses_sub(self.node_id, self._shard.group)),
                                  ("tracks", wire.TRACKS_SUB), ("goal", wire.GOAL_SUB), ("peers", PEERS_SUB)):
                sub = s.declare_subscriber(pattern, zenoh.handlers.RingChannel(RING[kind]))
                self._subs.append((sub, self._make_callback(kind)))
            self._stop.clear()
            self._plans_out.reopen()
            # the group's traffic messages (service.traffic_share) are subscribed before the token: a worker
            # that sees this one appear may send it its sync at once
            self.traffic.start(self)
            self._token = s.liveliness().declare_token(self._shard.token_key)
            self._alive_sub = s.liveliness().declare_subscriber(self._shard.watch_key, self._shard.on_alive,
                                                                history=True)
            # the membership before the first tick: a worker joining a running group must not take every
            # robot for the few milliseconds until the subscriber's history arrives
            for w in self._query_workers(timeout=2.0) or ():
                self._shard.join(w)
            if self.store is not None:  # this node's store answers lodestar/map/{id} (service.map_share)
                self._map_server = MapServer(s, self.store)
            if self.options.ros2:
                from service.node_ros2 import Ros2Adapter

                self.ros2 = Ros2Adapter(s, kinematics=self.options.kinematics).start()
            self._watchdog = TickWatchdog(self.stall_limit_s, self._on_stall, self._on_recover)
            self._metrics.healthy.set(1)
            # Everything made so far (modules, numba dispatchers, maps, the session) goes to the collector's
            # permanent generation, so its full passes during the loop scan only what the loop allocates: a
            # full pass over start-up's objects held the tick for up to ~100 ms (1000 robots, binary
            # batches at 20 Hz: p99 latency 35-120 ms with 1-2.5 % missed ticks, 22-23 ms and none with it).
            gc.freeze()
            for name, target in (("planner", self._planner_loop), ("tick", self._tick_loop),
                                 ("intake", self._intake_loop)):
                th = threading.Thread(target=target, name=f"lodestar-node-{name}", daemon=True)
                th.start()
                self._threads.append(th)
            self._watchdog.start()
        except BaseException:
            self.close()
            raise
        log.info("controller node %s started at %.1f Hz (default map %s)", self.node_id,
                 self.options.rate_hz, self.default_map or "-")
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Stop the threads (bounded join) and close the Zenoh session. Safe to call twice."""
        self._stop.set()
        self._plans_out.close()
        deadline = time.monotonic() + timeout
        if self._watchdog is not None:
            self._watchdog.stop(timeout)
        for th in self._threads:
            th.join(max(0.0, deadline - time.monotonic()))
        self._threads.clear()
        self.traffic.close(max(0.1, deadline - time.monotonic()))
        if self.ros2 is not None:
            self.ros2.close()
            self.ros2 = None
        with self._token_lock:
            session, self._session = self._session, None
            self._token = None
        if self._map_server is not None:
            self._map_server.close()
            self._map_server = None
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # closing must never raise into a shutdown path
                log.warning("closing the Zenoh session failed: %s", exc)
        self._subs.clear()
        self._poses.close()
        self._alive_sub = None
        self._robots.clear()
        self._waiting.clear()
        self._served = 0
        self._goals.clear()
        self._maps.clear()

    def __enter__(self) -> ControllerNode:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session | None:
        """The node's Zenoh session while it runs (recorders and adapters share it)."""
        return self._session

    @property
    def running(self) -> bool:
        return self._session is not None and any(th.is_alive() for th in self._threads)

    def robot_states(self) -> dict[str, str]:
        """Current state per robot the node holds (a snapshot, for tests and the demo)."""
        return {rid: r.state for rid, r in list(self._robots.items())}

    # ------------------------------------------------------------------ health

    @property
    def stall_limit_s(self) -> float:
        """No tick for this long [s] makes the node unhealthy: ``watchdog_s``, at least 3 periods."""
        return max(float(self.options.watchdog_s), 3.0 / float(self.options.rate_hz))

    def health(self) -> dict[str, Any]:
        """The node's health: ``healthy``, ``reason`` (None if healthy), tick age [s] and counts.

        Unhealthy when the node is not running or its tick has not run for
        `stall_limit_s` (its liveliness token is then withdrawn).
        """
        wd = self._watchdog
        age = wd.age() if wd is not None else math.inf
        reason = None
        if not self.running:
            reason = "controller node is not running"
        elif wd is not None and not wd.healthy:
            reason = f"{wd.reason} (last tick {age:.2f} s ago)"
        return {"healthy": reason is None, "reason": reason, "node_id": self.node_id,
                "tick_age_s": round(age, 4) if math.isfinite(age) else None,
                "stall_limit_s": self.stall_limit_s, "ticks": self.stats.ticks,
                "tick_errors": self.stats.tick_errors, "robots": self._served,
                "waiting_for_pose": len(self._waiting), "max_robots": self.options.max_robots,
                "plans_pending": len(self._plans_out), "goals_pending": len(self._goals),
                "stalls": wd.stalls if wd is not None else 0, "workers_group": self._shard.group,
                "workers": sorted(self._shard.workers()),
                "commanding": self._shard.active and not self._shard.suspended,
                "suspended": self._shard.suspended, "other_workers_robots": len(self._shard.shelf),
                "pose_subscribers": len(self._poses), "traffic": self.traffic.status()}

    def _on_stall(self, age: float) -> None:
        self._metrics.healthy.set(0)
        self._set_token(False)

    def _on_recover(self, age: float) -> None:
        self._set_token(True)
        self._metrics.healthy.set(1)

    def _set_token(self, declared: bool) -> None:
        """Declare or withdraw the worker's liveliness token; it commands only while the token is declared."""
        with self._token_lock:
            if declared:
                s = self._session
                if s is not None and self._token is None:
                    self._token = s.liveliness().declare_token(self._shard.token_key)
                self._shard.active = self._token is not None
            else:
                self._shard.active = False
                token, self._token = self._token, None
                if token is not None:
                    with contextlib.suppress(Exception):
                        token.undeclare()

    # ------------------------------------------------------------------ sharding

    @property
    def suspend_after_s(self) -> float:
        """A tick loop stalled this long [s] (the lease) may have been replaced: the worker suspends."""
        return max(float(self.options.lease_s), 3.0 / float(self.options.rate_hz))

    def _suspend(self, gap: float) -> None:
        """The tick loop stalled for ``gap`` s (a hang, SIGSTOP): pause commands, re-read the membership.

        Its router may have dropped the session meanwhile (no keep-alive for a lease: the whole process was
        frozen) and another worker taken its robots over. Until a thread (`_resume`) has re-read the live
        tokens the worker publishes no command. Only when other workers were alive: alone, nobody can
        have taken over.
        """
        sh = self._shard
        if sh.suspended or not sh.others():
            return
        sh.suspended = True
        self.stats.suspensions += 1
        self._metrics.suspensions.inc()
        log.warning("controller tick loop stalled for %.2f s (the %.1f s lease): commands paused until the "
                    "workers' membership is read again", gap, self.options.lease_s)
        th = threading.Thread(target=self._resume, name="lodestar-node-resume", daemon=True)
        th.start()

    def _resume(self) -> None:
        """Re-read the group's tokens through a liveliness query, then go on with that membership.

        Waits until another worker answers (so the answer comes through the router, the session being
        back), at most lease + 0.5 s. If the router's answer lacks this worker's own token (it dropped the
        session), the token is declared again, so the others hand its share back on the same event that
        makes this worker take it.
        """
        sh = self._shard
        give_up = time.monotonic() + float(self.options.lease_s) + 0.5
        got: collections.Counter[str] | None = None
        while not self._stop.is_set():
            got = self._query_workers(timeout=0.5)
            if got is not None and (set(got) - {self.node_id} or time.monotonic() > give_up):
                break  # another worker answered (the session is back), or we are alone
            got = None
            if self._stop.wait(0.1):
                return
        if got is None:
            return
        if got[self.node_id] < 2:  # the local token answers once, the router's copy once more
            self._set_token(False)
            if self._watchdog is None or self._watchdog.healthy:
                self._set_token(True)
        others = set(got) - {self.node_id}
        if others:  # robots handed back to this worker wait until their interim owner has let go
            self._handback_since = time.monotonic()
            self._handback_until = self._handback_since + float(self.options.lease_s) + 0.5
        sh.reset(others)
        sh.suspended = False
        log.info("controller worker %s resumed with %d other live workers", self.node_id, len(others))

    def _query_workers(self, timeout: float) -> collections.Counter[str] | None:
        """Live worker ids of the group by a liveliness query, with how many answers named each (None if
        the session failed)."""
        from service.sharding import parse_alive_key

        s = self._session
        if s is None:
            return None
        out: collections.Counter[str] = collections.Counter()
        try:
            for reply in s.liveliness().get(self._shard.watch_key, timeout=timeout):
                ok = getattr(reply, "ok", None)
                if ok is None:
                    continue
                parsed = parse_alive_key(str(ok.key_expr))
                if parsed is not None and parsed[0] == self._shard.group:
                    out[parsed[1]] += 1
        except Exception as exc:
            self._warn("membership", f"liveliness query failed: {exc!r}")
            return None
        return out

    # ------------------------------------------------------------------ maps

    def _resolve_default_map(self) -> None:
        arg = self._default_map_arg
        if not arg:
            return
        arg = str(arg)
        if arg in self._grids:
            self.default_map = arg
        elif os.path.isfile(arg) or Path(arg).suffix.lower() in _MAP_SUFFIXES:
            from planning.maps import load_map

            grid = load_map(arg)  # a missing or bad file fails the start with InvalidMap
            map_id = grid_id(grid, Path(arg).stem)
            self._grids[map_id] = grid
            self.default_map = map_id
        else:
            self.default_map = arg
            if self.store is not None:
                try:
                    self.store.get(arg)
                except LodestarError:
                    log.warning("default map %r is not in the store (yet): goals without map_id fail "
                                "with MAP_NOT_FOUND until it is uploaded", arg)

    def grid(self, map_id: str) -> Any:
        """The grid of ``map_id``: preloaded, from the store, else over Zenoh (``service.map_share``).

        A map fetched over Zenoh stays cached by id, so the worker goes on while the service restarts.
        Raises `MapNotFound`. Runs on the planner thread (a fetch waits up to ``MAP_FETCH_TIMEOUT_S``).
        """
        g = self._grids.get(map_id)
        if g is not None:
            return g
        g = self._fetched.get(map_id)
        if g is not None:
            return g
        local: MapNotFound | None = None
        if self.store is not None:
            try:
                return self.store.get(map_id)
            except MapNotFound as exc:
                local = exc
        s = self._session
        if s is None:
            raise local or MapNotFound(f"map {map_id!r} not found (no store, no session)")
        return self._fetched.fetch(s, map_id, MAP_FETCH_TIMEOUT_S)

    # ------------------------------------------------------------------ planner thread

    def _planner_loop(self) -> None:
        while not self._stop.is_set():
            job = self._plans_out.get()
            if job is None:
                return
            try:
                done = run_plan_job(job)
            except Exception as exc:  # a planner bug must not kill the thread
                log.exception("planning failed for robot %s", job.robot)
                done = PlanDone(job.robot, job.generation, job.map_id, None, 0.0, "NO_VALID_PATH",
                                 f"planner error: {exc!r}")
            self._plans_done.put(done)

