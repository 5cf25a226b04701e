"""Operations without a Docker engine: the Dockerfile's and compose.yaml's commands, run as they are written.

This machine has the docker CLI but no engine, so the image is never built here. Instead: both files are
parsed, every ``lodestar`` command in them is parsed by the real CLI, every ``LODESTAR_*`` variable they
set is a `Settings` field, and the image's steps run directly (its ENV, its build-time ``lodestar warmup``,
its CMD, its HEALTHCHECK command, and compose's worker command against it). The service runs with two
uvicorn workers to check that one ``/metrics`` scrape aggregates every process (docs/operations.md).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml
import zenoh

from clients import protocol as P  # noqa: N812
from clients.procs import child_process
from clients.zenoh_config import free_port, make_config
from service.cli import build_parser
from service.settings import Settings

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(120)


def _dockerfile() -> list[tuple[str, str]]:
    """(instruction, argument) pairs, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n\s*", " ", (ROOT / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def _exec_form(arg: str) -> list[str]:
    return json.loads(arg) if arg.startswith("[") else shlex.split(arg)


def _env(args: list[str]) -> dict[str, str]:
    """ENV ``K=V K2=V2`` (shell-quoted values) as a dict."""
    return dict(a.split("=", 1) for a in shlex.split(" ".join(args)))


def _lodestar_argv(argv: list[str]) -> list[str] | None:
    return argv[1:] if argv and argv[0] == "lodestar" else None


def test_dockerfile_and_compose_reference_real_commands_flags_and_settings():
    steps = _dockerfile()
    kinds = [k for k, _ in steps]
    assert kinds[0] == "FROM" and "HEALTHCHECK" in kinds and kinds[-1] == "CMD"
    user_at = max(i for i, k in enumerate(kinds) if k == "USER")
    assert steps[user_at][1] not in ("root", "0")                            # runs as a non-root user
    assert user_at < kinds.index("CMD") and user_at < max(i for i, (k, a) in enumerate(steps)
                                                          if k == "RUN" and "warmup" in a)
    env = _env([a for k, a in steps if k == "ENV"])
    fields = {f"LODESTAR_{n.upper()}" for n in Settings.model_fields}
    assert {k for k in env if k.startswith("LODESTAR_")} <= fields
    assert "0.0.0.0" in env["LODESTAR_ZENOH_LISTEN"] and env["LODESTAR_HOST"] == "0.0.0.0"
    assert "NUMBA_CACHE_DIR" in env
    assert {p for k, a in steps if k == "EXPOSE" for p in a.split()} == {"8000", "7447"}
    parser = build_parser()
    commands = [_exec_form(a) for k, a in steps if k in ("CMD", "RUN") and a.startswith(("[", "lodestar"))]
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())
    services = compose["services"]
    assert set(services) == {"service", "worker-a", "worker-b"}
    for name, svc in services.items():
        commands.append(svc["command"])
        assert {k for k in svc["environment"] if k.startswith("LODESTAR_")} <= fields, name
    for name in ("worker-a", "worker-b"):
        assert services[name]["command"][:2] == ["lodestar", "controller"]
        assert json.loads(services[name]["environment"]["LODESTAR_ZENOH_CONNECT"]) == ["tcp/service:7447"]
    assert "7447:7447" in services["service"]["ports"]
    for argv in commands:
        sub = _lodestar_argv(argv)
        assert sub is not None, argv
        parser.parse_args(sub)   # exits (SystemExit) on an unknown command or flag


def _free_env(tmp_path: Path) -> tuple[dict[str, str], int, int]:
    """The image's ENV with this machine's free ports and a temporary /data."""
    env = _env([a for k, a in _dockerfile() if k == "ENV"])
    http, zport = free_port(), free_port()
    env.update(LODESTAR_DATA_DIR=str(tmp_path / "data"), LODESTAR_PORT=str(http),
               LODESTAR_ZENOH_LISTEN=json.dumps([f"tcp/0.0.0.0:{zport}"]))
    env.pop("NUMBA_CACHE_DIR")   # the suite's numba cache (a cold one: 85 s at load 7, docs/operations.md)
    (tmp_path / "data").mkdir()
    return {**os.environ, **env, "PYTHONPATH": os.environ.get("PYTHONPATH", "")}, http, zport


