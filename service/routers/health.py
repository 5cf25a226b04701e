"""``GET /healthz`` and ``GET /metrics`` (both open, even with a token).

``/healthz`` answers 200 while the service, and the controller node it hosts
(if any), are healthy; 503 with ``{"error": "CONTROLLER_UNHEALTHY", "detail":
why, ...}`` while the node's tick has stalled (its watchdog withdrew the
liveliness token, `service.watchdog`) or the node is not running.
"""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.metrics import REGISTRY
from service.models import HealthResponse

__all__ = ["router"]

router = APIRouter(tags=["health"])

_UNHEALTHY = {503: {"description": "the embedded controller node is unhealthy (tick stalled, or stopped)",
                    "content": {"application/json": {"example": {
                        "error": "CONTROLLER_UNHEALTHY",
                        "detail": "controller tick has not run for more than 1 s (last tick 1.23 s ago)",
                        "status": "unhealthy"}}}}}


@router.get("/healthz", summary="Health: answers at once, even while long plans run; 503 if the controller "
            "node has stalled", response_model=HealthResponse, responses=_UNHEALTHY)
async def healthz(request: Request):
    state = request.app.state
    node = getattr(state, "node", None)
    body = {"status": "ok", "version": state.version, "uptime_s": round(time.monotonic() - state.started, 3),
            "controller": node is not None}
    if node is None:
        return JSONResponse(body)
    health = node.health()
    body["controller_health"] = health
    if health["healthy"]:
        return JSONResponse(body)
    return JSONResponse({"error": "CONTROLLER_UNHEALTHY", "detail": health["reason"], **body,
                         "status": "unhealthy"}, status_code=503)


@router.get("/metrics", summary="Prometheus metrics (text exposition format)", response_class=Response,
            responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}},
                             "description": "Prometheus text format"}})
async def metrics():
    return Response(generate_latest(REGISTRY), media_type=CONTENT_TYPE_LATEST)
