"""HTTP load on ``POST /plan``: throughput, latency and the service's own overhead.

Against a running ``lodestar serve`` (``--url``), or, by default, against
servers this script starts itself on a free port with a temporary data
directory: first with ``--workers 1``, then ``--workers 2``, so the table
compares the two in the same run. The 512 x 512 MovingAI map
``random512-10-0.map`` is uploaded over HTTP (multipart) and every request
plans one of its scenarios (all buckets, a fixed shuffled order).

For each number of concurrent clients (default 1, 8, 32) it reports
requests/s, the client-side latency p50/p99, the planner's own time
(``planning_time_ms`` of the answer) and the service overhead = latency minus
``planning_time_ms``: everything that is not A* (HTTP parsing, validation,
the thread hop, pruning, JSON, the TCP round trip, and any queueing when
clients outnumber cores). ``server_overhead`` is the same from the service's
own clock (its ``Server-Timing: app;dur=`` header, request received to
response head), so the client's share is left out.

On a machine shared with other work, wall-clock overhead is mostly the
scheduler's. The second table is immune to that: CPU time of the server
process(es) per request (from /proc, own servers only) against the CPU time of
`planning.plan` alone on the same requests, measured in this process.

The client is a minimal asyncio HTTP/1.1 keep-alive client (one connection per
simulated client, pre-encoded requests), so it spends a few tens of
microseconds per request rather than the hundreds a full client library
would: on a 2-core machine the client shares the cores with the server.

    lodestar bench http [--url URL] [--clients 1,8,32] [--requests 1500] [--seconds S]
                        [--workers 1,2] [--map FILE] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import numpy as np

from bench._report import add_json_argument, emit, format_table
from planning.movingai import load_scenarios

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MAP = ROOT / "tests" / "data" / "movingai" / "random512-10-0.map"


# -- a small keep-alive HTTP/1.1 client -----------------------------------------------------------

class _Conn:
    """One keep-alive connection sending pre-encoded POSTs and reading ``Content-Length`` bodies."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        sock = self.writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    async def request(self, raw: bytes) -> tuple[int, bytes, float]:
        assert self.reader is not None and self.writer is not None
        self.writer.write(raw)
        head = await self.reader.readuntil(b"\r\n\r\n")
        status = int(head[9:12])
        length = 0
        for line in head.split(b"\r\n")[1:]:
            if line[:15].lower() == b"content-length:":
                length = int(line[15:])
                break
        body = await self.reader.readexactly(length)
        k = head.lower().find(b"server-timing: app;dur=")
        server_ms = float(head[k + 23:head.index(b"\r\n", k)]) if k >= 0 else float("nan")
        return status, body, server_ms

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(Exception):
                await self.writer.wait_closed()


def _encode(host: str, body: dict, token: str | None) -> bytes:
    data = json.dumps(body, separators=(",", ":")).encode()
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    return (f"POST /plan HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n{auth}"
            f"Content-Length: {len(data)}\r\n\r\n").encode() + data


async def _load(url: str, requests: list[bytes], clients: int, *, total: int | None,
                seconds: float | None) -> dict:
    parts = urlsplit(url)
    conns = [_Conn(parts.hostname or "127.0.0.1", parts.port or 80) for _ in range(clients)]
    await asyncio.gather(*(c.open() for c in conns))
    latencies: list[float] = []
    planning: list[float] = []
    inside: list[float] = []
    errors: dict[int, int] = {}
    counter = iter(range(10**12))
    t_end = None if seconds is None else time.perf_counter() + seconds

    async def worker(conn: _Conn) -> None:
        while True:
            k = next(counter)
            if (total is not None and k >= total) or (t_end is not None and time.perf_counter() >= t_end):
                return
            raw = requests[k % len(requests)]
            t0 = time.perf_counter()
            status, body, server_ms = await conn.request(raw)
            dt = (time.perf_counter() - t0) * 1e3
            if status != 200:
                errors[status] = errors.get(status, 0) + 1
                continue
            latencies.append(dt)
            inside.append(server_ms)
            planning.append(json.loads(body)["planning_time_ms"])

    t0 = time.perf_counter()
    try:
        await asyncio.gather(*(worker(c) for c in conns))
    finally:
        wall = time.perf_counter() - t0
        await asyncio.gather(*(c.close() for c in conns))
    lat = np.asarray(latencies)
    plan = np.asarray(planning)
    over = lat - plan
    server_over = np.asarray(inside) - plan
    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if len(a) else float("nan")

    return {
        "clients": clients, "requests": len(lat), "errors": errors, "seconds": wall,
        "rps": len(lat) / wall if wall > 0 else float("nan"),
        "latency_p50_ms": pct(lat, 50), "latency_p99_ms": pct(lat, 99),
        "planning_p50_ms": pct(plan, 50), "planning_p99_ms": pct(plan, 99),
        "overhead_p50_ms": pct(over, 50), "overhead_p99_ms": pct(over, 99),
        "server_overhead_p50_ms": pct(server_over, 50), "server_overhead_p99_ms": pct(server_over, 99),
    }


