"""Helpers shared by the service tests (a module of its own name, so imports never pick another conftest)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import httpx

from service.app import create_app
from service.settings import Settings

DATA = Path(__file__).resolve().parents[1] / "data" / "movingai"

#: 4 x 3 cells at 0.5 m: a wall in the middle row (cells (1, 1) and (2, 1)).
SMALL_MAP = {"resolution": 0.5, "origin": [0.0, 0.0], "rows": ["....", ".@@.", "...."]}

#: Two rooms split by a wall: (0, 0) cannot reach (4, 0).
SPLIT_MAP = {"resolution": 1.0, "origin": [0.0, 0.0], "rows": ["..@..", "..@..", "..@.."]}


@contextlib.asynccontextmanager
async def running(settings: Settings, **client_kw) -> AsyncIterator[httpx.AsyncClient]:
    """An httpx client on the app over ASGITransport, with the app's lifespan running around it."""
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://lodestar.test", **client_kw) as c:
            c.app = app  # type: ignore[attr-defined]
            yield c


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A `lodestar serve` subprocess (HTTP only) on a free port."""

    def __init__(self, data_dir: Path, *extra: str, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        cmd = [sys.executable, "-m", "service", "serve", "--no-controller", "--port", str(self.port),
               "--data-dir", str(data_dir), "--plan-threads", "2", *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env={**os.environ, **(env or {})})

    def wait_ready(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"lodestar serve exited with {self.proc.returncode}:\n{self.output()}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"lodestar serve did not become ready:\n{self.output()}")

    def output(self) -> str:
        if self.proc.poll() is None:
            return ""
        return self.proc.stdout.read() if self.proc.stdout else ""

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


def serpentine(width: int = 300, height: int = 301) -> dict:
    """A JSON map whose only corridor zig-zags through every row (hundreds of A* expansions)."""
    rows = []
    for j in range(height):
        if j % 2 == 0:
            rows.append("." * width)
        else:
            gap = width - 1 if (j // 2) % 2 == 0 else 0
            rows.append("".join("." if i == gap else "@" for i in range(width)))
    return {"resolution": 1.0, "origin": [0.0, 0.0], "rows": rows}
