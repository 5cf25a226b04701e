"""Prometheus metrics of the service, in one registry that ``GET /metrics`` exports.

Other modules hosted by the service (the Zenoh controller node) register their
own metrics into `REGISTRY`::

    from prometheus_client import Counter
    from service.metrics import REGISTRY
    DROPPED = Counter("lodestar_zenoh_dropped_total", "...", ["reason"], registry=REGISTRY)

Process CPU and memory (``process_cpu_seconds_total``,
``process_resident_memory_bytes``, ...) are exported too.

With ``lodestar serve --workers N > 1``, prometheus-client's multiprocess mode
is on: ``lodestar serve`` points ``PROMETHEUS_MULTIPROC_DIR`` at a fresh
directory (or empties the one given) before any metric exists, every process
(the uvicorn workers, and the supervising process that runs the controller
node) writes its values there, and a scrape of ``/metrics`` on any worker
returns them all aggregated (`multiprocess_dir`): counters and histograms
summed over the processes, gauges per process (label ``pid``), and CPU and
resident memory of each live process (label ``pid``).

`serve_metrics` serves `REGISTRY` on a port of its own (``lodestar controller
--metrics-port P``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

__all__ = [
    "EXPANSIONS",
    "MAPS_STORED",
    "MAP_CACHE",
    "MULTIPROC_ENV",
    "PLANNING_TIME",
    "PLANS",
    "REGISTRY",
    "REQUESTS",
    "REQUEST_LATENCY",
    "MetricsServer",
    "multiprocess_dir",
    "serve_metrics",
]

#: prometheus-client's switch of multiprocess mode (read when prometheus_client is first imported).
MULTIPROC_ENV = "PROMETHEUS_MULTIPROC_DIR"
_PID_FILE = re.compile(r"_(\d+)\.db$")


def multiprocess_dir() -> Path | None:
    """The multiprocess directory when multiprocess mode is on in this process, else None."""
    from prometheus_client import values

    d = os.environ.get(MULTIPROC_ENV) or os.environ.get(MULTIPROC_ENV.lower())
    if not d or values.ValueClass.__name__ == "MutexValue":
        return None
    return Path(d)


def _proc_stats(pid: int) -> tuple[float, float] | None:
    """(CPU seconds, resident bytes) of ``pid`` from /proc (None if gone or not Linux)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        statm = Path(f"/proc/{pid}/statm").read_text().split()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks      # utime + stime
    return cpu, int(statm[1]) * os.sysconf("SC_PAGE_SIZE")


class _Registry(CollectorRegistry):
    """`REGISTRY`: its own metrics and this process's CPU/RSS, or in multiprocess mode every process's."""

    def __init__(self) -> None:
        super().__init__(auto_describe=True)
        self._process = None

    def collect(self) -> Iterator[Any]:
        d = multiprocess_dir()
        if d is None:
            yield from super().collect()
            return
        from prometheus_client.multiprocess import MultiProcessCollector

        yield from MultiProcessCollector(None, path=str(d)).collect()
        pids = sorted({int(m.group(1)) for f in d.glob("*.db") if (m := _PID_FILE.search(f.name))})
        cpu = CounterMetricFamily("process_cpu_seconds", "User and system CPU time of each live process "
                                  "writing metrics [s]", labels=["pid"])
        rss = GaugeMetricFamily("process_resident_memory_bytes", "Resident memory of each live process "
                                "writing metrics [bytes]", labels=["pid"])
        for pid in pids:
            got = _proc_stats(pid)
            if got is not None:
                cpu.add_metric([str(pid)], got[0])
                rss.add_metric([str(pid)], got[1])
        yield cpu
        yield rss


REGISTRY = _Registry()
if multiprocess_dir() is None:
    from prometheus_client import ProcessCollector

    ProcessCollector(registry=REGISTRY)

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
MAPS_STORED = Gauge("lodestar_maps_stored", "Maps in the store", registry=REGISTRY,
                    multiprocess_mode="livemax")
MAP_CACHE = Counter("lodestar_map_cache_total", "Decoded-grid cache lookups by result (hit, miss)",
                    ["result"], registry=REGISTRY)


class MetricsServer:
    """`REGISTRY` over HTTP on ``GET /metrics`` in a daemon thread (`serve_metrics`)."""

    def __init__(self, host: str, port: int) -> None:
        from prometheus_client import start_http_server

        self._server, self._thread = start_http_server(port, addr=host, registry=REGISTRY)
        self.port = int(self._server.server_address[1])

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)


def serve_metrics(host: str, port: int) -> MetricsServer:
    """Serve `REGISTRY` on ``http://host:port/metrics`` (port 0: a free one, see ``.port``).

    Raises
    ------
    OSError
        If the address cannot be bound (the message names it).
    """
    try:
        return MetricsServer(host, port)
    except OSError as exc:
        raise OSError(f"cannot serve metrics on {host}:{port}: {exc.strerror or exc}") from exc
