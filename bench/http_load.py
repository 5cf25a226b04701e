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

The third table puts the service beside a peer in the same run: a bare
FastAPI app (`bare_app`: one ``POST /plan`` route that decodes the JSON body
and answers pre-encoded bytes, the very body our service gave to the same
request) on the same server stack (uvicorn, one worker, the same loop and
HTTP parser). Both serve the same requests in alternating rounds; for each,
the server process's CPU per request (from /proc) is read, and the planner's
own CPU (A* + pruning, `planning.plan` + `planning.prune`, as the service
reports it per answer in ``Server-Timing: planner-cpu``, its thread's CPU
clock) is subtracted from ours; ``planner_cpu_here_ms`` is the same work
timed in this process, a cross-check. Two maps: den312d
(short paths, all scenarios) and maze512-1-0 restricted to optimal lengths of
1000-1500 cells (long answers). Goal: ours outside the planner at most 1.2 x
the bare app's CPU per request.

The client is a minimal asyncio HTTP/1.1 keep-alive client (one connection per
simulated client, pre-encoded requests), so it spends a few tens of
microseconds per request rather than the hundreds a full client library
would: on a 2-core machine the client shares the cores with the server.

    lodestar bench http [--url URL] [--clients 1,8,32] [--requests 1500] [--seconds S]
                        [--workers 1,2] [--map FILE] [--peer-maps short,long] [--peer-rounds 3]
                        [--peer-clients 8] [--json [PATH]]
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
from typing import Annotated
from urllib.parse import urlsplit

import httpx
import numpy as np
from fastapi import FastAPI, Header, Request
from fastapi.responses import Response
from pydantic import BaseModel

from bench._report import add_json_argument, emit, format_table
from clients.procs import stop_child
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
        #: Sum of the server's ``Server-Timing: planner-cpu`` [ms] over this connection's answers.
        self.planner_cpu_ms = 0.0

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
        low = head.lower()
        k = low.find(b"server-timing: app;dur=")
        server_ms = float(head[k + 23:head.index(b"\r\n", k)]) if k >= 0 else float("nan")
        k = low.find(b"planner-cpu;dur=")
        self.planner_cpu_ms += float(head[k + 16:head.index(b"\r\n", k)]) if k >= 0 else 0.0
        return status, body, server_ms

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(Exception):
                await self.writer.wait_closed()


def _encode(host: str, body: dict, token: str | None, index: int | None = None) -> bytes:
    data = json.dumps(body, separators=(",", ":")).encode()
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    tag = f"X-Bench-Index: {index}\r\n" if index is not None else ""
    return (f"POST /plan HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n{auth}{tag}"
            f"Content-Length: {len(data)}\r\n\r\n").encode() + data


async def _load(url: str, requests: list[bytes], clients: int, *, total: int | None,
                seconds: float | None, keep: dict[int, bytes] | None = None) -> dict:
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
            if keep is not None:
                keep[k % len(requests)] = body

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
        "server_planner_cpu_ms": sum(c.planner_cpu_ms for c in conns) / max(1, len(lat)),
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
            stop_child(proc, timeout_s=20)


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


# -- the peer: a bare FastAPI app on the same stack -------------------------------------------------

#: Environment variable naming the file of answers `bare_app` serves (a JSON list of strings).
BODIES_ENV = "LODESTAR_BENCH_BODIES"
#: Environment variable choosing the peer's kind: "idiomatic" or "minimal".
BARE_ENV = "LODESTAR_BENCH_BARE"
#: The peers, in the order of the table.
BARE_KINDS = ("idiomatic", "minimal")


class _BareRequest(BaseModel):
    """The idiomatic peer's request model: the fields the benchmark sends, plainly typed."""

    map_id: str
    start: list[float]
    goal: list[float]
    frame: str = "cell"


def bare_app():
    """The peer: a FastAPI app whose ``POST /plan`` answers the k-th body of a file, for ``X-Bench-Index: k``.

    The file, named by ``$LODESTAR_BENCH_BODIES`` (a JSON list of strings),
    holds the bodies our service answered to the same requests, so both
    servers write the same bytes. ``$LODESTAR_BENCH_BARE`` chooses the peer:

    - ``idiomatic`` (default): the endpoint as a FastAPI user writes it, a
      pydantic model as the body parameter and a dict returned (FastAPI
      encodes it: ``jsonable_encoder``, then ``JSONResponse``);
    - ``minimal``: the body decoded with ``await request.json()`` and the
      stored bytes returned as they are: what FastAPI + uvicorn cost at least.

    No middleware, no metrics, no thread hop. Started by
    ``uvicorn --factory bench.http_load:bare_app``.
    """
    with open(os.environ[BODIES_ENV], "rb") as f:
        texts = json.load(f)
    app = FastAPI()
    if os.environ.get(BARE_ENV, "idiomatic") == "minimal":
        bodies = [b.encode() for b in texts]

        @app.post("/plan")
        async def plan_minimal(request: Request) -> Response:
            await request.json()
            return Response(bodies[int(request.headers["x-bench-index"])], media_type="application/json")
    else:
        answers = [json.loads(b) for b in texts]

        @app.post("/plan")
        async def plan_idiomatic(req: _BareRequest, x_bench_index: Annotated[int, Header()]):
            return answers[x_bench_index]

    @app.get("/healthz")
    async def healthz() -> Response:
        return Response(b'{"status":"ok"}', media_type="application/json")

    return app


