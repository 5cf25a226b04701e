"""`lodestar serve` hosts the controller node: a map uploaded over HTTP is the one a robot's goal names.

The service runs as its own process (the real CLI, embedded Zenoh router on a
free port); the robot is a Zenoh client thread of the test; `/metrics` shows the
node's counters.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from clients.zenoh_config import free_port
from planning.maps import grid_to_json

sys.path.insert(0, str(Path(__file__).parent))
from _node_robot import TestRobot  # noqa: E402
from test_node import GOAL, START, small_grid  # noqa: E402

pytestmark = pytest.mark.timeout(150)


def test_serve_runs_the_node_on_its_store_and_exposes_its_metrics(tmp_path):
    http_port, zport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LODESTAR_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(http_port), "--data-dir", str(tmp_path),
         "--listen", ep, "--no-access-log"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{http_port}"
    try:
        with httpx.Client(base_url=base, timeout=10) as http:
            end = time.monotonic() + 60  # a spawned service on a busy machine (imports, warm-up)
            while True:
                try:
                    if http.get("/healthz").status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                assert time.monotonic() < end and proc.poll() is None, "service did not come up"
                time.sleep(0.2)
            r = http.post("/maps", json=grid_to_json(small_grid()))
            assert r.status_code in (200, 201), r.text
            map_id = r.json()["map_id"]
            robot = TestRobot(ep, "s1", START, GOAL, map_id=map_id)
            log = robot.run(45.0)  # it sends its goal when the service's controller token appears
            assert log.reached()
            assert log.paths and log.paths[0].map_id == map_id
            metrics = http.get("/metrics").text
            assert "lodestar_controller_ticks_total" in metrics
            assert 'lodestar_controller_plans_total{status="OK"} 1.0' in metrics
    finally:
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate(timeout=5)
    assert proc.returncode in (0, -15), out
