"""Fixtures of the service tests: an app on a tmp data dir, an httpx client with its lifespan running,
and a `lodestar serve` subprocess on a free port."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import httpx
import pytest
from _svc import Server, running

from service.settings import Settings


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", controller=False, plan_threads=4, access_log=False,
                    api_token=None)


@pytest.fixture
async def api(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    async with running(settings) as client:
        yield client


@pytest.fixture
def serve(tmp_path: Path) -> Iterator:
    """Factory of `Server` processes; every one is stopped at the end of the test."""
    started: list[Server] = []

    def start(*extra: str, data_dir: Path | None = None, env: dict[str, str] | None = None) -> Server:
        s = Server(data_dir or tmp_path / "serve-data", *extra, env=env)
        started.append(s)
        s.wait_ready()
        return s

    yield start
    for s in started:
        s.stop()
