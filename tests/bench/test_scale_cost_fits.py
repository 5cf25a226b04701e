"""`bench.scale.cost_fits`: a worker's CPU as a line in its share, as a whole and by thread."""

from __future__ import annotations

import pytest

from bench.scale import cost_fits


def _row(robots: int, owned: list[int], fixed: dict[str, float], per_robot_ms: dict[str, float]) -> dict:
    threads = [{k: fixed[k] + per_robot_ms[k] * n / 1000.0 for k in fixed} for n in owned]
    return {"keys": "batched-bin", "workers": 1, "robots": robots, "owned": owned,
            "worker_cpu_per_s": [sum(t.values()) for t in threads], "threads_cpu_per_s": threads,
            "tick_cpu_p50_ms": 1.5 + 0.006 * robots}


def test_the_fit_recovers_each_threads_fixed_cost_and_slope() -> None:
    fixed = {"tick": 0.03, "intake": 0.004, "zenoh": 0.003, "traffic": 0.0, "other": 0.001}
    slope = {"tick": 0.12, "intake": 0.01, "zenoh": 0.01, "traffic": 0.0, "other": 0.0}
    rows = [_row(n, [n], fixed, slope) for n in (100, 500, 1000)]
    (fit,) = cost_fits(rows)
    assert fit["intercept_cpu_per_s"] == pytest.approx(sum(fixed.values()), abs=1e-4)
    assert fit["slope_ms_per_robot_s"] == pytest.approx(sum(slope.values()), abs=1e-4)
    assert fit["tick_intercept_ms"] == pytest.approx(1.5)
    assert fit["tick_slope_us_per_robot"] == pytest.approx(6.0)
    for name in fixed:
        assert fit["threads"][name] == pytest.approx([fixed[name], slope[name]], abs=1e-4)


def test_no_fit_without_shares_50_robots_apart() -> None:
    rows = [_row(n, [n], {"tick": 0.01}, {"tick": 0.1}) for n in (100, 120)]
    assert cost_fits(rows) == []


def test_the_fit_splits_the_tick_by_part() -> None:
    """With ``--parts`` rows, each part of the tick gets its line too (the peers exchange paid per worker)."""
    fixed = {"tick": 0.03}
    rows = [_row(n, [n], fixed, {"tick": 0.12}) for n in (100, 500, 1000)]
    for r in rows:
        n = r["owned"][0]
        r["parts_cpu_per_s"] = [{"peers_near": 0.004, "step": 0.01 + 0.05 * n / 1000.0}]
    (fit,) = cost_fits(rows)
    assert fit["parts"]["peers_near"] == pytest.approx([0.004, 0.0], abs=1e-4)
    assert fit["parts"]["step"] == pytest.approx([0.01, 0.05], abs=1e-4)


def test_the_parts_table_sums_each_part_over_the_workers() -> None:
    """`bench.scale.parts_table`: a part's column is its CPU summed over the workers [ms/s]; parts under
    0.5 ms/s in every row are left out."""
    from bench.scale import parts_table

    rows = [{"workers": 2, "robots": 100, "keys": "batched-bin",
             "threads_cpu_per_s": [{"tick": 0.05}, {"tick": 0.04}],
             "parts_cpu_per_s": [{"step": 0.02, "peers_near": 0.003, "gauges": 0.0001},
                                 {"step": 0.01, "peers_near": 0.002, "gauges": 0.0001}]}]
    table = parts_table(rows)
    head, _, line = table.splitlines()[1:4]
    assert "peers_near" in head and "gauges" not in head
    assert line.split()[:3] == ["2", "100", "batched-bin"]
    assert [float(x) for x in line.split()[3:]] == [90.0, 30.0, 5.0]  # tick, step, peers_near
    assert parts_table([{"workers": 1}]) == ""
