"""The Zenoh controller node: poses and tracks in, velocity commands out, at a fixed rate.

`ControllerNode` hosts the local controller of ``planning.controller`` (the one
control law, shared with the simulator) in real time over the keys of
``clients.protocol`` (DESIGN section 5). It runs inside `lodestar serve` (the
service's lifespan starts and closes it) or alone as `lodestar controller`.

Threads
-------
- Each subscriber hands its samples to a Zenoh ring buffer (``_RING``: a few
  thousand per kind; beyond, Zenoh drops the oldest), so Zenoh's threads never
  run Python. One intake thread drains the rings between ticks (it pauses while
  a tick runs, so the tick never waits for the interpreter behind a flood) and
  keeps the latest sample per key (with the node's monotonic receive time)
  under a lock; the first sample of a key since the last tick is decoded there
  (bounded: 64 KiB per robot message), later ones are only stored, so a flood
  costs one parse per key and tick.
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
from planning.errors import InvalidRequest, LodestarError, MapNotFound
from service.admission import (
    MAX_FORGETS_PER_SWEEP,
    MAX_NEW_KEYS_PER_TICK,
    MAX_NEW_ROBOTS_PER_TICK,
    MAX_PLANS_PER_TICK,
    MAX_TRACK_SOURCES,
    MAX_TRACKS,
    GoalIntake,
    PlanQueue,
)
from service.node_metrics import NodeMetrics, RateLimitedLog
from service.watchdog import TickWatchdog

__all__ = ["ControllerNode", "NodeOptions", "NodeStats"]

log = logging.getLogger(__name__)

_KINDS = ("pose", "poses", "tracks", "goal")
#: An inbox entry: the payload, its size in bytes when over the limit, or (id, message) when the
#: callback decoded it; and the monotonic receive time [s].
_Item = tuple[bytes | int | tuple[str, Any], float]
_STATE_SET = frozenset(wire.STATES)
#: Replans of stuck robots per tick and map (they run on the tick thread, a plan each); the others wait.
_MAX_REPLANS_PER_TICK = 2
#: Samples each subscriber's ring buffer holds (Zenoh drops the oldest beyond: a flood costs bounded memory
#: and never blocks the session); the intake thread drains them in batches, polling every 0.5 ms when idle.
_RING = {"pose": 1024, "goal": 1024, "poses": 16, "tracks": 16}  # pose: at least 2 x max_robots
_INTAKE_BATCH = 256
_INTAKE_IDLE_S = 0.0005
#: The C heap is trimmed this often [s] (glibc keeps freed memory, e.g. a flood's buffers, otherwise).
_TRIM_EVERY_S = 10.0
#: Most keys whose validated id is cached (cleared beyond: a flood of distinct keys costs a re-check).
_KEY_CACHE = 16_384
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
        A robot that sent no pose for this long, whatever its state, is forgotten
        (publisher and token undeclared).
    no_pose_timeout_s : float
        A robot with a goal but no pose this long after the goal is forgotten.
    max_robots : int
        Robots served at once (those that have a goal and sent a pose); also the
        most robots held waiting for their first pose.
    goal_budget : int
        Goals a tick takes at most (the rest wait, newest per robot; at most
        ``10 * goal_budget`` goals of unknown robots wait, more are dropped).
    watchdog_s : float
        No tick for this long (at least 3 periods) withdraws the liveliness token.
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
    no_pose_timeout_s: float = 10.0
    max_robots: int = 1000
    goal_budget: int = 200
    watchdog_s: float = 1.0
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

    def __post_init__(self) -> None:
        for name in ("rate_hz", "pose_timeout_s", "track_ttl_s", "status_period_s", "forget_after_s",
                     "no_pose_timeout_s", "watchdog_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidRequest(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("max_robots", "goal_budget"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidRequest(f"{name} must be an integer >= 1, got {v!r}")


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
    #: robots forgotten, by reason: no_pose, silent, evicted (waited for a pose behind too many newer goals)
    forgotten: dict[str, int] = field(default_factory=dict)
    last_tick_s: float = 0.0
    max_tick_s: float = 0.0
    #: Recent ticks as (start [monotonic s], duration [s], lateness [s], ticks skipped before it,
    #: finished after its period ended) - for benchmarks and tests.
    tick_log: collections.deque[tuple[float, float, float, int, bool]] = field(
        default_factory=lambda: collections.deque(maxlen=100_000))

    def dropped_total(self, kind: str | None = None) -> int:
        return sum(n for (k, _), n in self.dropped.items() if kind is None or k == kind)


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
    served: bool = False  # has sent a pose: counts against max_robots, publisher and token declared
    established: bool = False  # had a path: its later plans go first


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
        self.ctrl = pc.Controller(params, grid, max_replans=_MAX_REPLANS_PER_TICK)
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
        self._metrics = NodeMetrics.get(registry)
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
        self._plans_out: PlanQueue[_PlanJob] = PlanQueue()
        o = self.options
        self._goals: GoalIntake[_Item] = GoalIntake(10 * o.goal_budget)
        self._waiting: collections.OrderedDict[str, float] = collections.OrderedDict()  # no pose yet: goal rx
        self._served = 0
        self._new_keys = dict.fromkeys(("poses", "tracks"), 0)  # keys new to the node this tick
        self._promotions = MAX_NEW_ROBOTS_PER_TICK  # robots a tick may still start serving
        self._in_tick = False  # the intake thread pauses while a tick runs
        self._ignored = 0  # poses of unknown robots since the last tick (discarded in the callback)
        self._drop_lock = threading.Lock()
        #: Called at the start of every tick (tests use it to stall the tick deterministically).
        self.tick_hook: Callable[[], None] | None = None
        self._watchdog: TickWatchdog | None = None
        self._token_lock = threading.Lock()
        self._plans_done: queue.Queue[_PlanDone] = queue.Queue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._subs: list[Any] = []
        self._token: Any = None
        self._warn = RateLimitedLog()
        self._key_ids: dict[str, str] = {}
        self._gauges_at = -math.inf
        self._swept_at = -math.inf
        self._note = RateLimitedLog(level=logging.INFO)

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
                ring = max(_RING[kind], 2 * self.options.max_robots) if kind == "pose" else _RING[kind]
                sub = s.declare_subscriber(pattern, zenoh.handlers.RingChannel(ring))
                self._subs.append((sub, self._make_callback(kind)))
            self._stop.clear()
            self._plans_out.reopen()
            self._token = s.liveliness().declare_token(wire.alive_controller_key(self.node_id))
            self._watchdog = TickWatchdog(self.stall_limit_s, self._on_stall, self._on_recover)
            self._metrics.healthy.set(1)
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
        with self._token_lock:
            session, self._session = self._session, None
            self._token = None
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # closing must never raise into a shutdown path
                log.warning("closing the Zenoh session failed: %s", exc)
        self._subs.clear()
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
                "stalls": wd.stalls if wd is not None else 0}

    def _on_stall(self, age: float) -> None:
        self._metrics.healthy.set(0)
        with self._token_lock:
            token, self._token = self._token, None
            if token is not None:
                token.undeclare()

    def _on_recover(self, age: float) -> None:
        with self._token_lock:
            s = self._session
            if s is not None and self._token is None:
                self._token = s.liveliness().declare_token(wire.alive_controller_key(self.node_id))
        self._metrics.healthy.set(1)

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
        robots = self._robots
        goals = self._goals
        # batched poses and tracks: keys new to the node are capped per tick (known ones always pass)
        known = {"poses": self._fleets, "tracks": self._tracks}.get(kind)

        def on_sample(sample: zenoh.Sample) -> None:
            rx = mono()
            key = str(sample.key_expr)
            try:
                ident = key_id(key, prefix)
            except wire.ProtocolError as exc:
                self._drop(kind, "bad_key", str(exc))
                return
            payload = sample.payload
            n = len(payload)
            if kind == "pose" and ident not in robots:  # no goal for it: checked and counted, never stored
                self._check_ignored(key, payload, n)
                return
            data: bytes | int | tuple = n if n > limit else payload.to_bytes()  # a huge one is never copied
            if kind == "goal":
                if type(data) is bytes and key not in goals:
                    with contextlib.suppress(Exception):  # if bad, the tick decodes it again and counts it
                        data = (ident, decoder(data))
                if not goals.offer(key, (data, rx), known=ident in robots):
                    self._drop("goal", "backlog_full", f"{key}: {len(goals)} goals wait for the node already")
                return
            if type(data) is bytes and key not in self._inbox[kind]:
                with contextlib.suppress(Exception):  # if bad, the tick decodes it again and counts the drop
                    data = (ident, decoder(data))
            refused = False
            with lock:
                box = self._inbox[kind]
                if known is not None and key not in box and ident not in known:
                    refused = self._new_keys[kind] >= MAX_NEW_KEYS_PER_TICK
                    self._new_keys[kind] += not refused
                if not refused:
                    box[key] = (data, rx)
            if refused:
                self._drop(kind, "too_many_keys", f"{key}: over {MAX_NEW_KEYS_PER_TICK} new keys in a tick")

        return on_sample

    def _intake_loop(self) -> None:
        """Drain the subscribers' ring buffers into the inbox (one thread: see the module's Threads)."""
        subs = list(self._subs)
        stop = self._stop
        trimmed_at = time.monotonic()
        while not stop.is_set():
            if self._in_tick:  # the tick has the interpreter to itself: samples wait in the rings
                time.sleep(_INTAKE_IDLE_S)
                continue
            got = 0
            for sub, on_sample in subs:
                for _ in range(_INTAKE_BATCH):  # a few hundred per kind in turn: no kind starves another
                    try:
                        sample = sub.try_recv()
                    except Exception:  # undeclared while closing
                        return
                    if sample is None:
                        break
                    got += 1
                    try:
                        on_sample(sample)
                    except Exception as exc:  # never lose the thread
                        self._warn("intake", f"handling a sample failed: {exc!r}")
            if not got:
                now = time.monotonic()
                if now - trimmed_at >= _TRIM_EVERY_S:  # idle, between ticks
                    trimmed_at = now
                    _trim_heap()
                time.sleep(_INTAKE_IDLE_S)

    def _check_ignored(self, key: str, payload: Any, n: int) -> None:
        """A pose of a robot the node holds no goal for: count it as received, or dropped if malformed."""
        if n > wire.MAX_MESSAGE_BYTES:
            self._drop("pose", "too_large", f"{key}: {n} bytes")
            return
        try:
            wire.Pose.decode_fields(payload.to_bytes())
        except wire.ProtocolError as exc:
            self._drop("pose", _reason(str(exc)), f"{key}: {exc}")
        except Exception as exc:  # a decoder bug must not stop the callback
            self._drop("pose", "invalid", f"{key}: {exc!r}")
        else:
            with self._lock:
                self._ignored += 1

    def _take_inbox(self) -> tuple[dict[str, dict[str, _Item]], int]:
        with self._lock:
            taken, ignored = self._inbox, self._ignored
            self._inbox = {k: {} for k in _KINDS}
            self._ignored = 0
            for k in self._new_keys:
                self._new_keys[k] = 0
        return taken, ignored

    # ------------------------------------------------------------------ drop accounting

    def _drop(self, kind: str, reason: str, detail: str) -> None:
        """Count and log one dropped message (any thread)."""
        key = (kind, reason)
        with self._drop_lock:
            self.stats.dropped[key] = self.stats.dropped.get(key, 0) + 1
        self._metrics.dropped.labels(kind, reason).inc()
        self._warn(kind, f"dropped {kind} message ({reason}): {detail}")

    def _key_id(self, key: str, prefix: str) -> str:
        """The id in ``key`` (validated once per key, then cached); raises `ProtocolError`."""
        ident = self._key_ids.get(key)
        if ident is None:
            ident = wire.robot_from_key(key, prefix)
            if len(self._key_ids) > _KEY_CACHE:  # bounded: a flood of distinct keys cannot grow it forever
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
        beat = self._watchdog.beat if self._watchdog is not None else (lambda: None)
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
            beat()
            self._in_tick = True
            try:
                self._tick(now, period, time.time() - (time.monotonic() - target))
            except Exception as exc:  # the loop never stops
                self.stats.tick_errors += 1
                m.errors.inc()
                self._warn("tick", f"controller tick failed: {exc!r}")
                log.debug("tick failure", exc_info=True)
            self._in_tick = False
            end = time.monotonic()
            beat()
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
        hook = self.tick_hook
        if hook is not None:
            hook()
        inbox, ignored = self._take_inbox()
        goals = self._goals.take(self.options.goal_budget)
        for kind in _KINDS:
            n = len(goals) if kind == "goal" else len(inbox[kind]) + (ignored if kind == "pose" else 0)
            if n:
                self.stats.received[kind] += n
                self._metrics.received.labels(kind).inc(n)
        self._ingest_goals(goals, now)
        self._promotions = MAX_NEW_ROBOTS_PER_TICK
        self._ingest_poses(inbox["pose"], inbox["poses"])
        self._ingest_tracks(inbox["tracks"], now)
        self._apply_plans()
        self._sweep(now)
        self._control(now, dt, t_tick)

    # ------------------------------------------------------------------ ingest

    def _ingest_goals(self, items: list[tuple[str, _Item]], now: float) -> None:
        for key, (data, _rx) in items:
            got = self._decoded("goal", key, data)
            if got is None:
                continue
            rid, goal = got
            r = self._robots.get(rid)
            if r is not None and goal.same_target(r.goal) and r.state != "failed":
                continue  # re-sent goal (e.g. after a controller restart): nothing to do
            self._accept_goal(rid, goal, r, now)

    def _accept_goal(self, rid: str, goal: wire.Goal, r: _Robot | None, now: float) -> None:
        o = self.options
        map_id = goal.map_id or self.default_map
        radius = o.robot_radius if goal.radius is None else goal.radius
        speed = o.max_speed if goal.max_speed is None else goal.max_speed
        kin = goal.kinematics or o.kinematics
        if r is None:
            while len(self._waiting) >= o.max_robots:  # the robot that waited longest for its pose makes room
                self._forget(next(iter(self._waiting)), "evicted")
            r = _Robot(rid, goal, map_id or "", radius, speed, kin)
            self._robots[rid] = r
            self._waiting[rid] = now  # served (publisher, token, commands) from its first pose
        else:
            if rid in self._waiting:
                self._waiting[rid] = now
                self._waiting.move_to_end(rid)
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
        job = _PlanJob(r.id, r.generation, self.grid, r.map_id, start, (r.goal.x, r.goal.y), r.radius,
                       self._params.path_clearance)
        self._plans_out.put(r.id, job, priority=r.established)  # replaces a pending job of the robot
        r.planned = True  # submitted

    def _serve(self, r: _Robot) -> bool:
        """At its first pose: serve the robot if there is room (publisher, token), else refuse it."""
        o = self.options
        if self._promotions <= 0:
            return False  # enough robots declared this tick: it stays waiting, its next pose tries again
        if self._served >= o.max_robots:
            detail = (f"the controller node serves {o.max_robots} robots already (max_robots); "
                      "re-send the goal later")
            self._drop("goal", "robot_limit", f"robot {r.id}: {detail}")
            refusal = wire.Status(time.time(), "failed", "ROBOT_LIMIT", detail, r.goal.goal_id, None)
            self._put(wire.status_key(r.id), refusal.encode())
            self._forget(r.id, None)
            return False
        self._promotions -= 1
        self._waiting.pop(r.id, None)
        r.served = True
        self._served += 1
        self._declare_robot(r)
        return True

    def _ingest_poses(self, single: dict[str, _Item], batched: dict[str, _Item]) -> None:
        robots = self._robots
        for key, (data, rx) in single.items():
            got = self._decoded("pose", key, data)
            if got is None:
                continue
            rid, (t, x, y, yaw, vx, vy) = got
            r = robots.get(rid)
            if r is None or (not r.served and not self._serve(r)):
                continue  # unknown robot (ignored until it has a goal), or one too many
            r.pose = [x, y, yaw, vx, vy]
            r.pose_t, r.pose_rx, r.fleet = t, rx, None
        for key, (data, rx) in batched.items():
            got = self._decoded("poses", key, data)
            if got is None:
                continue
            fleet, bp = got
            rows = bp.poses
            served = 0
            for n, rid in enumerate(bp.ids):
                r = robots.get(rid)
                if r is None or (not r.served and not self._serve(r)):
                    continue
                r.pose = rows[n]
                r.pose_t, r.pose_rx, r.fleet = bp.t, rx, fleet
                served += 1
            if served:  # a fleet is remembered while it has robots here (see _sweep)
                self._fleets[fleet] = "batched-binary" if bp.reply == "batched" and bp.binary else bp.reply
        for r in robots.values():
            if r.pose is not None and not r.planned:
                self._submit_plan(r)

    def _ingest_tracks(self, items: dict[str, _Item], now: float) -> None:
        for key, (data, rx) in items.items():
            got = self._decoded("tracks", key, data)
            if got is None:
                continue
            source, tr = got
            held = sum(len(a) for s_, (a, _, _) in self._tracks.items() if s_ != source)
            if len(tr.tracks) + held > MAX_TRACKS or (source not in self._tracks
                                                       and len(self._tracks) >= MAX_TRACK_SOURCES):
                self._drop("tracks", "too_many_tracks", f"{key}: {len(tr.tracks)} tracks on top of {held} "
                           f"from {len(self._tracks)} sources (limits {MAX_TRACKS} tracks, "
                           f"{MAX_TRACK_SOURCES} sources)")
                continue
            arr = np.array([[x.x, x.y, x.vx, x.vy, x.radius] for x in tr.tracks],
                           dtype=np.float64).reshape(-1, 5)
            self._tracks[source] = (arr, [f"{source}/{x.id}" for x in tr.tracks], rx)
        ttl = self.options.track_ttl_s
        for source in [s for s, (_, _, rx) in self._tracks.items() if now - rx > ttl]:
            del self._tracks[source]

    def _apply_plans(self) -> None:
        for _ in range(MAX_PLANS_PER_TICK):  # the rest wait for the next tick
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
            r.established = True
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
            self._put(wire.path_key(r.id),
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
        for mid, mc in self._maps.items():
            poses = {}
            for rid in mc.robots:
                r = robots[rid]
                if r.pose is None or r.state == "planning":  # a new goal's plan is pending: zeros below
                    continue
                if r.pose_rx < fresh_after:  # stale: zero commands until forgotten (_sweep)
                    r.state = "stale"
                    out[rid] = (zero, "stale")
                    continue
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
                self._put(wire.path_key(rid),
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
        self._put(wire.status_key(r.id), msg.encode())

    def _put(self, key: str, payload: bytes) -> None:
        """One message on ``key`` without a declared publisher (paths and statuses: rare per key)."""
        s = self._session
        if s is None:
            return
        try:
            s.put(key, payload)
        except Exception as exc:
            self._warn("publish", f"publishing on {key} failed: {exc}")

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

    def _sweep(self, now: float) -> None:
        """Forget robots without a pose since their goal, or silent for too long (whatever their state)."""
        o = self.options
        waiting = self._waiting
        expire = now - o.no_pose_timeout_s
        while waiting:
            rid, at = next(iter(waiting.items()))
            if at >= expire:
                break
            self._forget(rid, "no_pose")
        if now - self._swept_at < 0.25:  # the O(robots) part four times a second
            return
        self._swept_at = now
        silent = now - o.forget_after_s
        gone = [rid for rid, r in self._robots.items() if r.served and r.pose_rx < silent]
        for rid in gone[:MAX_FORGETS_PER_SWEEP]:  # undeclarations are bounded too: the rest go next time
            self._forget(rid, "silent")
        if len(self._fleets) > len(self._fleet_users()):
            used = self._fleet_users()
            for fleet in [f for f in self._fleets if f not in used]:
                del self._fleets[fleet]
                self._fleet_seq.pop(fleet, None)
                pub = self._fleet_pubs.pop(wire.cmds_key(fleet), None)
                if pub is not None:
                    with contextlib.suppress(Exception):
                        pub.undeclare()

    def _fleet_users(self) -> set[str]:
        return {r.fleet for r in self._robots.values() if r.fleet is not None}

    def _forget(self, rid: str, reason: str | None) -> None:
        """Drop a robot and everything declared for it; ``reason`` (None: not counted) labels the metric."""
        r = self._robots.pop(rid, None)
        if r is None:
            return
        self._waiting.pop(rid, None)
        self._plans_out.discard(rid)
        if r.served:
            self._served -= 1
        mc = self._maps.get(r.map_id)
        if mc is not None:
            mc.remove(rid)
        for ent in (r.publisher, r.token):
            if ent is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    ent.undeclare()
        if reason is not None:
            self.stats.forgotten[reason] = self.stats.forgotten.get(reason, 0) + 1
            self._metrics.forgotten.labels(reason).inc()
            why = {"no_pose": f"no pose within {self.options.no_pose_timeout_s:g} s of its goal",
                   "silent": f"no pose for {self.options.forget_after_s:g} s",
                   "evicted": f"more than {self.options.max_robots} robots wait for their first pose"}[reason]
            self._note("forget-" + reason, f"forgot robot {rid} ({why})")

    def _update_gauges(self) -> None:
        counts: dict[str, int] = {}
        for r in self._robots.values():
            counts[r.state] = counts.get(r.state, 0) + 1
        for st in ("planning", "navigating", "reached", "stuck", "stale", "failed"):
            self._metrics.robots.labels(st).set(counts.get(st, 0))
        self._metrics.plan_queue.set(len(self._plans_out))
        self._metrics.goal_backlog.set(len(self._goals))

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


def _trim_heap() -> None:
    """Give the C heap's free memory back to the OS (glibc ``malloc_trim``; a no-op elsewhere)."""
    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        try:
            import ctypes

            _MALLOC_TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM: Any = None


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