@contextlib.contextmanager
def _bare_server(bodies_file: str, http: str, kind: str):
    env = {**os.environ, BODIES_ENV: bodies_file, BARE_ENV: kind}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    for attempt in range(3):  # a free port can be taken by another process before uvicorn binds it
        port = _free_port()
        cmd = [sys.executable, "-m", "uvicorn", "--factory", "bench.http_load:bare_app", "--host",
               "127.0.0.1", "--port", str(port), "--workers", "1", "--http", http, "--no-access-log",
               "--log-level", "warning", "--timeout-graceful-shutdown", "5"]
        with tempfile.TemporaryFile() as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
            try:
                try:
                    url = _wait(proc, f"http://127.0.0.1:{port}", log)
                except RuntimeError as exc:
                    if "address already in use" in str(exc) and attempt < 2:
                        continue
                    raise
                yield url, proc.pid
                return
            finally:
                stop_child(proc, timeout_s=20)


#: The peer comparison's maps: label, map file, least and greatest optimal length [cells] of the scenarios,
#: and a divisor of ``--peer-requests`` (a long answer costs the idiomatic peer ~7 ms of CPU).
PEER_MAPS = {
    "short": ("den312d", ROOT / "tests" / "data" / "movingai" / "den312d.map", 0.0, float("inf"), 1),
    "long": ("maze512-1-0, 1000-1500 cells", ROOT / "tests" / "data" / "movingai" / "maze512-1-0.map",
             1000.0, 1500.0, 4),
}


_GRIDS: dict[Path, object] = {}


def _astar_cpu_ms(map_path: Path, bodies: list[dict]) -> float:
    """CPU [ms] per request of the "astar" planner alone (`planning.plan` then `planning.prune`), here."""
    from planning import load_map, plan, prune

    grid = _GRIDS.get(map_path)
    if grid is None:
        grid = _GRIDS[map_path] = load_map(map_path)
        prune(grid, plan(grid, bodies[0]["start"], bodies[0]["goal"]).path)
    t0 = time.thread_time()
    for b in bodies:
        prune(grid, plan(grid, b["start"], b["goal"], "cell", 0.0).path, 0.0)
    return (time.thread_time() - t0) * 1e3 / len(bodies)


