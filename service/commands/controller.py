"""`lodestar controller`: run the Zenoh controller node alone.

By default it joins an existing Zenoh network as a client (``--connect``, default
``tcp/127.0.0.1:7447``, where `lodestar serve` listens); with ``--listen`` and no
``--connect`` it runs its own router instead; with only ``--zenoh-config`` the
file decides (``controller.json5`` of ``lodestar secure init`` connects over
TLS). Maps come from the same SQLite store as the service (``--data-dir``)
and/or a map file given as ``--default-map``.

Its options are `service.settings.Settings` fields, the same ones and the same
``LODESTAR_*`` variables as ``lodestar serve`` (``LODESTAR_RATE_HZ``,
``LODESTAR_DATA_DIR``, ``LODESTAR_ZENOH_CONNECT``...); flags override them.
With ``--metrics-port P`` it serves its own Prometheus metrics (the node's,
process CPU and memory) on ``http://HOST:P/metrics``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import threading
from typing import Any

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    from service.settings import add_arguments

    p = sub.add_parser(
        "controller", help="run the Zenoh controller node alone (poses in, velocity commands out)",
        description="Run the controller node: subscribes lodestar/pose/*, lodestar/poses/*, "
        "lodestar/tracks/* and lodestar/goal/*, publishes lodestar/cmd/{robot}, lodestar/path/{robot} and "
        "lodestar/status/{robot} at a fixed rate. Runs until interrupted (or --duration). Every option "
        "also reads LODESTAR_<NAME> from the environment, as lodestar serve does; flags override it.")
    add_arguments(p, "controller")
    p.add_argument("--id", "--node-id", dest="node_id", default=None, metavar="W",
                   help="worker id: in lodestar/alive/controller/[{group}/]{id} and in every command "
                   "(default random)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_run)


def _settings(args: argparse.Namespace) -> Any:
    """`Settings` from the environment and the flags given; joins tcp/127.0.0.1:7447 if nothing says where."""
    from clients.zenoh_config import DEFAULT_ENDPOINT
    from service.settings import from_flags

    settings = from_flags(args, "controller")
    if not (settings.zenoh_connect or settings.zenoh_listen or settings.zenoh_config):
        settings = settings.model_copy(update={"zenoh_connect": [DEFAULT_ENDPOINT]})
    return settings


def _where(settings: Any) -> str:
    if settings.zenoh_connect:
        return "connected to " + ",".join(settings.zenoh_connect)
    if settings.zenoh_listen:
        return "router on " + ",".join(settings.zenoh_listen)
    return "Zenoh as in " + str(settings.zenoh_config)


def _run(args: argparse.Namespace) -> int:
    from service.metrics import serve_metrics
    from service.node import ControllerNode, NodeOptions
    from service.store import MapStore

    settings = _settings(args)
    options = dataclasses.replace(NodeOptions.from_settings(settings), node_id=args.node_id,
                                  controller=settings.local_controller)
    store = MapStore(settings.db_path)
    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = ControllerNode(settings, store, options=options)
    metrics = None
    try:
        node.start()
        if settings.metrics_port is not None:
            metrics = serve_metrics(settings.metrics_host, settings.metrics_port)
        group = f", workers group {settings.workers_group}" if settings.workers_group else ""
        print(f"lodestar controller {node.node_id}: {settings.rate_hz:g} Hz{group}, {_where(settings)}, "
              f"default map {node.default_map or '-'}"
              + (f", metrics on http://{settings.metrics_host}:{metrics.port}/metrics" if metrics else ""),
              flush=True)
        stop.wait(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        if metrics is not None:
            metrics.close()
        node.close()
        signal.signal(signal.SIGTERM, old)
        store.close()
    s = node.stats
    print(f"lodestar controller: {s.ticks} ticks, {s.missed} missed deadlines, {s.commands} commands, "
          f"{s.dropped_total()} dropped messages", flush=True)
    if len(s.tick_log) > 1:   # tick timing, for benchmarks that run the node as a process
        import numpy as np

        log_ = np.asarray(s.tick_log, dtype=float)
        gap, dur = np.diff(log_[:, 0]) * 1e3, log_[:, 1] * 1e3
        print(f"lodestar controller: tick interval p50 {np.percentile(gap, 50):.1f} p99 "
              f"{np.percentile(gap, 99):.1f} max {gap.max():.1f} ms, tick duration p50 "
              f"{np.percentile(dur, 50):.1f} p99 {np.percentile(dur, 99):.1f} max {dur.max():.1f} ms",
              flush=True)
        slow = np.argsort(dur)[::-1][:3]
        print("lodestar controller: slowest ticks " + ", ".join(
            f"{dur[k]:.0f} ms at +{log_[k, 0] - log_[0, 0]:.1f} s" for k in slow), flush=True)
    if s.predictions:
        mean_ms = s.prediction_sum_s / s.predictions * 1e3
        print(f"lodestar controller: poses predicted {mean_ms:.1f} ms ahead on average, at most "
              f"{s.prediction_max_s * 1e3:.1f} ms (latency compensation)", flush=True)
    return 0
