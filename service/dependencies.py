"""Shared dependencies of the routers: settings, store, planning executor, token check, body parsing."""

from __future__ import annotations

import asyncio
import hmac
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Annotated, Any, TypeVar

import orjson
from fastapi import Depends, Request, Security
from fastapi.responses import Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from planning.errors import InvalidRequest, Unauthorized
from planning.parsers import parse_json
from service.errors import BadBody
from service.settings import Settings
from service.store import MapStore

__all__ = [
    "BoundedJSONRoute",
    "SettingsDep",
    "StoreDep",
    "get_settings",
    "get_store",
    "json_bytes",
    "json_response",
    "require_token",
    "run_blocking",
]

T = TypeVar("T")

_bearer = HTTPBearer(
    auto_error=False,
    description="Needed when the service runs with LODESTAR_API_TOKEN set: `Authorization: Bearer <token>`.",
)


# async (not def): FastAPI runs sync dependencies in its thread pool, a thread hop per request each
async def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    return request.app.state.settings


async def get_store(request: Request) -> MapStore:
    """The map store opened by the app's lifespan."""
    return request.app.state.store


async def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
) -> None:
    """Check the Bearer token in constant time when the service has one; raise `Unauthorized`."""
    token = request.app.state.settings.api_token
    if token is None:
        return
    given = b"" if credentials is None else credentials.credentials.encode("utf-8", "surrogateescape")
    if not hmac.compare_digest(given, token.get_secret_value().encode("utf-8")):
        raise Unauthorized("missing or wrong Bearer token in the Authorization header")


class _BoundedJSONRequest(Request):
    """A request whose JSON body is decoded by `planning.maps.parse_json` (bounded, every failure named)."""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            try:
                self._json = parse_json(await self.body(), source="request body", error=InvalidRequest)
            except InvalidRequest as exc:
                # FastAPI turns anything but an HTTPException raised here into a bare "error parsing the body"
                raise BadBody(exc.detail) from exc
        return self._json


class BoundedJSONRoute(APIRoute):
    """The route class of every router with a JSON body: huge numbers, NaN and deep nesting are 400s.

    FastAPI's own decoding (`json.loads`) answers 500-free but says only
    "There was an error parsing the body" for an integer of 5000 digits or a
    body nested 100 000 deep; this one says which.
    """

    def get_route_handler(self) -> Callable[[Request], Any]:
        handler = super().get_route_handler()

        async def bounded(request: Request) -> Response:
            return await handler(_BoundedJSONRequest(request.scope, request.receive))

        return bounded


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[MapStore, Depends(get_store)]


async def run_blocking(request: Request, fn: Callable[..., T], *args: Any) -> T:
    """Run ``fn(*args)`` in the app's planning thread pool, off the event loop.

    The numba kernels release the GIL (``nogil=True``), so plans on several
    threads run in parallel while the loop keeps answering ``/healthz``.
    """
    executor: Executor = request.app.state.executor
    return await asyncio.get_running_loop().run_in_executor(executor, fn, *args)


def json_bytes(body: object) -> bytes:
    """Compact JSON by orjson (numpy arrays natively), encoded in the planning thread, off the event loop.

    orjson writes NaN and inf as ``null``: the routes check that their floats
    are finite before (`service.routers._grids.finite`, ``to_frame``).
    """
    return orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)


def json_response(content: bytes, status_code: int = 200) -> Response:
    """A response for bytes from `json_bytes`."""
    return Response(content, status_code=status_code, media_type="application/json")
