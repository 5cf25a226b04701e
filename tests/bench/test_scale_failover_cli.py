"""`lodestar bench scale` at a tiny size through the CLI, and both sharding benchmarks' bad arguments.

The failover benchmark's runs are what `tests/integration/test_failover.py` tests
(`bench.failover.run_fault`); here only its argument handling. No timing is asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench import failover, scale

LODESTAR = str(Path(sys.executable).with_name("lodestar"))

pytestmark = pytest.mark.timeout(180)


def test_bench_scale_tiny_two_workers(tmp_path):
    # 1.5 s measured: thread CPU is read in 10 ms clock ticks, and a tick thread serving 2 robots uses
    # ~10-16 ms in 0.4 s (it read 0 in 2 of 6 runs there)
    out = tmp_path / "scale.json"
    r = subprocess.run([LODESTAR, "bench", "scale", "--robots", "4", "--workers", "2", "--keys",
                        "batched-bin", "--duration", "1.5", "--warmup", "0.2", "--json", str(out)],
                       capture_output=True, text=True, timeout=170)
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "scale" and len(doc["rows"]) == 1
    row = doc["rows"][0]
    assert (row["workers"], row["robots"], row["keys"]) == (2, 4, "batched-bin")
    assert row["served"] == 1.0 and row["answered"] > 0 and row["delivered"] > 0, row
    assert len(row["worker_cpu_per_s"]) == 2 and row["robots_per_worker_cpu_s"] > 0
    # where the time went: each worker's tick thread ran and used CPU; the machine was busy at least as
    # much as the benchmark's own processes (whose sum is part of it)
    assert [th["tick"] > 0 for th in row["threads_cpu_per_s"]] == [True, True], row["threads_cpu_per_s"]
    # the bench's samplers in each worker's process are counted apart, not as the worker's CPU (scale6)
    assert all(th["bench"] >= 0.0 for th in row["threads_cpu_per_s"]), row["threads_cpu_per_s"]
    assert row["robots_per_worker_cpu_s"] >= row["robots_per_worker_cpu_s_gross"] > 0
    assert row["tick_cpu_p50_ms"] > 0 and 0.0 <= row["missed_cpu_bound"] <= 1.0
    # and when each tick's commands went out: after its start, the puts taking no negative time
    assert 0.0 <= row["to_cmds_p50_ms"] <= row["to_cmds_p99_ms"] and row["cmds_p50_ms"] >= 0.0, row
    assert row["box_cpu_per_s"] > 0 and len(row["gc_max_ms"]) == 2 and row["leader"] in (0, 1)
    assert "where the time went" in r.stdout


@pytest.mark.parametrize("argv", [["--robots", "x"], ["--keys", "smoke-signals"], ["--workers", "0"]])
def test_bench_scale_refuses_bad_arguments(argv, capsys):
    assert scale.main(argv) == 2
    assert "lodestar bench scale:" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--faults", "flood"], ["--workers", "1"], ["--routes", "spiral"],
                                  ["--router-down", "-1"], ["--stall-for", "1.5"], ["--stalls", "0"]])
def test_bench_failover_refuses_bad_arguments(argv, capsys):
    assert failover.main(argv) == 2
    assert "lodestar bench failover:" in capsys.readouterr().err
