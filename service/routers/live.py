"""``/``: the live view page, its assets (``/live/static``), its WebSocket (``/live/ws``), ``/live/stats``.

The page (plain JavaScript and a canvas, `service/data/live/`, nothing from
outside the machine) draws the map chosen from the store (``GET /maps``,
``GET /maps/{id}/render.png``) and the fleet from the WebSocket. The socket
sends JSON text messages:

- ``hello`` once: the frame rate and the controller parameters the view uses
  (mode, ``k1``, ``b``, ``switch_radius``);
- ``trails`` once: every robot's trail so far;
- ``statics`` when a robot's pruned path or timed plan changed (or it is gone):
  ``{"robots": {id: {"map", "path", "plan"}}, "gone": [id, ...]}``;
- ``frame`` at the view's rate (`service.live_view.hub.RATE_HZ`): the compact
  snapshot of `service.live_view.state.FleetView.frame`; a slow client gets
  the newest frame when it is ready, never a queue;
- ``status`` while the view has no Zenoh session (``error`` says why).

With an API token set, the page and its assets stay open (they hold no data);
the socket and ``/live/stats`` need the token (``?token=`` on the socket: a
browser cannot set headers on a WebSocket; ``Authorization: Bearer`` on stats).
A socket refused for the token is closed with code 1008.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import threading
from pathlib import Path

import orjson
from fastapi import APIRouter, Depends, FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from service.dependencies import require_token
from service.live_view.hub import LiveView, next_frame

__all__ = ["ASSETS", "install", "live_view", "router"]

#: The page's files.
ASSETS = Path(__file__).resolve().parent.parent / "data" / "live"
#: A frame not taken by the client within this long closes its socket [s].
SEND_TIMEOUT_S = 10.0

router = APIRouter(tags=["live view"])
_start_lock = threading.Lock()


def live_view(app: FastAPI) -> LiveView:
    """The app's `LiveView`, started on first use when the lifespan did not start one."""
    with _start_lock:
        live = getattr(app.state, "live", None)
        if live is None:
            live = app.state.live = LiveView(app.state.settings).start()
        return live


@router.get("/", include_in_schema=False)
async def page() -> FileResponse:
    """The live view page."""
    return FileResponse(ASSETS / "index.html", media_type="text/html")


@router.get("/live/stats", summary="Live view counters: frames built, rate, build time, viewers, drops",
            dependencies=[Depends(require_token)])
async def stats(request: Request) -> JSONResponse:
    live = getattr(request.app.state, "live", None)
    if live is None:
        return JSONResponse({"running": False, "viewers": 0, "frames": 0})
    return JSONResponse({"running": True, **live.stats()})


def _token_ok(ws: WebSocket) -> bool:
    token = ws.app.state.settings.api_token
    if token is None:
        return True
    given = ws.query_params.get("token", "").encode("utf-8", "surrogateescape")
    return hmac.compare_digest(given, token.get_secret_value().encode("utf-8"))


async def _until_closed(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends until it disconnects."""
    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return


@router.websocket("/live/ws")
async def live_socket(ws: WebSocket) -> None:
    """Stream the fleet to one viewer (see the module docstring for the messages)."""
    if not _token_ok(ws):  # accepted, then closed: a browser sees the code and reason (a 403 shows as 1006)
        await ws.accept()
        await ws.close(code=1008, reason="missing or wrong token (give ?token=)")
        return
    live = live_view(ws.app)
    await ws.accept()
    viewer = live.attach()
    reader = asyncio.create_task(_until_closed(ws))
    p = live.params
    try:
        await ws.send_text(orjson.dumps({
            "type": "hello", "rate_hz": live.rate_hz, "mode": str(p.mode), "elliptic": live.view.elliptic,
            "anchors": live.view.anchors, "k1": p.k1, "b": p.b, "switch_radius": p.switch_radius,
            "version": ws.app.state.version}).decode())
        while not reader.done():
            waiter = asyncio.ensure_future(next_frame(live, viewer, 1.0))
            await asyncio.wait({waiter, reader}, return_when=asyncio.FIRST_COMPLETED)
            if not waiter.done():
                waiter.cancel()
                break
            pub = waiter.result()
            if pub is None:
                if live.closed:
                    break
                await ws.send_text(orjson.dumps({"type": "status", "connected": live.feed is not None,
                                                 "error": live.error}).decode())
                continue
            if viewer.trails_gen and pub.trails is not None and pub.trails_gen >= viewer.trails_gen:
                await asyncio.wait_for(ws.send_text(pub.trails), SEND_TIMEOUT_S)
                viewer.trails_gen = 0
            changes = viewer.changes(pub)
            if changes["robots"] or changes["gone"]:
                body = ",".join(f"{orjson.dumps(rid).decode()}:{js}" for rid, js in changes["robots"].items())
                await asyncio.wait_for(ws.send_text(
                    f'{{"type":"statics","robots":{{{body}}},"gone":{orjson.dumps(changes["gone"]).decode()}}}'),
                    SEND_TIMEOUT_S)
            await asyncio.wait_for(ws.send_text(pub.frame), SEND_TIMEOUT_S)
            viewer.frames += 1
    except (WebSocketDisconnect, TimeoutError, RuntimeError, OSError):
        pass  # the client went away or stopped reading: its socket closes below
    finally:
        reader.cancel()
        live.detach(viewer)
        with contextlib.suppress(Exception):
            await ws.close()


def install(app: FastAPI) -> None:
    """Add the page, its assets, the socket and the stats to ``app``."""
    app.include_router(router)
    app.mount("/live/static", StaticFiles(directory=ASSETS), name="live-static")
