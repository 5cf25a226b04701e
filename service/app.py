"""The FastAPI application: `create_app(settings)` builds it, its lifespan opens what it needs.

Start-up (lifespan): open the SQLite map store in ``settings.data_dir``, start
the planning thread pool, warm up the numba kernels (so the first request
does not pay for compilation), and, when ``settings.controller`` is set, start
the Zenoh controller node. Shutdown closes them in reverse order.

``uvicorn --factory service.app:app_from_env`` builds the app from
``LODESTAR_*`` variables: that is how ``lodestar serve --workers N`` starts
each worker process.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from importlib import metadata

import numpy as np
import orjson
from fastapi import Depends, FastAPI
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.dependencies import require_token
from service.errors import install_handlers
from service.metrics import MAP_CACHE, MAPS_STORED, REQUEST_LATENCY, REQUESTS
from service.routers import docs, health, live, maps, paths, plan
from service.settings import Settings, get_settings
from service.store import MapStore

__all__ = ["app_from_env", "create_app"]

log = logging.getLogger("lodestar.service")
access_log = logging.getLogger("lodestar.access")


def _version() -> str:
    try:
        return metadata.version("lodestar")
    except metadata.PackageNotFoundError:  # pragma: no cover - not installed
        return "0+unknown"


def _warm_up() -> None:
    """Compile (or load from numba's cache) the A* and pruning kernels once, before the first request."""
    import planning.astar as astar

    warmup = getattr(astar, "warmup", None)
    if warmup is not None:
        warmup()
        return
    from planning import OccupancyGrid
    from planning import plan as plan_fn
    from planning import prune as prune_fn

    grid = OccupancyGrid(np.zeros((3, 3), bool))
    prune_fn(grid, plan_fn(grid, (0, 0), (2, 1)).path)


class _BodyTooLarge(StarletteHTTPException):
    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body exceeds the limit of {limit} bytes")


class RequestMiddleware:
    """Body-size limit, per-request metrics, a ``Server-Timing`` header and one log line per request.

    A pure ASGI middleware (no ``BaseHTTPMiddleware``), so it adds microseconds,
    not a task per request. A declared ``Content-Length`` over the limit is
    refused before any byte of the body is read; a chunked body is cut off as
    soon as it passes the limit.
    """

    def __init__(self, app: ASGIApp, *, max_body_bytes: int, log_requests: bool) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.log_requests = log_requests
        self._children: dict[tuple[str, str, int], tuple] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 500
        limit = self.max_body_bytes
        error_code: list[str] = []

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                # W3C Server-Timing: time inside the service up to the response head [ms]
                elapsed = f"app;dur={(time.perf_counter() - t0) * 1e3:.3f}".encode()
                message["headers"] = [*message.get("headers", ()), (b"server-timing", elapsed)]
            elif message["type"] == "http.response.body" and status >= 400 and not error_code:
                body = message.get("body", b"")
                if body.startswith(b'{"error":'):
                    error_code.append(body[10:body.find(b'"', 10)].decode("ascii", "replace"))
            await send(message)

        declared = None
        for key, value in scope["headers"]:
            if key == b"content-length":
                declared = value
                break
        try:
            if declared is not None and (not declared.isdigit() or int(declared) > limit):
                await self._refuse(send_wrapper, declared)
            else:
                received = 0

                async def receive_wrapper() -> Message:
                    nonlocal received
                    message = await receive()
                    if message["type"] == "http.request":
                        received += len(message.get("body", b""))
                        if received > limit:
                            raise _BodyTooLarge(limit)
                    return message

                await self.app(scope, receive_wrapper, send_wrapper)
        finally:
            dt = time.perf_counter() - t0
            route = scope.get("route")
            endpoint = getattr(route, "path", None) or "unmatched"
            key = (endpoint, scope["method"], status)
            children = self._children.get(key)
            if children is None:  # one labels() lookup per route, method and status, not per request
                children = (REQUESTS.labels(endpoint, scope["method"], str(status)),
                            REQUEST_LATENCY.labels(endpoint))
                if len(self._children) < 1024:  # bounded, whatever methods clients make up
                    self._children[key] = children
            children[0].inc()
            children[1].observe(dt)
            if self.log_requests and access_log.isEnabledFor(logging.INFO):
                client = scope.get("client")
                access_log.info(orjson.dumps({
                    "event": "request", "method": scope["method"], "path": scope["path"],
                    "endpoint": endpoint, "status": status, "ms": round(dt * 1e3, 3),
                    "client": f"{client[0]}:{client[1]}" if client else None,
                    **({"error": error_code[0]} if error_code else {}),
                }).decode())

    async def _refuse(self, send: Send, declared: bytes) -> None:
        if declared.isdigit():
            detail = f"request body of {int(declared)} bytes exceeds the limit of {self.max_body_bytes} bytes"
            status, code = 413, "MAP_TOO_LARGE"
        else:
            detail, status, code = "Content-Length is not a number", 400, "INVALID_REQUEST"
        body = orjson.dumps({"error": code, "detail": detail})
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the Lodestar HTTP service.

    Parameters
    ----------
    settings : Settings, optional
        Configuration; by default read from ``LODESTAR_*`` variables. Its
        ``controller`` field (default False here; ``lodestar serve`` turns it
        on) starts the Zenoh controller node in the lifespan.

    Returns
    -------
    FastAPI
        The app; ``app.state`` holds ``settings``, and while the lifespan runs
        ``store`` (`MapStore`), ``executor`` (planning threads) and ``node``
        (the controller node or None).
    """
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = MapStore(settings.db_path, cache_size=settings.map_cache_size,
                         cache_bytes=settings.map_cache_bytes,
                         on_cache=lambda result: MAP_CACHE.labels(result).inc(),
                         prepare=settings.prepare_maps)
        executor = ThreadPoolExecutor(settings.plan_threads, thread_name_prefix="lodestar-plan")
        node = None
        recording = contextlib.ExitStack()   # --record / --foxglove (clients.recording.live)
        try:
            MAPS_STORED.set_function(store.count)
            _warm_up()
            app.state.store, app.state.executor, app.state.node = store, executor, None
            # --- controller node hook (service/node.py belongs to the controller helper) ---
            # The node shares this process's map store; it is started last and closed first.
            if settings.controller:
                from service.node import ControllerNode

                node = ControllerNode(settings, store)
                node.start()
                app.state.node = node
                from clients.recording.live import node_recording

                recording.enter_context(node_recording(node, store, settings))
            # ---------------------------------------------------------------------------------
            # The live view (service/live_view) joins the Zenoh network this service runs or was told
            # of; without one it starts at its first viewer (service.routers.live.live_view).
            app.state.live = None
            if settings.controller or settings.zenoh_connect:
                from service.live_view import LiveView

                app.state.live = LiveView(settings).start()
            log.info("lodestar service ready: %s", settings.summary())
            yield
        finally:
            if getattr(app.state, "live", None) is not None:
                app.state.live.close()
                app.state.live = None
            recording.close()
            if node is not None:
                node.close()
            executor.shutdown(wait=False, cancel_futures=True)
            store.close()

    app = FastAPI(
        title="Lodestar",
        version=_version(),
        summary="Global path planning for robot fleets: A* with line-of-sight pruning on occupancy grids.",
        description=(
            "Maps are stored content-addressed (uploading the same map twice gives the same `map_id`). "
            "Cell points are (i, j) = (column, row); world points are (x, y) in metres. Every error is "
            '`{"error": CODE, "detail": "..."}`. With `LODESTAR_API_TOKEN` set, every endpoint except '
            "`/healthz` and `/metrics` needs `Authorization: Bearer <token>`."
        ),
        lifespan=lifespan,
        docs_url=None,  # FastAPI's pages load their assets from CDNs: service.routers.docs serves them
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.version = app.version
    app.state.started = time.monotonic()
    app.state.node = None
    app.state.live = None
    install_handlers(app)
    # The token check is part of the routes only when there is a token: without one the service
    # neither pays for it per request nor documents credentials it does not ask for.
    guard = [Depends(require_token)] if settings.api_token is not None else []
    for module in (maps, plan, paths):
        app.include_router(module.router, dependencies=guard)
    app.include_router(health.router)
    docs.install(app)
    live.install(app)
    app.add_middleware(RequestMiddleware, max_body_bytes=settings.max_body_bytes,
                       log_requests=settings.access_log)
    if settings.api_token is None:
        _document_without_auth(app)
    return app


def _document_without_auth(app: FastAPI) -> None:
    """Drop the documented 401 answers from the OpenAPI document of a service without a token.

    The schema then says what the service does: no operation asks for credentials.
    """
    build = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = build()
            for item in schema.get("paths", {}).values():
                for op in item.values():
                    if isinstance(op, dict):
                        op.pop("security", None)
                        op.get("responses", {}).pop("401", None)
            schema.get("components", {}).pop("securitySchemes", None)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def app_from_env() -> FastAPI:
    """The app configured from ``LODESTAR_*`` variables (the uvicorn factory of worker processes).

    A worker process starts with bare logging: give it the CLI's format and the
    service's INFO lines, as ``lodestar serve`` does for a single process.
    """
    settings = get_settings()
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        for name in ("lodestar.access", "lodestar.service"):
            logging.getLogger(name).setLevel(logging.INFO)
    return create_app(settings)
