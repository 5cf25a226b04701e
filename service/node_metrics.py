"""Prometheus metrics and rate-limited warnings of the controller node (`service.node`).

`NodeMetrics.get(registry)` creates the node's metrics once per registry (the
nodes of one process share them); `RateLimitedLog` logs a warning per key at
most once a period, with the count since the last one.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import weakref
from typing import Any

__all__ = ["NodeMetrics", "RateLimitedLog"]

log = logging.getLogger("service.node")


class NodeMetrics:
    """Prometheus metrics, created once per registry and shared by the nodes of a process."""

    # Keyed by the registry itself, weakly: keyed by id() a new registry could reuse a collected one's id
    # and be handed metrics registered elsewhere (a test saw an empty /metrics text that way).
    _by_registry: weakref.WeakKeyDictionary[Any, NodeMetrics] = weakref.WeakKeyDictionary()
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
        self.forgotten = Counter("lodestar_controller_forgotten_robots_total",
                                 "Robots forgotten, by reason (no_pose, silent, evicted)",
                                 ["reason"], **kw)
        self.healthy = Gauge("lodestar_controller_healthy",
                             "1 while the tick runs, 0 while the watchdog finds it stalled", **kw)
        self.plan_queue = Gauge("lodestar_controller_plan_queue", "Plans waiting for the planner thread",
                                **kw)
        self.goal_backlog = Gauge("lodestar_controller_goal_backlog", "Goals waiting for a tick to take them",
                                  **kw)
        self.workers = Gauge("lodestar_controller_workers",
                             "Live controller workers of this worker's group, itself included", **kw)
        self.handovers = Counter("lodestar_controller_handovers_total",
                                 "Robots taken over from (gained) or handed to (lost) another worker",
                                 ["direction"], **kw)
        self.suspensions = Counter("lodestar_controller_suspensions_total",
                                   "Times a worker paused its commands after a stall of a lease", **kw)

    @classmethod
    def get(cls, registry: Any = None) -> NodeMetrics:
        if registry is None:
            try:
                from service.metrics import REGISTRY as registry  # noqa: N811
            except ImportError:
                from prometheus_client import REGISTRY as registry  # noqa: N811
        with cls._lock:
            m = cls._by_registry.get(registry)
            if m is None:
                m = cls._by_registry[registry] = cls(registry)
            return m


class RateLimitedLog:
    """Log a message per key at most once per ``period`` seconds, with the count since the last one."""

    def __init__(self, period: float = 1.0, level: int = logging.WARNING) -> None:
        self.period = period
        self.level = level
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}
        self._lock = threading.Lock()

    def __call__(self, key: str, msg: str) -> None:
        now = time.monotonic()
        with self._lock:
            self._count[key] = self._count.get(key, 0) + 1
            if now - self._last.get(key, -math.inf) < self.period:
                return
            n = self._count.pop(key)
            self._last[key] = now
        log.log(self.level, "%s (%d in the last %.0f s)", msg, n, self.period)
