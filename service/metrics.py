"""Prometheus metrics of the service, in one registry that ``GET /metrics`` exports.

Other modules hosted by the service (the Zenoh controller node) register their
own metrics into `REGISTRY`::

    from prometheus_client import Counter
    from service.metrics import REGISTRY
    DROPPED = Counter("lodestar_zenoh_dropped_total", "...", ["reason"], registry=REGISTRY)

With ``--workers N > 1`` each worker process has its own registry: a scrape
sees the worker that answered it (run one worker per scrape target, or sum
over workers behind the balancer).
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

__all__ = [
    "EXPANSIONS",
    "MAPS_STORED",
    "MAP_CACHE",
    "PLANNING_TIME",
    "PLANS",
    "REGISTRY",
    "REQUESTS",
    "REQUEST_LATENCY",
]

REGISTRY = CollectorRegistry()

REQUESTS = Counter(
    "lodestar_http_requests_total", "HTTP requests by route template, method and status",
    ["endpoint", "method", "status"], registry=REGISTRY,
)
REQUEST_LATENCY = Histogram(
    "lodestar_http_request_duration_seconds", "Time from request start to the last response byte [s]",
    ["endpoint"], registry=REGISTRY,
    buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0),
)
PLANNING_TIME = Histogram(
    "lodestar_planning_time_seconds", "Time spent in planning.plan per request [s]", registry=REGISTRY,
    buckets=(0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 5.0, 30.0),
)
EXPANSIONS = Histogram(
    "lodestar_plan_expansions", "A* nodes expanded per plan", registry=REGISTRY,
    buckets=(10, 100, 1_000, 10_000, 100_000, 1_000_000, 10_000_000),
)
PLANS = Counter("lodestar_plans_total", "Plans by status code", ["status"], registry=REGISTRY)
MAPS_STORED = Gauge("lodestar_maps_stored", "Maps in the store", registry=REGISTRY)
MAP_CACHE = Counter("lodestar_map_cache_total", "Decoded-grid cache lookups by result (hit, miss)",
                    ["result"], registry=REGISTRY)
