"""``GET /healthz`` and ``GET /metrics`` (both open, even with a token)."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.metrics import REGISTRY
from service.models import HealthResponse

__all__ = ["router"]

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: answers at once, even while long plans run",
            response_model=HealthResponse)
async def healthz(request: Request):
    state = request.app.state
    return JSONResponse({"status": "ok", "version": state.version,
                         "uptime_s": round(time.monotonic() - state.started, 3),
                         "controller": getattr(state, "node", None) is not None})


@router.get("/metrics", summary="Prometheus metrics (text exposition format)", response_class=Response,
            responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}},
                             "description": "Prometheus text format"}})
async def metrics():
    return Response(generate_latest(REGISTRY), media_type=CONTENT_TYPE_LATEST)
