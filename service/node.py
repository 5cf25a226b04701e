"""The Zenoh controller node: poses and tracks in, velocity commands out, at a fixed rate.

`ControllerNode` hosts the local controller of ``planning.controller`` (the one
control law, shared with the simulator) in real time over the keys of
``clients.protocol`` (DESIGN section 5). It runs inside `lodestar serve` (the
service's lifespan starts and closes it) or alone as `lodestar controller`.

Threads
-------
- Zenoh's callback threads keep the latest sample per key (with the node's
  monotonic receive time) under a lock and return; the first sample of a key
  since the last tick is decoded there (bounded: 64 KiB per robot message),
  later ones are only stored, so a flood costs one parse per key and tick.
- One planner thread turns goals into pruned global paths (A* + pruning of
  ``planning.guidance``) so a long plan never delays a tick.
- One tick thread runs a drift-free schedule: tick k starts at ``t0 + k / rate_hz``;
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
- Robots the node has no goal for are ignored: no command, no status, no token.
  A robot stale for ``forget_after_s`` (default 60 s) is forgotten.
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
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import os
import queue
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from clients import protocol as wire
from clients.zenoh_config import make_config
from planning.errors import LodestarError, MapNotFound

__all__ = ["ControllerNode", "NodeOptions", "NodeStats"]

log = logging.getLogger(__name__)

_KINDS = ("pose", "poses", "tracks", "goal")
#: An inbox entry: the payload, its size in bytes when over the limit, or (id, message) when the
#: callback decoded it; and the monotonic receive time [s].
_Item = tuple[bytes | int | tuple[str, Any], float]
_STATE_SET = frozenset(wire.STATES)
_MAP_SUFFIXES = frozenset({".yaml", ".yml", ".map", ".png", ".pgm", ".npy", ".json"})
#: kind -> (key prefix, decoder)
_DECODERS: dict[str, tuple[str, Callable[[bytes], Any]]] = {
    "pose": (wire.POSE_PREFIX, wire.Pose.decode_fields),
    "poses": (wire.POSES_PREFIX, wire.BatchedPoses.decode),
    "tracks": (wire.TRACKS_PREFIX, wire.Tracks.decode),
    "goal": (wire.GOAL_PREFIX, wire.Goal.decode),
}


@dataclass(frozen=True)
class NodeOptions:
    """Run-time options of a `ControllerNode` (all times in seconds).

    Attributes
    ----------
    rate_hz : float
        Tick rate [Hz].
    pose_timeout_s : float
        A pose older than this (node's receive clock) makes its robot ``stale``.
    track_ttl_s : float
        A track source not heard for this long is dropped.
    status_period_s : float
        Each robot's status is re-published at least this often (and on change).
    forget_after_s : float
        A robot stale for this long is forgotten (publisher and token undeclared).
    robot_radius : float
        Default robot radius [m] when a goal does not give one.
    max_speed : float
        Default speed limit [m/s].
    kinematics : str
        Default kinematics, "holonomic" or "diff-drive".
    mode : str or None
        Controller mode of ``planning.controller`` (None: its default).
    safety : bool
        The controller's safety layer (``ControllerParams.safety``, `planning.safety`). Default True.
    node_id : str or None
        Id in the liveliness key (None: a random 12-hex id).
    """

    rate_hz: float = 20.0
    pose_timeout_s: float = 0.5
    track_ttl_s: float = 1.0
    status_period_s: float = 1.0
    forget_after_s: float = 60.0
    robot_radius: float = 0.2
    max_speed: float = 0.5
    kinematics: str = "holonomic"
    mode: str | None = None
    node_id: str | None = None
    safety: bool = True

    @classmethod
    def from_settings(cls, settings: Any) -> NodeOptions:
        """Options from a `service.settings.Settings` (fields it lacks keep their defaults)."""
        kw = {}
        for name in cls.__dataclass_fields__:
            for attr in (name, "controller_" + name):
                v = getattr(settings, attr, None)
                if v is not None and not isinstance(v, bool):
                    kw[name] = v
                    break
        if isinstance(getattr(settings, "safety", None), bool):
            kw["safety"] = settings.safety
        return cls(**kw)


@dataclass
class NodeStats:
    """Plain counters of a node (the same figures go to Prometheus); read them in tests."""

    ticks: int = 0
    missed: int = 0
    overruns: int = 0
    tick_errors: int = 0
    received: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_KINDS, 0))
    dropped: dict[tuple[str, str], int] = field(default_factory=dict)
    commands: int = 0
    plans: dict[str, int] = field(default_factory=dict)
    last_tick_s: float = 0.0
    max_tick_s: float = 0.0
    #: Recent ticks as (start [monotonic s], duration [s], lateness [s], ticks skipped before it,
    #: finished after its period ended) - for benchmarks and tests.
    tick_log: collections.deque[tuple[float, float, float, int, bool]] = field(
        default_factory=lambda: collections.deque(maxlen=100_000))

    def dropped_total(self, kind: str | None = None) -> int:
        return sum(n for (k, _), n in self.dropped.items() if kind is None or k == kind)


# --------------------------------------------------------------------------- metrics


class _Metrics:
    """Prometheus metrics, created once per registry and shared by the nodes of a process."""

    _by_registry: dict[int, _Metrics] = {}
    _lock = threading.Lock()

    def __init__(self, registry: Any) -> None:
        from prometheus_client import Counter, Gauge, Histogram

        buckets = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 1.0)
        kw = {"registry": registry}
        self.tick = Histogram("lodestar_controller_tick_seconds", "Duration of one controller tick [s]",
                              buckets=buckets, **kw)
        self.lateness = Histogram("lodestar_controller_tick_lateness_seconds",
                                  "How late a tick started against its schedule t0 + k/rate [s]",
                                  buckets=buckets, **kw)
        self.missed = Counter("lodestar_controller_missed_deadlines_total",
                              "Ticks skipped or finished after their period ended", **kw)
        self.ticks = Counter("lodestar_controller_ticks_total", "Controller ticks run", **kw)
        self.errors = Counter("lodestar_controller_tick_errors_total", "Ticks that raised (the loop goes on)",
                              **kw)
        self.robots = Gauge("lodestar_controller_robots", "Robots served, by state", ["state"], **kw)
        self.received = Counter("lodestar_controller_messages_total", "Messages received, by kind", ["kind"],
                                **kw)
        self.dropped = Counter("lodestar_controller_dropped_messages_total",
                               "Messages dropped, by kind and reason", ["kind", "reason"], **kw)
        self.commands = Counter("lodestar_controller_commands_total", "Velocity commands published", **kw)
        self.plans = Counter("lodestar_controller_plans_total", "Global plans, by status", ["status"], **kw)

    @classmethod
    def get(cls, registry: Any = None) -> _Metrics:
        if registry is None:
            try:
                from service.metrics import REGISTRY as registry  # noqa: N811
            except ImportError:
                from prometheus_client import REGISTRY as registry  # noqa: N811
        with cls._lock:
            m = cls._by_registry.get(id(registry))
            if m is None:
                m = cls._by_registry[id(registry)] = cls(registry)
            return m


class _RateLimitedLog:
    """Log a warning per key at most once per ``period`` seconds, with the count since the last one."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}

    def __call__(self, key: str, msg: str) -> None:
        now = time.monotonic()
        self._count[key] = self._count.get(key, 0) + 1
        if now - self._last.get(key, -math.inf) >= self.period:
            n = self._count.pop(key)
            self._last[key] = now
            log.warning("%s (%d in the last %.0f s)", msg, n, self.period)


# --------------------------------------------------------------------------- robots


@dataclass
class _Robot:
    id: str
    goal: wire.Goal
    map_id: str
    radius: float
    max_speed: float
    kinematics: str
    generation: int = 0
    state: str = "planning"  # planning | navigating | reached | stuck | stale | failed
    code: str | None = None
    detail: str | None = None
    planned: bool = False
    pose: Any = None  # [x, y, yaw, vx, vy] (list or ndarray row)
    pose_t: float = math.nan
    pose_rx: float = -math.inf
    answered_t: float = math.nan
    fleet: str | None = None
    publisher: Any = None
    token: Any = None
    seq: int = 0
    status_state: str | None = None
    status_at: float = -math.inf
    stale_since: float | None = None


@dataclass
class _PlanJob:
    robot: str
    generation: int
    grid: Callable[[str], Any]  # map_id -> OccupancyGrid (the store's read runs on the planner thread)
    map_id: str
    start: tuple[float, float]
    goal: tuple[float, float]
    radius: float
    clearance: float = 0.0


@dataclass
class _PlanDone:
    robot: str
    generation: int
    map_id: str
    waypoints: list[tuple[float, float]] | None
    length: float
    code: str | None
    detail: str | None
    grid: Any = None


# --------------------------------------------------------------------------- controller adapter


class _MapControl:
    """One ``planning.controller.Controller`` per map and the robots on it."""

    def __init__(self, grid: Any, params: Any) -> None:
        from planning import controller as pc

        self.grid = grid
        self.ctrl = pc.Controller(params, grid)
        self.robots: set[str] = set()

    def set_robot(self, r: _Robot) -> None:
        self.ctrl.set_robot(r.id, radius=r.radius, max_speed=r.max_speed, kinematics=r.kinematics)
        self.robots.add(r.id)

    def set_path(self, rid: str, waypoints: list[tuple[float, float]]) -> None:
        self.ctrl.set_path(rid, np.asarray(waypoints, dtype=np.float64))

    def remove(self, rid: str) -> None:
        if rid in self.robots:
            self.robots.discard(rid)
            self.ctrl.remove_robot(rid)

    def step(self, t: float, poses: dict[str, np.ndarray], tracks: Any, dt: float) -> Any:
        return self.ctrl.step(t, poses, tracks, dt)


def _plan_waypoints(job: _PlanJob) -> _PlanDone:
    from planning import guidance
    from planning.controller import static_field

    try:
        grid = job.grid(job.map_id)
        static_field(grid)  # cached on the grid: the tick thread's Controller(...) then finds it ready
        # as the simulator plans: with the controller's path clearance, else with the bare radius
        res = guidance.plan_waypoints(grid, job.start, job.goal, robot_radius=job.radius + job.clearance)
        if not res.ok and job.clearance > 0:
            res = guidance.plan_waypoints(grid, job.start, job.goal, robot_radius=job.radius)
    except LodestarError as exc:
        return _PlanDone(job.robot, job.generation, job.map_id, None, 0.0, exc.code, exc.detail)
    if not res.ok:
        return _PlanDone(job.robot, job.generation, job.map_id, None, 0.0, res.status,
                         res.detail or f"planner returned {res.status}")
    wps = [(float(x), float(y)) for x, y in res.waypoints]
    return _PlanDone(job.robot, job.generation, job.map_id, wps, float(res.length), None, None, grid)


# --------------------------------------------------------------------------- the node


class ControllerNode:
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
        self._metrics = _Metrics.get(registry)
        self._grids: dict[str, Any] = dict(grids or {})
        self.default_map: str | None = None
        self._default_map_arg = getattr(settings, "default_map", None)
        self._lock = threading.Lock()
        self._inbox: dict[str, dict[str, _Item]] = {k: {} for k in _KINDS}
        self._robots: dict[str, _Robot] = {}
        self._maps: dict[str, _MapControl] = {}
        # source -> (M x 5 rows [x, y, vx, vy, radius], ids "source/id", receive time [monotonic s])
        self._tracks: dict[str, tuple[np.ndarray, list[str], float]] = {}
        self._fleets: dict[str, str] = {}  # fleet -> reply mode
        self._fleet_pubs: dict[str, Any] = {}
        self._fleet_seq: dict[str, int] = {}
        self._plans_out: queue.Queue[_PlanJob | None] = queue.Queue()
        self._plans_done: queue.Queue[_PlanDone] = queue.Queue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._subs: list[Any] = []
        self._token: Any = None
        self._warn = _RateLimitedLog()
        self._pub_status: dict[str, Any] = {}
        self._key_ids: dict[str, str] = {}
        self._gauges_at = -math.inf
        self._pub_path: dict[str, Any] = {}

    # ------------------------------------------------------------------ lifetime

    def zenoh_config(self) -> zenoh.Config:
        """Router mode listening on ``zenoh_listen``, or client mode when ``zenoh_connect`` is set."""
        s = self.settings
        connect = list(getattr(s, "zenoh_connect", None) or [])
        listen = list(getattr(s, "zenoh_listen", None) or [])
        cfg_file = getattr(s, "zenoh_config", None)
        if connect:
            return make_config("client", connect=connect, config_file=cfg_file)
        return make_config("router", listen=listen or ["tcp/127.0.0.1:7447"], config_file=cfg_file)

    def start(self) -> ControllerNode:
        """Open the session, declare subscribers and the liveliness token, start the threads."""
        if self._session is not None:
            raise RuntimeError("node already started")
        _warm_up()
        # A thread waiting for the GIL waits up to the switch interval (5 ms by default): a
        # quarter of a 50 Hz period. 1 ms keeps the tick punctual while callbacks run.
        if sys.getswitchinterval() > 0.001:
            sys.setswitchinterval(0.001)

        self._resolve_default_map()
        conf = self.zenoh_config()
        try:
            self._session = zenoh.open(conf)
        except Exception as exc:
            raise OSError(f"cannot open the Zenoh session: {exc}") from exc
        try:
            s = self._session
            for kind, pattern in (("pose", wire.POSE_SUB), ("poses", wire.POSES_SUB),
                                  ("tracks", wire.TRACKS_SUB), ("goal", wire.GOAL_SUB)):
                self._subs.append(s.declare_subscriber(pattern, self._make_callback(kind)))
            self._stop.clear()
            for name, target in (("planner", self._planner_loop), ("tick", self._tick_loop)):
                th = threading.Thread(target=target, name=f"lodestar-node-{name}", daemon=True)
                th.start()
                self._threads.append(th)
            self._token = s.liveliness().declare_token(wire.alive_controller_key(self.node_id))
        except BaseException:
            self.close()
            raise
        log.info("controller node %s started at %.1f Hz (default map %s)", self.node_id,
                 self.options.rate_hz, self.default_map or "-")
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Stop the threads (bounded join) and close the Zenoh session. Safe to call twice."""
        self._stop.set()
        self._plans_out.put(None)
        deadline = time.monotonic() + timeout
        for th in self._threads:
            th.join(max(0.0, deadline - time.monotonic()))
        self._threads.clear()
        session, self._session = self._session, None
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # closing must never raise into a shutdown path
                log.warning("closing the Zenoh session failed: %s", exc)
        self._subs.clear()
        self._robots.clear()
        self._maps.clear()

    def __enter__(self) -> ControllerNode:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._session is not None and any(th.is_alive() for th in self._threads)

    def robot_states(self) -> dict[str, str]:
        """Current state per served robot (a snapshot, for tests and the demo)."""
        return {rid: r.state for rid, r in list(self._robots.items())}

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
            map_id = _grid_id(grid, Path(arg).stem)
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
        """The grid of ``map_id`` (store or preloaded); raises `MapNotFound`."""
        g = self._grids.get(map_id)
        if g is not None:
            return g
        if self.store is None:
            raise MapNotFound(f"map {map_id!r} not found (no store)")
        return self.store.get(map_id)

    # ------------------------------------------------------------------ callbacks (Zenoh threads)

    def _make_callback(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """The callback of ``kind``: keep the newest sample per key; decode it if it is the tick's first.

        The first sample of a key since the last tick is decoded here (bounded by
        the protocol's size limits), while the tick thread sleeps; a later one
        for the same key before the tick only replaces the bytes, and the tick
        decodes whatever is newest. So a flood of samples costs one parse per key
        and tick at most, never a stalled session, and the normal case (one pose
        per robot and tick) keeps decoding off the tick.
        """
        lock = self._lock
        mono = time.monotonic
        limit = wire.MAX_MESSAGE_BYTES if kind in ("pose", "goal") else wire.MAX_BATCH_BYTES
        prefix, decoder = _DECODERS[kind]
        key_id = self._key_id

        def on_sample(sample: zenoh.Sample) -> None:
            rx = mono()
            payload = sample.payload
            n = len(payload)
            key = str(sample.key_expr)
            data: bytes | int | tuple = n if n > limit else payload.to_bytes()  # a huge one is never copied
            if type(data) is bytes and key not in self._inbox[kind]:
                with contextlib.suppress(Exception):  # if bad, the tick decodes it again and counts the drop
                    data = (key_id(key, prefix), decoder(data))
            with lock:
                self._inbox[kind][key] = (data, rx)

        return on_sample

    def _take_inbox(self) -> dict[str, dict[str, _Item]]:
        with self._lock:
            taken = self._inbox
            self._inbox = {k: {} for k in _KINDS}
        return taken

    # ------------------------------------------------------------------ drop accounting

    def _drop(self, kind: str, reason: str, detail: str) -> None:
        key = (kind, reason)
        self.stats.dropped[key] = self.stats.dropped.get(key, 0) + 1
        self._metrics.dropped.labels(kind, reason).inc()
        self._warn(kind, f"dropped {kind} message ({reason}): {detail}")

    def _key_id(self, key: str, prefix: str) -> str:
        """The id in ``key`` (validated once per key, then cached); raises `ProtocolError`."""
        ident = self._key_ids.get(key)
        if ident is None:
            ident = wire.robot_from_key(key, prefix)
            if len(self._key_ids) > 100_000:  # bounded: a flood of distinct keys cannot grow it forever
                self._key_ids.clear()
            self._key_ids[key] = ident
        return ident

    def _decoded(self, kind: str, key: str, data: bytes | int | tuple[str, Any]) -> tuple[str, Any] | None:
        """``(id, message)`` of one inbox entry, or None after counting why it was dropped."""
        if type(data) is tuple:  # decoded by the callback
            return data
        prefix, decoder = _DECODERS[kind]
        try:
            ident = self._key_id(key, prefix)
        except wire.ProtocolError as exc:
            self._drop(kind, "bad_key", str(exc))
            return None
        if isinstance(data, int):
            self._drop(kind, "too_large", f"{key}: {data} bytes")
            return None
        try:
            return ident, decoder(data)
        except wire.ProtocolError as exc:
            self._drop(kind, _reason(str(exc)), f"{key}: {exc}")
        except Exception as exc:  # a decoder bug must not stop the tick
            self._drop(kind, "invalid", f"{key}: {exc!r}")
        return None

    # ------------------------------------------------------------------ tick loop

    def _tick_loop(self) -> None:
        period = 1.0 / float(self.options.rate_hz)
        t0 = time.monotonic()
        k = 0
        m = self._metrics
        while not self._stop.is_set():
            target = t0 + k * period
            now = time.monotonic()
            if now < target:
                if self._stop.wait(target - now):
                    break
                now = time.monotonic()
            late = now - target
            skipped = 0
            if late >= period:  # skip the ticks we can no longer run on time
                skipped = int(late // period)
                k += skipped
                self.stats.missed += skipped
                m.missed.inc(skipped)
                target = t0 + k * period
                late = now - target
            m.lateness.observe(late)
            try:
                self._tick(now, period, time.time() - (time.monotonic() - target))
            except Exception as exc:  # the loop never stops
                self.stats.tick_errors += 1
                m.errors.inc()
                self._warn("tick", f"controller tick failed: {exc!r}")
                log.debug("tick failure", exc_info=True)
            end = time.monotonic()
            dur = end - now
            self.stats.ticks += 1
            self.stats.last_tick_s = dur
            self.stats.max_tick_s = max(self.stats.max_tick_s, dur)
            m.ticks.inc()
            m.tick.observe(dur)
            overrun = end > target + period
            if overrun:
                self.stats.overruns += 1
                self.stats.missed += 1
                m.missed.inc()
            self.stats.tick_log.append((now, dur, late, skipped, overrun))
            k += 1

    def _tick(self, now: float, dt: float, t_tick: float) -> None:
        """One tick started at ``now`` (monotonic s); ``t_tick`` is its scheduled start on the wall clock."""
        inbox = self._take_inbox()
        for kind in _KINDS:
            n = len(inbox[kind])
            if n:
                self.stats.received[kind] += n
                self._metrics.received.labels(kind).inc(n)
        self._ingest_goals(inbox["goal"])
        self._ingest_poses(inbox["pose"], inbox["poses"])
        self._ingest_tracks(inbox["tracks"], now)
        self._apply_plans()
        self._control(now, dt, t_tick)

    # ------------------------------------------------------------------ ingest

    def _ingest_goals(self, items: dict[str, _Item]) -> None:
        for key, (data, _rx) in items.items():
            got = self._decoded("goal", key, data)
            if got is None:
                continue
            rid, goal = got
            r = self._robots.get(rid)
            if r is not None and goal.same_target(r.goal) and r.state != "failed":
                continue  # re-sent goal (e.g. after a controller restart): nothing to do
            self._accept_goal(rid, goal, r)

    def _accept_goal(self, rid: str, goal: wire.Goal, r: _Robot | None) -> None:
        o = self.options
        map_id = goal.map_id or self.default_map
        radius = o.robot_radius if goal.radius is None else goal.radius
        speed = o.max_speed if goal.max_speed is None else goal.max_speed
        kin = goal.kinematics or o.kinematics
        if r is None:
            r = _Robot(rid, goal, map_id or "", radius, speed, kin)
            self._robots[rid] = r
            self._declare_robot(r)
        else:
            old_map = r.map_id
            r.goal, r.map_id, r.radius, r.max_speed, r.kinematics = goal, map_id or "", radius, speed, kin
            if old_map in self._maps and old_map != r.map_id:
                self._maps[old_map].remove(rid)
            elif old_map in self._maps:
                self._maps[old_map].ctrl.clear_path(rid)
        r.generation += 1
        r.planned = False
        r.code = r.detail = None
        if not map_id:
            self._fail(r, "MAP_NOT_FOUND", "the goal names no map_id and the node has no default map")
            return
        r.state = "planning"
        if r.pose is not None:
            self._submit_plan(r)

    def _fail(self, r: _Robot, code: str, detail: str) -> None:
        r.state, r.code, r.detail = "failed", code, detail
        r.planned = True
        mc = self._maps.get(r.map_id)
        if mc is not None:
            mc.remove(r.id)
        self.stats.plans[code] = self.stats.plans.get(code, 0) + 1
        self._metrics.plans.labels(code).inc()
        self._publish_status(r, time.monotonic(), force=True)

    def _submit_plan(self, r: _Robot) -> None:
        start = (float(r.pose[0]), float(r.pose[1]))
        self._plans_out.put(_PlanJob(r.id, r.generation, self.grid, r.map_id, start, (r.goal.x, r.goal.y),
                                     r.radius, self._params.path_clearance))
        r.planned = True  # submitted

    def _ingest_poses(self, single: dict[str, _Item], batched: dict[str, _Item]) -> None:
        robots = self._robots
        for key, (data, rx) in single.items():
            got = self._decoded("pose", key, data)
            if got is None:
                continue
            rid, (t, x, y, yaw, vx, vy) = got
            r = robots.get(rid)
            if r is None:
                continue  # unknown robot: ignored until it has a goal
            r.pose = [x, y, yaw, vx, vy]
            r.pose_t, r.pose_rx, r.fleet = t, rx, None
        for key, (data, rx) in batched.items():
            got = self._decoded("poses", key, data)
            if got is None:
                continue
            fleet, bp = got
            self._fleets[fleet] = "batched-binary" if bp.reply == "batched" and bp.binary else bp.reply
            rows = bp.poses
            for n, rid in enumerate(bp.ids):
                r = robots.get(rid)
                if r is None:
                    continue
                r.pose = rows[n]
                r.pose_t, r.pose_rx, r.fleet = bp.t, rx, fleet
        for r in robots.values():
            if r.pose is not None and not r.planned:
                self._submit_plan(r)

    def _ingest_tracks(self, items: dict[str, _Item], now: float) -> None:
        for key, (data, rx) in items.items():
            got = self._decoded("tracks", key, data)
            if got is None:
                continue
            source, tr = got
            arr = np.array([[x.x, x.y, x.vx, x.vy, x.radius] for x in tr.tracks],
                           dtype=np.float64).reshape(-1, 5)
            self._tracks[source] = (arr, [f"{source}/{x.id}" for x in tr.tracks], rx)
        ttl = self.options.track_ttl_s
        for source in [s for s, (_, _, rx) in self._tracks.items() if now - rx > ttl]:
            del self._tracks[source]

    def _apply_plans(self) -> None:
        while True:
            try:
                done = self._plans_done.get_nowait()
            except queue.Empty:
                return
            r = self._robots.get(done.robot)
            if r is None or r.generation != done.generation:
                continue  # superseded by a newer goal
            if done.waypoints is None:
                self._fail(r, done.code or "NO_VALID_PATH", done.detail or "no path")
                continue
            self.stats.plans["OK"] = self.stats.plans.get("OK", 0) + 1
            self._metrics.plans.labels("OK").inc()
            mc = self._maps.get(done.map_id)
            if mc is None:
                mc = self._maps[done.map_id] = _MapControl(done.grid, self._params)
            try:
                mc.set_robot(r)
                mc.set_path(r.id, done.waypoints)
            except LodestarError as exc:
                self._fail(r, exc.code, exc.detail)
                continue
            r.state = "navigating"
            self._publish(self._pub_path, wire.path_key(r.id),
                          wire.PathMsg(time.time(), done.map_id, tuple(done.waypoints), done.length).encode())
            self._publish_status(r, time.monotonic(), force=True)

    # ------------------------------------------------------------------ control

    def _control(self, now: float, dt: float, t_wall: float) -> None:
        o = self.options
        robots = self._robots
        tracks = self._merged_tracks()
        zero = [0.0, 0.0, 0.0, 0.0]
        fresh_after = now - o.pose_timeout_s
        out: dict[str, tuple[list[float], str]] = {}
        forget = []
        for mid, mc in self._maps.items():
            poses = {}
            for rid in mc.robots:
                r = robots[rid]
                if r.pose is None or r.state == "planning":  # a new goal's plan is pending: zeros below
                    continue
                if r.pose_rx < fresh_after:
                    if r.stale_since is None:
                        r.stale_since = now
                    elif now - r.stale_since > o.forget_after_s:
                        forget.append(rid)
                    r.state = "stale"
                    out[rid] = (zero, "stale")
                    continue
                r.stale_since = None
                poses[rid] = r.pose
            if not poses:
                continue
            try:
                res = mc.step(now, poses, tracks, dt)
            except LodestarError as exc:  # e.g. a robot the controller refuses: fail it, keep the others
                self._warn("step", f"controller step on map {mid}: {exc.detail}")
                self.stats.tick_errors += 1
                continue
            for rid in res.replan:  # the controller replanned around a blockage: viewers get the new path
                wp = mc.ctrl.path(rid)
                length = float(np.hypot(*np.diff(wp, axis=0).T).sum()) if len(wp) > 1 else 0.0
                self._publish(self._pub_path, wire.path_key(rid),
                              wire.PathMsg(t_wall, mid, tuple(map(tuple, wp.tolist())), length).encode())
            cmds = np.concatenate([np.asarray(res.cmd_xy, dtype=np.float64).reshape(-1, 2),
                                   np.asarray(res.cmd_vw, dtype=np.float64).reshape(-1, 2)], axis=1).tolist()
            known = _STATE_SET
            for rid, c, st in zip(res.ids, cmds, res.state, strict=True):
                if st not in known:  # a state the wire does not know yet
                    st = "navigating"
                robots[rid].state = st
                out[rid] = (c, st)
        # robots waiting for their plan, or failed, get a zero command while they send poses
        for rid, r in robots.items():
            if r.pose is not None and (r.state == "planning" or r.state == "failed") and rid not in out:
                out[rid] = (zero, "stale" if r.pose_rx < fresh_after else r.state)
        self._send_commands(out, t_wall, now)
        for rid in forget:
            self._forget(rid)
        if now - self._gauges_at >= 1.0:
            self._gauges_at = now
            self._update_gauges()

    def _merged_tracks(self) -> Any:
        from planning.controller import Tracks

        if not self._tracks:
            return Tracks.empty()
        rows = np.concatenate([a for a, _, _ in self._tracks.values()])
        ids = [i for _, ii, _ in self._tracks.values() for i in ii]
        return Tracks(rows[:, 0:2], rows[:, 2:4], rows[:, 4], ids)

    def _send_commands(self, out: dict[str, tuple[list[float], str]], t_wall: float, now: float) -> None:
        robots = self._robots
        fleets = self._fleets
        batches: dict[str, list[str]] = {}
        status_due = now - self.options.status_period_s
        encode = wire.encode_command
        for rid, (c, st) in out.items():
            r = robots[rid]
            if r.fleet is not None and fleets.get(r.fleet, "per_robot") != "per_robot":
                batches.setdefault(r.fleet, []).append(rid)
                continue
            r.seq += 1
            try:
                r.publisher.put(encode(t_wall, c[0], c[1], c[2], c[3], r.seq, r.pose_t, st))
            except Exception as exc:
                self._warn("publish", f"publishing a command failed: {exc}")
            if st != r.status_state or r.status_at < status_due:
                self._publish_status(r, now)
        n_out = len(out)
        for fleet, rids in batches.items():
            seq = self._fleet_seq[fleet] = self._fleet_seq.get(fleet, 0) + 1
            payload = wire.encode_batched_commands(
                t_wall, seq, rids, [out[rid][0] for rid in rids], [robots[rid].pose_t for rid in rids],
                [out[rid][1] for rid in rids], binary=fleets[fleet] == "batched-binary")
            self._publish(self._fleet_pubs, wire.cmds_key(fleet), payload)
            for rid in rids:
                r = robots[rid]
                if r.state != r.status_state or r.status_at < status_due:
                    self._publish_status(r, now)
        self.stats.commands += n_out
        self._metrics.commands.inc(n_out)

    def _publish_status(self, r: _Robot, now: float, *, force: bool = False) -> None:
        if r.state == "planning":
            return  # the status follows the plan's outcome
        period = self.options.status_period_s
        if not force and r.state == r.status_state and now - r.status_at < period:
            return
        r.status_state = r.state
        r.status_at = now
        dist = None
        if r.pose is not None:
            dist = float(math.hypot(r.goal.x - r.pose[0], r.goal.y - r.pose[1]))
        state = r.state if r.state in wire.STATES else "navigating"
        msg = wire.Status(time.time(), state, r.code, r.detail, r.goal.goal_id, dist)
        self._publish(self._pub_status, wire.status_key(r.id), msg.encode())

    def _publish(self, cache: dict[str, Any], key: str, payload: bytes) -> None:
        s = self._session
        if s is None:
            return
        pub = cache.get(key)
        try:
            if pub is None:
                pub = cache[key] = s.declare_publisher(key)
            pub.put(payload)
        except Exception as exc:
            self._warn("publish", f"publishing on {key} failed: {exc}")

    def _declare_robot(self, r: _Robot) -> None:
        s = self._session
        if s is None:
            return
        r.publisher = s.declare_publisher(wire.cmd_key(r.id))
        r.token = s.liveliness().declare_token(wire.alive_robot_key(r.id))

    def _forget(self, rid: str) -> None:
        r = self._robots.pop(rid, None)
        if r is None:
            return
        mc = self._maps.get(r.map_id)
        if mc is not None:
            mc.remove(rid)
        for ent in (r.publisher, r.token, self._pub_status.pop(wire.status_key(rid), None),
                    self._pub_path.pop(wire.path_key(rid), None)):
            if ent is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    ent.undeclare()
        log.info("forgot robot %s (stale for more than %.0f s)", rid, self.options.forget_after_s)

    def _update_gauges(self) -> None:
        counts: dict[str, int] = {}
        for r in self._robots.values():
            counts[r.state] = counts.get(r.state, 0) + 1
        for st in ("planning", "navigating", "reached", "stuck", "stale", "failed"):
            self._metrics.robots.labels(st).set(counts.get(st, 0))

    # ------------------------------------------------------------------ planner thread

    def _planner_loop(self) -> None:
        while not self._stop.is_set():
            job = self._plans_out.get()
            if job is None:
                return
            try:
                done = _plan_waypoints(job)
            except Exception as exc:  # a planner bug must not kill the thread
                log.exception("planning failed for robot %s", job.robot)
                done = _PlanDone(job.robot, job.generation, job.map_id, None, 0.0, "NO_VALID_PATH",
                                 f"planner error: {exc!r}")
            self._plans_done.put(done)


def _warm_up() -> None:
    """Import and run the planner and the controller once, so the first goal and tick pay no JIT/import."""
    from planning.controller import Controller, ControllerParams, Tracks
    from planning.grid import OccupancyGrid
    from planning.guidance import plan_waypoints

    g = OccupancyGrid(np.zeros((4, 4), bool))
    wp = plan_waypoints(g, (0.5, 0.5), (3.5, 2.5), robot_radius=0.0)
    c = Controller(ControllerParams(), g)
    c.set_robot("warm", radius=0.2, max_speed=0.5)
    c.set_path("warm", wp.waypoints)
    c.step(0.0, {"warm": np.array([0.5, 0.5, 0.0, 0.0, 0.0])}, Tracks.empty(), 0.05)


def _reason(msg: str) -> str:
    """Short machine reason for a ProtocolError message (the Prometheus label)."""
    for needle, reason in (("bad JSON", "bad_json"), ("larger than the limit", "too_large"),
                           ("missing field", "missing_field"), ("unknown field", "unknown_field"),
                           ("not finite", "not_finite"), ("NaN", "not_finite"), ("Infinity", "not_finite"),
                           ("must be", "wrong_type"), ("bad robot id", "bad_id"), ("duplicate", "duplicate"),
                           ("JSON object", "wrong_type")):
        if needle in msg:
            return reason
    return "invalid"


def _grid_id(grid: Any, fallback: str) -> str:
    try:
        return str(grid.digest())
    except Exception:
        return wire.check_id(fallback.replace(".", "_")[:64] or "default", "map id")

