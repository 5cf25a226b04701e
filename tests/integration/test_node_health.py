"""The controller's health signal (issue 13, item 11): a stalled tick withdraws the liveliness token.

The tick is stalled deterministically with the node's ``tick_hook`` (it blocks
on an event the test sets); an observer session watches
``lodestar/alive/controller/*`` over Zenoh, and `/healthz` of the service that
hosts the node answers 503 while the tick stalls.
"""

from __future__ import annotations

import asyncio
import queue
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import zenoh

from clients import protocol as wire
from clients.zenoh_config import make_config

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import endpoint, start_node, wait_for  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def _stall(node) -> threading.Event:
    """Block the node's next tick until the returned event is set (bounded: 20 s at most)."""
    release = threading.Event()
    node.tick_hook = lambda: release.wait(20)
    return release


def _resume(node, release: threading.Event) -> None:
    node.tick_hook = None
    release.set()


def test_stalled_tick_withdraws_the_token_and_declares_it_again_on_recovery():
    ep = endpoint()
    node = start_node(ep, watchdog_s=0.3, node_id="watched")
    events: queue.Queue[tuple[str, str, float]] = queue.Queue()
    key = wire.alive_controller_key("watched")
    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            sub = s.liveliness().declare_subscriber(wire.ALIVE_CONTROLLER_SUB, lambda smp: events.put(
                (str(smp.kind), str(smp.key_expr), time.monotonic())), history=True)
            kind, k, _ = events.get(timeout=10)
            assert k == key and "PUT" in kind
            assert node.health()["healthy"]
            release = _stall(node)
            stalled_at = time.monotonic()
            try:
                kind, k, at = events.get(timeout=10)
                assert k == key and "DELETE" in kind
                assert at - stalled_at >= 0.3  # not before the stated limit
                h = node.health()
                assert not h["healthy"] and "has not run for more than 0.3 s" in h["reason"]
                assert h["stalls"] == 1
                alive = {str(r.ok.key_expr) for r in s.liveliness().get(wire.ALIVE_CONTROLLER_SUB, timeout=2)
                         if r.ok}
                assert key not in alive
            finally:
                _resume(node, release)
            kind, k, _ = events.get(timeout=10)
            assert k == key and "PUT" in kind
            assert wait_for(lambda: node.health()["healthy"], 5)
            ticks = node.stats.ticks
            assert wait_for(lambda: node.stats.ticks > ticks + 3, 5)
            sub.undeclare()
        assert node.stats.tick_errors == 0
    finally:
        node.close()


def test_a_tick_that_only_runs_long_is_not_a_stall():
    """The limit is on the heartbeat: a slow tick under the limit keeps the node healthy."""
    ep = endpoint()
    node = start_node(ep, watchdog_s=0.5)
    try:
        node.tick_hook = lambda: time.sleep(0.1)  # every tick overruns its 50 ms period
        ticks = node.stats.ticks
        assert wait_for(lambda: node.stats.ticks > ticks + 10, 10)
        node.tick_hook = None
        assert node.health()["healthy"] and node.health()["stalls"] == 0
        assert node.stats.missed > 0
    finally:
        node.close()


def test_healthz_answers_503_while_the_embedded_controller_stalls(tmp_path):
    from service.app import create_app
    from service.settings import Settings

    settings = Settings(data_dir=tmp_path, controller=True, zenoh_listen=[endpoint()], watchdog_s=0.3,
                        access_log=False, prepare_maps=False)
    app = create_app(settings)

    async def scenario() -> None:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://lodestar.test") as http:
                async def status() -> int:
                    return (await http.get("/healthz")).status_code

                async def until(code: int) -> bool:
                    end = time.monotonic() + 10
                    while time.monotonic() < end:
                        if await status() == code:
                            return True
                        await asyncio.sleep(0.02)
                    return False

                node = app.state.node
                r = await http.get("/healthz")
                assert r.status_code == 200, r.text
                body = r.json()
                assert body["status"] == "ok" and body["controller"] is True
                assert body["controller_health"]["healthy"] is True
                release = _stall(node)
                try:
                    assert await until(503)
                    body = (await http.get("/healthz")).json()
                    assert body["error"] == "CONTROLLER_UNHEALTHY" and body["status"] == "unhealthy"
                    assert "controller tick has not run" in body["detail"]
                    assert body["controller_health"]["healthy"] is False
                finally:
                    _resume(node, release)
                assert await until(200)

    asyncio.run(scenario())
