"""Smoke runs of `lodestar bench peers | controller | loop | http` at tiny sizes, through the CLI.

Each runs the benchmark end to end as a user would (``lodestar bench NAME ...
--json PATH``, a subprocess of the console script) and checks the report's
shape and the invariants that do not depend on the machine: exactness
against the peers, every robot served, no error. No timing is asserted (the
figures are the benchmarks' business, on a quiet machine); this only keeps a
benchmark from breaking unnoticed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

LODESTAR = str(Path(sys.executable).with_name("lodestar"))

pytestmark = pytest.mark.timeout(180)


def bench(tmp_path: Path, name: str, *args: str) -> dict:
    out = tmp_path / f"{name}.json"
    r = subprocess.run([LODESTAR, "bench", name, *args, "--json", str(out)], capture_output=True, text=True,
                       timeout=150)
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == name and doc["machine"]["cpus"] >= 1
    return doc


def finite(v) -> bool:
    return isinstance(v, int | float) and math.isfinite(v) and v >= 0


def test_bench_peers_tiny(tmp_path):
    doc = bench(tmp_path, "peers", "--maps", "Berlin_0_256", "random1000", "--queries", "2", "--rounds", "1",
                "--pathfinding-limit", "1", "--random-size", "60", "--skip-memory", "--skip-jit",
                "--png", str(tmp_path / "peers.png"))
    assert (tmp_path / "peers.png").read_bytes()[:4] == b"\x89PNG"   # time per query against map size
    assert [m["map"] for m in doc["maps"]] == ["Berlin_0_256", "random60-20%-seed2026"]
    for m in doc["maps"]:
        assert m["queries"] == 2
        # lodestar (prepared and not) and scipy's Dijkstra agree on every query; pathfinding on its one
        assert m["exact"] == {"lodestar": True, "unprepared": True, "scipy": True, "pathfinding": True}
        for k in ("lodestar_ms", "unprepared_ms", "pyastar2d_ms", "scipy_ms", "ratio_pyastar2d",
                  "ratio_scipy"):
            assert finite(m[k]), (k, m[k])
    assert doc["memory"] == [] and "cold_compile_s" not in doc["jit"]


def test_bench_controller_tiny(tmp_path):
    # --json - with a progress bar forced on: stdout is the JSON alone, no bar with --json (issue 11)
    argv = [LODESTAR, "bench", "controller", "--n", "2,5", "--m", "0,3", "--reps", "2", "--json", "-",
            "--png", str(tmp_path / "controller.png")]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=150,
                       env={**os.environ, "LODESTAR_PROGRESS": "1"})
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["benchmark"] == "controller" and "controller cells" not in r.stderr and "wrote" in r.stderr
    assert (tmp_path / "controller.png").read_bytes()[:4] == b"\x89PNG"   # step time against robots
    assert [(r["robots"], r["tracks"]) for r in doc["rows"]] == [(2, 0), (2, 3), (5, 0), (5, 3)]
    for r in doc["rows"]:
        assert r["reps"] == 2
        for k in ("cpu_median_ms", "wall_median_ms", "apf_cpu_ms", "predictive_cpu_ms", "dense_cpu_ms"):
            assert finite(r[k]), (k, r)


def test_bench_loop_tiny(tmp_path):
    doc = bench(tmp_path, "loop", "--robots", "3", "--rates", "20", "--keys", "per-robot,batched-bin",
                "--duration", "0.3", "--warmup", "0.2")
    assert [(r["robots"], r["keys"], r["rate_hz"]) for r in doc["rows"]] == [(3, "per-robot", 20.0),
                                                                              (3, "batched-bin", 20.0)]
    for r in doc["rows"]:
        assert r["served"] == 1.0 and r["answered"] > 0 and r["delivered"] > 0  # every robot got commands
        assert r["dropped"] == 0 and r["tick_errors"] == 0
        assert finite(r["lat_p50_ms"]) and finite(r["tick_p50_ms"])


def test_bench_http_tiny(tmp_path):
    doc = bench(tmp_path, "http", "--workers", "1", "--clients", "1,2", "--requests", "10", "--warmup", "3",
                "--peer-maps", "short", "--peer-requests", "30", "--peer-rounds", "1")
    assert [(r["workers"], r["clients"], r["requests"]) for r in doc["runs"]] == [(1, 1, 10), (1, 2, 10)]
    for r in doc["runs"]:
        assert r["errors"] == {}
        for k in ("rps", "latency_p50_ms", "planning_p50_ms", "server_cpu_ms", "planner_cpu_ms"):
            assert finite(r[k]), (k, r)
    assert doc["ratios"] == []  # one worker count: no 2-vs-1 ratio to report
    (peer,) = doc["peers"]
    assert peer["map"] == "den312d" and peer["requests"] == 30
    for k in ("ours_cpu_ms", "planner_cpu_ms", "idiomatic_cpu_ms", "minimal_cpu_ms", "body_bytes"):
        assert finite(peer[k]), (k, peer)  # >= 0: 30 requests may take less than one 10 ms CPU tick

