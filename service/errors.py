"""Error codes to HTTP statuses, and the handlers that give every error one JSON shape.

Every error body is ``{"error": CODE, "detail": "..."}`` (`ErrorBody`). The
code comes from the `planning.errors.LodestarError` raised (docs/architecture.md section 4);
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

Every error body is at most `MAX_ERROR_BYTES` (4 KiB): values quoted in a
detail go through `planning.errors.shown` where the error is raised, and
`error_response` cuts any detail that would still make the body larger.

Why these choices: a request the client can fix by changing its arguments is
400; 422 is kept for the one planner outcome where the request is valid but
has no answer; TIMEOUT is the client's own budget running out, so 408 rather
than a 5xx that load balancers would retry or alert on. Unknown routes (404)
and methods (405) keep their status with code INVALID_REQUEST.
"""

from __future__ import annotations

import json
import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from planning.errors import LodestarError, shown

__all__ = ["MAX_ERROR_BYTES", "STATUS", "ErrorBody", "BadBody", "error_body", "error_response",
           "format_errors", "install_handlers", "responses"]

#: Largest error body the service answers [bytes].
MAX_ERROR_BYTES = 4096
#: Longest detail kept whole [characters]; longer ones are cut and say by how much.
MAX_DETAIL_CHARS = 1000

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

    error: str = Field(description="error code (docs/architecture.md section 4)", examples=["MAP_NOT_FOUND"])
    detail: str = Field(description="what was wrong, naming the offending value",
                        examples=["no map with id '0123456789abcdef01234567'"])


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` entry of a route for the error statuses it can answer."""
    return {s: {"model": ErrorBody, "description": _DESCRIPTIONS[s]} for s in statuses}


class BadBody(StarletteHTTPException):
    """A request body that cannot be decoded (raised while FastAPI reads it; answered INVALID_REQUEST)."""

    def __init__(self, detail: str) -> None:
        super().__init__(400, detail)


def error_body(code: str, detail: str) -> bytes:
    """``{"error": code, "detail": detail}`` as compact JSON of at most `MAX_ERROR_BYTES` bytes.

    A detail over `MAX_DETAIL_CHARS` characters is cut and ends by saying how
    many were left out; then, should escaping still make the body too large,
    it is cut further until the body fits.

    >>> len(error_body("INVALID_MAP", "x" * 100_000))
    1062
    >>> len(error_body("INVALID_MAP", "\\x00" * 100_000)) <= MAX_ERROR_BYTES
    True
    """
    keep = MAX_DETAIL_CHARS
    text = str(detail)
    while True:
        cut = text if len(text) <= keep else f"{text[:keep]}... ({len(text) - keep} more characters)"
        body = json.dumps({"error": code, "detail": cut}, separators=(",", ":")).encode()
        if len(body) <= MAX_ERROR_BYTES:
            return body
        keep //= 2


def error_response(code: str, detail: str, status: int | None = None,
                   headers: dict[str, str] | None = None) -> Response:
    """A JSON error response (body from `error_body`); the status comes from `STATUS` unless given."""
    status = STATUS.get(code, 500) if status is None else status
    if code == "UNAUTHORIZED":
        headers = {**(headers or {}), "WWW-Authenticate": "Bearer"}
    return Response(error_body(code, detail), status_code=status, headers=headers,
                    media_type="application/json")


def format_errors(errors: list[dict[str, Any]]) -> str:
    """pydantic/FastAPI validation errors as one line: ``loc: message; ...`` (at most five).

    Location parts are bounded as `shown` bounds values (a 1 MB unknown key
    is named by its first characters).
    """
    parts = []
    for err in errors[:5]:
        loc = ".".join(p if isinstance(p, str) and len(p) <= 60 else shown(p, 60)
                       for p in err.get("loc", ()) if p != "body") or "body"
        parts.append(f"{loc}: {str(err.get('msg', 'invalid'))[:300]}")
    more = len(errors) - 5
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


async def _on_lodestar(request: Request, exc: LodestarError) -> Response:
    status = STATUS.get(exc.code, 500)
    if status >= 500:
        log.error("request failed: %s: %s", exc.code, exc.detail)
    return error_response(exc.code, exc.detail, status)


async def _on_validation(request: Request, exc: RequestValidationError) -> Response:
    return error_response("INVALID_REQUEST", format_errors(exc.errors()))


async def _on_http(request: Request, exc: StarletteHTTPException) -> Response:
    code = {401: "UNAUTHORIZED", 413: "MAP_TOO_LARGE"}.get(exc.status_code, "INVALID_REQUEST")
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return error_response(code, detail, exc.status_code, getattr(exc, "headers", None))


async def _on_unexpected(request: Request, exc: Exception) -> Response:
    log.exception("unexpected error on %s %s", request.method, request.url.path)
    return error_response("INTERNAL_ERROR", f"internal error ({type(exc).__name__}); see the service log")


def install_handlers(app: FastAPI) -> None:
    """Register the handlers that give every error the `ErrorBody` shape."""
    app.add_exception_handler(LodestarError, _on_lodestar)
    app.add_exception_handler(RequestValidationError, _on_validation)
    app.add_exception_handler(StarletteHTTPException, _on_http)
    app.add_exception_handler(Exception, _on_unexpected)