# -- a server of our own ------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _server(workers: int, data_dir: str, plan_threads: int | None, access_log: bool, http: str):
    port = _free_port()
    cmd = [sys.executable, "-m", "service", "serve", "--no-controller", "--port", str(port),
           "--data-dir", data_dir, "--workers", str(workers), "--http", http]
    if plan_threads:
        cmd += ["--plan-threads", str(plan_threads)]
    if not access_log:
        cmd.append("--no-access-log")
    env = {k: v for k, v in os.environ.items() if not k.startswith("LODESTAR_")}
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        try:
            yield _wait(proc, url, log), proc.pid
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _wait(proc: subprocess.Popen, url: str, log) -> str:
    deadline = time.monotonic() + 120
    while True:
        if proc.poll() is not None:
            log.seek(0)
            raise RuntimeError(f"lodestar serve exited: {log.read().decode(errors='replace')[-2000:]}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                return url
        if time.monotonic() > deadline:
            raise RuntimeError("lodestar serve did not start within 120 s")
        time.sleep(0.2)


def _prepare(url: str, map_path: Path, token: str | None, seed: int) -> tuple[str, list[dict]]:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with httpx.Client(base_url=url, timeout=60, headers=headers) as c:
        r = c.post("/maps", files={"file": (map_path.name, map_path.read_bytes(), "text/plain")})
        r.raise_for_status()
        mid = r.json()["map_id"]
    scen = Path(str(map_path) + ".scen")
    pairs = [(s.start, s.goal) for s in load_scenarios(scen) if s.start != s.goal]
    random.Random(seed).shuffle(pairs)
    bodies = [{"map_id": mid, "start": list(s), "goal": list(g), "frame": "cell"} for s, g in pairs]
    return mid, bodies


def _run(coro):
    """Run the client on uvloop when installed (it costs the client less CPU than asyncio's loop)."""
    try:
        import uvloop
    except ImportError:  # pragma: no cover - uvloop is a dependency on POSIX
        return asyncio.run(coro)
    return uvloop.run(coro)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU [s] of process ``pid`` and its direct children (uvicorn's workers), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(entry) == pid or int(fields[1]) == pid:  # fields[1] is the parent pid
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


def _planner_cpu_ms(map_path: Path, bodies: list[dict]) -> float:
    """CPU time [ms] of `planning.plan` alone per request, measured here on the same requests."""
    from planning import load_map, plan

    grid = load_map(map_path)
    plan(grid, bodies[0]["start"], bodies[0]["goal"])
    t0 = time.thread_time()
    for b in bodies:
        plan(grid, b["start"], b["goal"], "cell", 0.0)
    return (time.thread_time() - t0) * 1e3 / len(bodies)


def _measure(url: str, bodies: list[dict], token: str | None, levels: list[int], n: int | None,
             seconds: float | None, warmup: int, pid: int | None = None) -> list[dict]:
    host = urlsplit(url).netloc
    raw = [_encode(host, b, token) for b in bodies]
    _run(_load(url, raw, max(levels), total=warmup, seconds=None))  # every worker and cache warm
    out = []
    for c in levels:
        cpu0 = _cpu_seconds(pid) if pid else 0.0
        r = _run(_load(url, raw, c, total=n, seconds=seconds))
        if pid:
            r["server_cpu_ms"] = (_cpu_seconds(pid) - cpu0) * 1e3 / max(1, r["requests"])
        out.append(r)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lodestar bench http", description=__doc__.split("\n\n")[0])
    p.add_argument("--url", help="a running lodestar serve (default: start servers here)")
    p.add_argument("--map", type=Path, default=DEFAULT_MAP, help="MovingAI .map (its .scen beside it)")
    p.add_argument("--clients", default="1,8,32", help="comma-separated concurrency levels")
    p.add_argument("--requests", type=int, default=1500, help="requests per level (ignored with --seconds)")
    p.add_argument("--seconds", type=float, help="run each level for this long instead")
    p.add_argument("--workers", default="1,2", help="worker counts to compare (own servers only)")
    p.add_argument("--plan-threads", type=int, help="planning threads per worker (server default: CPUs)")
    p.add_argument("--access-log", action="store_true", help="keep the server's per-request log on")
    p.add_argument("--http", choices=["auto", "h11", "httptools"], default="auto",
                   help="the server's HTTP parser (own servers only)")
    p.add_argument("--warmup", type=int, default=300, help="requests before measuring")
    p.add_argument("--seed", type=int, default=0)
    add_json_argument(p)
    args = p.parse_args(argv)
    levels = [int(v) for v in args.clients.split(",") if v]
    token = os.environ.get("LODESTAR_API_TOKEN") or None
    n = None if args.seconds else args.requests
    runs: list[dict] = []
    if args.url:
        _, bodies = _prepare(args.url, args.map, token, args.seed)
        for r in _measure(args.url, bodies, token, levels, n, args.seconds, args.warmup):
            runs.append({"workers": None, **r})
    else:
        token = None
        with tempfile.TemporaryDirectory(prefix="lodestar-bench-http-") as data_dir:
            for w in [int(v) for v in args.workers.split(",") if v]:
                with _server(w, data_dir, args.plan_threads, args.access_log, args.http) as (url, pid):
                    _, bodies = _prepare(url, args.map, token, args.seed)
                    for r in _measure(url, bodies, token, levels, n, args.seconds, args.warmup, pid):
                        runs.append({"workers": w, **r})
            ref = _planner_cpu_ms(args.map, bodies[:300])
            for r in runs:
                r["planner_cpu_ms"] = ref
                r["cpu_overhead_ms"] = r["server_cpu_ms"] - ref
    by = {(r["workers"], r["clients"]): r["rps"] for r in runs}
    ratios = []
    for c in levels:
        if (1, c) in by and (2, c) in by:
            ratios.append({"clients": c, "rps_1_worker": by[(1, c)], "rps_2_workers": by[(2, c)],
                           "ratio_2_vs_1": by[(2, c)] / by[(1, c)]})
    cols = ["workers", "clients", "requests", "rps", "latency_p50_ms", "latency_p99_ms", "planning_p50_ms",
            "overhead_p50_ms", "overhead_p99_ms", "server_overhead_p50_ms", "server_overhead_p99_ms"]
    table = format_table(runs, cols, title=f"POST /plan on {args.map.name}: wall-clock times [ms]")
    if any("server_cpu_ms" in r for r in runs):
        table += "\n\n" + format_table(
            runs, ["workers", "clients", "server_cpu_ms", "planner_cpu_ms", "cpu_overhead_ms"],
            title="CPU per request [ms]: whole server process(es), planning.plan alone, the difference")
    if ratios:
        table += "\n\n" + format_table(ratios, title="throughput, 2 workers against 1 (same run)")
    table += "\n\ngoals: overhead p50 <= 2 ms and p99 <= 10 ms at 8 clients; 2 workers >= 1.8 x 1 worker"
    emit({"benchmark": "http", "map": args.map.name, "runs": runs, "ratios": ratios,
          "command": "lodestar bench http " + " ".join(argv or sys.argv[1:])}, table, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