def _peer(key: str, *, n: int, rounds: int, clients: int, warmup: int, seed: int, http: str,
          plan_threads: int | None) -> dict:
    """Ours against `bare_app` on one map of `PEER_MAPS`: CPU per request, alternating rounds."""
    label, map_path, lo, hi, share = PEER_MAPS[key]
    n = max(1, n // share)
    with (tempfile.TemporaryDirectory(prefix="lodestar-bench-peer-") as tmp,
          _server(1, tmp, plan_threads, False, http) as (url, pid)):
            _, bodies = _prepare(url, map_path, None, seed, lo, hi)
            bodies = bodies[:max(n, 1)]  # a round sends n requests, cycling through these
            host = urlsplit(url).netloc
            raw = [_encode(host, b, None, index=k) for k, b in enumerate(bodies)]
            answers: dict[int, bytes] = {}
            _run(_load(url, raw, clients, total=max(warmup, len(raw)), seconds=None, keep=answers))
            if len(answers) != len(raw):
                raise RuntimeError(f"{len(raw) - len(answers)} of {len(raw)} requests were not answered 200")
            bodies_file = os.path.join(tmp, "bodies.json")
            with open(bodies_file, "w") as f:
                json.dump([answers[k].decode() for k in range(len(raw))], f)
            with contextlib.ExitStack() as stack:
                servers = [("ours", url, pid)]
                for kind in BARE_KINDS:
                    u, p = stack.enter_context(_bare_server(bodies_file, http, kind))
                    _run(_load(u, raw, clients, total=max(warmup, len(raw)), seconds=None))
                    servers.append((kind, u, p))
                cpu: dict[str, list[float]] = {name: [] for name, _, _ in servers}
                cpu["planner"], cpu["planner_here"] = [], []
                for _ in range(rounds):
                    for name, u, p in servers:
                        c0 = _cpu_seconds(p)
                        r = _run(_load(u, raw, clients, total=n, seconds=None))
                        if r["errors"]:
                            raise RuntimeError(f"{name}: answers other than 200: {r['errors']}")
                        cpu[name].append((_cpu_seconds(p) - c0) * 1e3 / max(1, r["requests"]))
                        if name == "ours":
                            cpu["planner"].append(r["server_planner_cpu_ms"])
                    cpu["planner_here"].append(_astar_cpu_ms(map_path, bodies))
    med = {name: float(np.median(v)) for name, v in cpu.items()}
    planner = med["planner"]
    outside = med["ours"] - planner
    sizes = [len(b) for b in answers.values()]
    return {"map": label, "requests": n, "distinct": len(raw), "rounds": rounds, "clients": clients,
            "body_bytes": float(np.mean(sizes)), "ours_cpu_ms": med["ours"], "planner_cpu_ms": planner,
            "planner_cpu_here_ms": med["planner_here"],
            "ours_outside_ms": outside, "idiomatic_cpu_ms": med["idiomatic"],
            "minimal_cpu_ms": med["minimal"],
            # CPU time is read in ticks: a tiny run can see none (no ratio then)
            "ratio_idiomatic": outside / med["idiomatic"] if med["idiomatic"] > 0 else float("nan"),
            "ratio_minimal": outside / med["minimal"] if med["minimal"] > 0 else float("nan"),
            "rounds_ms": cpu}


def _prepare(url: str, map_path: Path, token: str | None, seed: int, lo: float = 0.0,
             hi: float = float("inf")) -> tuple[str, list[dict]]:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with httpx.Client(base_url=url, timeout=60, headers=headers) as c:
        r = c.post("/maps", files={"file": (map_path.name, map_path.read_bytes(), "text/plain")})
        r.raise_for_status()
        mid = r.json()["map_id"]
    scen = Path(str(map_path) + ".scen")
    pairs = [(s.start, s.goal) for s in load_scenarios(scen) if s.start != s.goal and lo <= s.optimal <= hi]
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
    p.add_argument("--workers", default="1,2",
                   help="worker counts to compare (own servers only; empty: only the peer comparison)")
    p.add_argument("--plan-threads", type=int, help="planning threads per worker (server default: CPUs)")
    p.add_argument("--access-log", action="store_true", help="keep the server's per-request log on")
    p.add_argument("--http", choices=["auto", "h11", "httptools"], default="auto",
                   help="the server's HTTP parser (own servers only)")
    p.add_argument("--warmup", type=int, default=300, help="requests before measuring")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--peer-maps", default="short,long",
                   help="maps of the comparison with a bare FastAPI app: short (den312d), long (maze512, "
                        "1000-1500 cells); empty: skip it (own servers only)")
    p.add_argument("--peer-requests", type=int, default=600,
                   help="requests per server and round of the comparison (CPU time is read in 10 ms ticks)")
    p.add_argument("--peer-rounds", type=int, default=5, help="alternating rounds per server")
    p.add_argument("--peer-clients", type=int, default=8, help="concurrent clients of the comparison")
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
            ref = _planner_cpu_ms(args.map, bodies[:300]) if runs else float("nan")
            for r in runs:
                r["planner_cpu_ms"] = ref
                r["cpu_overhead_ms"] = r["server_cpu_ms"] - ref
    peers: list[dict] = []
    if not args.url:
        for key in [v for v in args.peer_maps.split(",") if v]:
            if key not in PEER_MAPS:
                p.error(f"--peer-maps: unknown map {key!r} (expected {', '.join(PEER_MAPS)})")
            peers.append(_peer(key, n=args.peer_requests, rounds=args.peer_rounds, clients=args.peer_clients,
                               warmup=args.warmup, seed=args.seed, http=args.http,
                               plan_threads=args.plan_threads))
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
    if peers:
        table += "\n\n" + format_table(
            peers, ["map", "requests", "body_bytes", "ours_cpu_ms", "planner_cpu_ms", "ours_outside_ms",
                    "idiomatic_cpu_ms", "minimal_cpu_ms", "ratio_idiomatic", "ratio_minimal"],
            title="server CPU per request [ms], one worker each, medians of alternating rounds: ours, the "
                  "planner alone (A* + pruning), ours outside the planner, bare FastAPI apps answering the "
                  "same bytes (idiomatic: model in, dict out; minimal: bytes out); ratio = outside / bare")
    table += "\n\ngoals: overhead p50 <= 2 ms and p99 <= 10 ms at 8 clients; 2 workers >= 1.8 x 1 worker"
    table += "; ours outside the planner <= 1.2 x the bare (idiomatic) app's CPU per request"
    emit({"benchmark": "http", "map": args.map.name, "runs": runs, "ratios": ratios, "peers": peers,
          "command": "lodestar bench http " + " ".join(argv or sys.argv[1:])}, table, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
