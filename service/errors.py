"""Error codes to HTTP statuses, and the handlers that give every error one JSON shape.

Every error body is ``{"error": CODE, "detail": "..."}`` (`ErrorBody`). The
code comes from the `planning.errors.LodestarError` raised (DESIGN section 4);
its HTTP status from `STATUS`, the one table of this mapping:

==================  ======  ====================================================
code                status  when
==================  ======  ====================================================
INVALID_REQUEST     400     malformed JSON, schema violations (FastAPI's own
                            validation errors, re-shaped), bad query values
INVALID_MAP         400     the map cannot be parsed (the loader's message)
START_OUTSIDE_MAP   400     start not on the grid
GOAL_OUTSIDE_MAP    400     goal not on the grid
START_OCCUPIED      400     start cell blocked (after inflation by robot_radius)
GOAL_OCCUPIED       400     goal cell blocked (after inflation by robot_radius)
UNAUTHORIZED        401     token configured and the Bearer token missing/wrong
MAP_NOT_FOUND       404     no stored map with that id
TIMEOUT             408     the plan exceeded the request's timeout_ms
MAP_TOO_LARGE       413     more cells than max_cells, or a body over max_body_bytes
NO_VALID_PATH       422     start and goal valid but not connected
STORE_ERROR         503     the SQLite store cannot be used
INTERNAL_ERROR      500     a bug; the detail names the exception type only
==================  ======  ====================================================

Why these choices: a request the client can fix by changing its arguments is
400; 422 is kept for the one planner outcome where the request is valid but
has no answer; TIMEOUT is the client's own budget running out, so 408 rather
than a 5xx that load balancers would retry or alert on. Unknown routes (404)
and methods (405) keep their status with code INVALID_REQUEST.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from planning.errors import LodestarError

__all__ = ["STATUS", "ErrorBody", "error_response", "format_errors", "install_handlers", "responses"]

log = logging.getLogger("lodestar.service")

STATUS: dict[str, int] = {
    "INVALID_REQUEST": 400,
    "INVALID_MAP": 400,
    "START_OUTSIDE_MAP": 400,
    "GOAL_OUTSIDE_MAP": 400,
    "START_OCCUPIED": 400,
    "GOAL_OCCUPIED": 400,
    "UNAUTHORIZED": 401,
    "MAP_NOT_FOUND": 404,
    "TIMEOUT": 408,
    "MAP_TOO_LARGE": 413,
    "NO_VALID_PATH": 422,
    "INTERNAL_ERROR": 500,
    "STORE_ERROR": 503,
}

_DESCRIPTIONS = {
    400: "INVALID_REQUEST, INVALID_MAP, START_OUTSIDE_MAP, GOAL_OUTSIDE_MAP, START_OCCUPIED or GOAL_OCCUPIED",
    401: "UNAUTHORIZED: the service has a token and the request's Bearer token is missing or wrong",
    404: "MAP_NOT_FOUND",
    408: "TIMEOUT: planning exceeded timeout_ms",
    413: "MAP_TOO_LARGE: too many cells or too large a body",
    415: "INVALID_REQUEST: unsupported Content-Type",
    422: "NO_VALID_PATH: start and goal are not connected",
    503: "STORE_ERROR: the map store cannot be used",
}


class ErrorBody(BaseModel):
    """The body of every error response."""

    error: str = Field(description="error code (DESIGN section 4)", examples=["MAP_NOT_FOUND"])
    detail: str = Field(description="what was wrong, naming the offending value",
                        examples=["no map with id '0123456789abcdef01234567'"])


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` entry of a route for the error statuses it can answer."""
    return {s: {"model": ErrorBody, "description": _DESCRIPTIONS[s]} for s in statuses}


def error_response(code: str, detail: str, status: int | None = None,
                   headers: dict[str, str] | None = None) -> JSONResponse:
    """A JSON error response; the status comes from `STATUS` unless given."""
    status = STATUS.get(code, 500) if status is None else status
    if code == "UNAUTHORIZED":
        headers = {**(headers or {}), "WWW-Authenticate": "Bearer"}
    return JSONResponse({"error": code, "detail": detail}, status_code=status, headers=headers)


def format_errors(errors: list[dict[str, Any]]) -> str:
    """pydantic/FastAPI validation errors as one line: ``loc: message; ...`` (at most five)."""
    parts = []
    for err in errors[:5]:
        loc = ".".join(str(p) for p in err.get("loc", ()) if p != "body") or "body"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    more = len(errors) - 5
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


async def _on_lodestar(request: Request, exc: LodestarError) -> JSONResponse:
    status = STATUS.get(exc.code, 500)
    if status >= 500:
        log.error("request failed: %s: %s", exc.code, exc.detail)
    return error_response(exc.code, exc.detail, status)


async def _on_validation(request: Request, exc: RequestValidationError) -> JSONResponse:
    return error_response("INVALID_REQUEST", format_errors(exc.errors()))


async def _on_http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    code = {401: "UNAUTHORIZED", 413: "MAP_TOO_LARGE"}.get(exc.status_code, "INVALID_REQUEST")
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return error_response(code, detail, exc.status_code, getattr(exc, "headers", None))


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unexpected error on %s %s", request.method, request.url.path)
    return error_response("INTERNAL_ERROR", f"internal error ({type(exc).__name__}); see the service log")


def install_handlers(app: FastAPI) -> None:
    """Register the handlers that give every error the `ErrorBody` shape."""
    app.add_exception_handler(LodestarError, _on_lodestar)
    app.add_exception_handler(RequestValidationError, _on_validation)
    app.add_exception_handler(StarletteHTTPException, _on_http)
    app.add_exception_handler(Exception, _on_unexpected)
