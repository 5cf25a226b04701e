"""`lodestar serve`: the HTTP planning service (uvicorn + FastAPI) and the Zenoh controller node.

Configuration comes from ``LODESTAR_*`` environment variables (see
`service.settings.Settings`), overridden by the flags given here; it is
printed at start-up (the token only as set/unset).

With ``--workers N > 1`` uvicorn runs N worker processes, each building the
app with ``service.app:app_from_env`` from the environment this command
exports. The controller node then runs once, in this (the supervising)
process, sharing the SQLite store with the workers; the workers run without
it. With one worker the node runs inside the app's lifespan.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
from pathlib import Path

from planning.errors import InvalidRequest

__all__ = ["register", "settings_from_args"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve", help="run the HTTP planning service and the Zenoh controller node",
        description="Serve A* planning over HTTP (FastAPI) with an embedded SQLite map store; run the Zenoh "
                    "controller node (with an embedded router unless --connect is given). Every option also "
                    "reads LODESTAR_<NAME> from the environment (e.g. LODESTAR_DATA_DIR).")
    p.add_argument("--host", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="TCP port (default 8000)")
    p.add_argument("--data-dir", help="directory of the map store (default: the user data dir)")
    p.add_argument("--workers", type=int, help="uvicorn worker processes (default 1)")
    p.add_argument("--token-env", default="LODESTAR_API_TOKEN", metavar="VAR",
                   help="environment variable holding the API token (default LODESTAR_API_TOKEN); "
                        "when set, requests need 'Authorization: Bearer <token>'")
    p.add_argument("--max-cells", type=int, help="largest map accepted [cells]")
    p.add_argument("--max-body-bytes", type=int, help="largest request body [bytes]")
    p.add_argument("--plan-threads", type=int, help="planning threads per worker (default: CPU count)")
    p.add_argument("--no-access-log", action="store_true", help="no JSON line per request")
    p.add_argument("--http", choices=["auto", "h11", "httptools"], default="auto",
                   help="uvicorn's HTTP/1.1 parser (auto: httptools when installed)")
    z = p.add_argument_group("controller node (Zenoh)")
    z.add_argument("--no-controller", action="store_true", help="serve HTTP only, no controller node")
    z.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    z.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="join the Zenoh network at ENDPOINT (repeatable) instead of an embedded router")
    z.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 configuration file")
    z.add_argument("--rate", type=float, metavar="HZ", help="controller rate [Hz] (default 20)")
    z.add_argument("--default-map", metavar="MAP_ID_OR_FILE", help="map the controller uses by default")
    z.add_argument("--record", metavar="FILE.mcap", help="record the controller's Zenoh topics as MCAP for "
                   "Foxglove until the service stops (LODESTAR_RECORD)")
    z.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve the controller's topics live to Foxglove on 127.0.0.1:PORT (default 8765; "
                   "LODESTAR_FOXGLOVE)")
    z.add_argument("--ros2", action="store_true", default=None,
                   help="the controller also speaks ROS 2 messages (zenoh-bridge-ros2dds keys {robot}/odom, "
                   "goal_pose in, cmd_vel, plan out; LODESTAR_ROS2; docs/foxglove-and-ros2.md)")
    p.set_defaults(func=_run)


def settings_from_args(args: argparse.Namespace):
    """`Settings` from the environment, overridden by the flags that were given."""
    from service.settings import Settings

    flags = {
        "host": args.host, "port": args.port, "data_dir": args.data_dir, "workers": args.workers,
        "max_cells": args.max_cells, "max_body_bytes": args.max_body_bytes, "plan_threads": args.plan_threads,
        "zenoh_listen": args.listen, "zenoh_connect": args.connect, "zenoh_config": args.zenoh_config,
        "rate_hz": args.rate, "default_map": args.default_map, "ros2": args.ros2,
        "record": args.record, "foxglove": args.foxglove,
    }
    overrides = {k: v for k, v in flags.items() if v is not None}
    if args.no_access_log:
        overrides["access_log"] = False
    # serve runs the controller unless told not to (create_app's own default is off)
    if args.no_controller:
        overrides["controller"] = False
    elif "LODESTAR_CONTROLLER" not in os.environ:
        overrides["controller"] = True
    token = os.environ.get(args.token_env)
    if args.token_env != "LODESTAR_API_TOKEN" or token is not None:
        overrides["api_token"] = token or None
    return Settings(**overrides)


def _export(settings) -> None:
    """Put ``settings`` into ``LODESTAR_*`` variables for the worker processes (controller off there)."""
    for name, value in settings.model_dump(mode="json").items():
        key = f"LODESTAR_{name.upper()}"
        if name == "api_token":
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = settings.api_token.get_secret_value()
            continue
        if value is None:
            os.environ.pop(key, None)
        elif isinstance(value, list | dict):
            os.environ[key] = json.dumps(value)
        else:
            os.environ[key] = str(value).lower() if isinstance(value, bool) else str(value)
    os.environ["LODESTAR_CONTROLLER"] = "false"


def _run(args: argparse.Namespace) -> int:
    import uvicorn

    from service.app import create_app
    from service.store import MapStore

    settings = settings_from_args(args)
    if settings.record and not Path(settings.record).resolve().parent.is_dir():
        raise InvalidRequest(f"--record: directory {str(Path(settings.record).parent)!r} does not exist")
    if (settings.record or settings.foxglove is not None) and not settings.controller:
        raise InvalidRequest("--record and --foxglove record the controller node's topics: not with "
                             "--no-controller (record with lodestar fleet --record instead)")
    for name in ("lodestar.access", "lodestar.service"):
        logging.getLogger(name).setLevel(logging.INFO)
    # Open the store once here: a data directory that cannot be created or written (read-only
    # filesystem, a file in the way) ends as one line and exit 2 (StoreError, see service.cli), before
    # uvicorn, which would print the lifespan's traceback instead.
    MapStore(settings.db_path, reserve_bytes=0).close()
    print(f"lodestar serve: {settings.summary()}", file=sys.stderr, flush=True)
    common = dict(host=settings.host, port=settings.port, access_log=False, log_level="info",
                  timeout_graceful_shutdown=5, http=args.http)
    if settings.workers == 1:
        uvicorn.run(create_app(settings), **common)
        return 0
    _export(settings)
    node = store = None
    recording = contextlib.ExitStack()
    try:
        if settings.controller:
            from service.node import ControllerNode

            store = MapStore(settings.db_path, cache_size=settings.map_cache_size,
                             cache_bytes=settings.map_cache_bytes)
            node = ControllerNode(settings, store)
            node.start()
            from clients.recording.live import node_recording

            recording.enter_context(node_recording(node, store, settings))
        uvicorn.run("service.app:app_from_env", factory=True, workers=settings.workers, **common)
    finally:
        recording.close()
        if node is not None:
            node.close()
        if store is not None:
            store.close()
    return 0