def _metric(text: str, name: str, **labels: str) -> list[float]:
    out = []
    for line in text.splitlines():
        named = line.startswith(name + "{") or line.startswith(name + " ")
        if named and all(f'{k}="{v}"' in line for k, v in labels.items()):
            out.append(float(line.rsplit(" ", 1)[1]))
    return out


def test_the_image_commands_run_directly_and_metrics_aggregate_over_workers(tmp_path):
    steps = _dockerfile()
    env, http, zport = _free_env(tmp_path)
    env["LODESTAR_WORKERS"] = "2"    # (not the image's default) one /metrics for several workers
    cli = [sys.executable, "-m", "service.cli"]
    warm = next(_exec_form(a) for k, a in steps if k == "RUN" and "warmup" in a)
    done = subprocess.run(cli + warm[1:], env=env, capture_output=True, text=True, timeout=100)
    assert done.returncode == 0 and "lodestar warmup:" in done.stderr, done.stderr
    cmd = _exec_form(next(a for k, a in steps if k == "CMD"))
    health = _exec_form(next(a for k, a in steps if k == "HEALTHCHECK").split(" CMD ", 1)[1])
    assert health[0] == "python"
    base = f"http://127.0.0.1:{http}"
    with child_process(cli + cmd[1:], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as serve:
        def healthy() -> bool:
            return subprocess.run([sys.executable, *health[1:]], env=env, capture_output=True,
                                  timeout=10).returncode == 0

        assert wait_for(lambda: serve.poll() is None and healthy(), 60, step=0.5), "HEALTHCHECK never passed"
        # Zenoh on all interfaces: the router answers on the loopback address through its 0.0.0.0 listener
        worker_cmd = yaml.safe_load((ROOT / "compose.yaml").read_text())["services"]["worker-a"]["command"]
        metrics_port = free_port()
        worker_cmd = [metrics_port if a == "9464" else a for a in worker_cmd]
        wenv = {**env, "LODESTAR_ZENOH_CONNECT": json.dumps([f"tcp/127.0.0.1:{zport}"])}
        with zenoh.open(make_config("client", connect=[f"tcp/127.0.0.1:{zport}"])) as s, \
                child_process(cli + [str(a) for a in worker_cmd[1:]], env=wenv, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) as worker:
            def tokens() -> set[str]:
                return {str(r.ok.key_expr) for r in s.liveliness().get(P.ALIVE_CONTROLLER_PREFIX + "/**",
                                                                          timeout=1.0) if r.ok is not None}

            assert wait_for(lambda: worker.poll() is None and P.alive_controller_key("worker-a") in tokens(),
                            40, step=0.5), tokens()
            assert len(tokens()) == 2   # the service's own node and worker-a
            wm = httpx.get(f"http://127.0.0.1:{metrics_port}/metrics", timeout=5).text
            assert _metric(wm, "lodestar_controller_ticks_total")[0] > 0
            assert _metric(wm, "process_cpu_seconds_total") and _metric(wm, "process_resident_memory_bytes")
        # one scrape sees every uvicorn worker's requests and the supervising process's controller node.
        # Which worker accepts a new connection is the kernel's choice: on a loaded machine one worker can
        # take the first few dozen (CI: 24 of 24): requests go on, a new connection each, until both served.
        n = 0

        def pids() -> set[str]:
            text = httpx.get(base + "/metrics", timeout=5).text
            return set(re.findall(r'process_resident_memory_bytes\{pid="(\d+)"\}', text))

        deadline = time.monotonic() + 60
        while n < 24 or (len(pids()) < 3 and time.monotonic() < deadline):
            with httpx.Client(base_url=base, timeout=5) as c:
                assert c.get("/maps").status_code == 200
            n += 1
        for _ in range(4):
            text = httpx.get(base + "/metrics", timeout=5).text
            assert sum(_metric(text, "lodestar_http_requests_total", endpoint="/maps", method="GET")) == n
            assert _metric(text, "lodestar_controller_ticks_total")[0] > 0
            seen = set(re.findall(r'process_resident_memory_bytes\{pid="(\d+)"\}', text))
            assert len(seen) >= 3, (n, text)   # the supervisor (node) and two workers
            time.sleep(0.1)
