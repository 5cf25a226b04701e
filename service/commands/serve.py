"""`lodestar serve`: the HTTP planning service (uvicorn + FastAPI) and the Zenoh controller node.

Configuration comes from ``LODESTAR_*`` environment variables (see
`service.settings.Settings`), overridden by the flags given here; it is
printed at start-up (the token only as set/unset).

With ``--workers N > 1`` uvicorn runs N worker processes, each building the
app with ``service.app:app_from_env`` from the environment this command
exports. The controller node then runs once, in this (the supervising)
process, sharing the SQLite store with the workers; the workers run without
it. With one worker the node runs inside the app's lifespan. Metrics: with
several workers prometheus-client's multiprocess mode is on
(``PROMETHEUS_MULTIPROC_DIR``, a temporary directory unless given), so one
``/metrics`` scrape of any worker returns every process's values, the
node's included (`service.metrics`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path

from planning.errors import InvalidRequest

__all__ = ["register", "settings_from_args"]


def register(sub: argparse._SubParsersAction) -> None:
    from service.settings import add_arguments

    p = sub.add_parser(
        "serve", help="run the HTTP planning service and the Zenoh controller node",
        description="Serve A* planning over HTTP (FastAPI) with an embedded SQLite map store; run the Zenoh "
                    "controller node (with an embedded router unless --connect is given). Every option also "
                    "reads LODESTAR_<NAME> from the environment (e.g. LODESTAR_DATA_DIR), the same variables "
                    "as lodestar controller; flags override them.")
    p.add_argument("--token-env", default="LODESTAR_API_TOKEN", metavar="VAR",
                   help="environment variable holding the API token (default LODESTAR_API_TOKEN); "
                        "when set, requests need 'Authorization: Bearer <token>'")
    p.add_argument("--http", choices=["auto", "h11", "httptools"], default="auto",
                   help="uvicorn's HTTP/1.1 parser (auto: httptools when installed)")
    add_arguments(p, "serve")
    p.set_defaults(func=_run)


def settings_from_args(args: argparse.Namespace):
    """`Settings` from the environment, overridden by the flags that were given."""
    from service.settings import from_flags, overrides

    given = overrides(args, "serve")
    # serve runs the controller unless told not to (create_app's own default is off)
    if "controller" not in given and "LODESTAR_CONTROLLER" not in os.environ:
        given["controller"] = True
    token = os.environ.get(args.token_env)
    if args.token_env != "LODESTAR_API_TOKEN" or token is not None:
        given["api_token"] = token or None
    return from_flags(args, "serve", **given)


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


def _multiprocess_metrics(workers: int) -> Path | None:
    """Turn on prometheus-client's multiprocess mode for ``workers > 1`` (before it is imported).

    ``PROMETHEUS_MULTIPROC_DIR`` given: emptied of old values and used; else a fresh temporary
    directory (returned, to be removed at exit). One worker: nothing to do (None).
    """
    if workers <= 1:
        return None
    if "prometheus_client" in sys.modules:  # too late for this process (its values stay its own)
        logging.getLogger("lodestar.service").warning(
            "prometheus_client was imported before multiprocess mode was set: the controller node's metrics "
            "are not in the workers' /metrics")
    given = os.environ.get("PROMETHEUS_MULTIPROC_DIR")
    if given:
        d = Path(given)
        d.mkdir(parents=True, exist_ok=True)
        for f in d.glob("*.db"):   # a previous run's values (prometheus-client: wipe between runs)
            f.unlink(missing_ok=True)
        return None
    made = Path(tempfile.mkdtemp(prefix="lodestar-metrics-"))
    os.environ["PROMETHEUS_MULTIPROC_DIR"] = str(made)
    return made


def _run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    made = _multiprocess_metrics(settings.workers)   # before uvicorn and the app import prometheus_client
    try:
        return _serve(args, settings)
    finally:
        if made is not None:
            shutil.rmtree(made, ignore_errors=True)


def _serve(args: argparse.Namespace, settings) -> int:
    import uvicorn

    from service.app import create_app
    from service.store import MapStore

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
