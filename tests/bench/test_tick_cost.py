"""`lodestar bench controller --tick` (`bench.tick_cost`): one worker's tick driven in process, its figures
and its digests, which are what a bit-identical change is checked with: equal for equal runs, different when
one command differs."""

from __future__ import annotations

import json

import pytest

from bench.controller_step import main
from bench.tick_cost import fixed_and_per_robot, run_tick


def test_the_tick_harness_measures_and_its_digest_is_reproducible():
    a = run_tick(12, 1, periods=4, peers=6, warmup=2)
    b = run_tick(12, 1, periods=4, peers=6, warmup=2)
    assert a["digest"] == b["digest"]
    assert a["commands"] == 12 * 6  # every robot commanded every tick, warm-up included
    assert a["ticks"] == 4 and a["cpu_tick_p50_ms"] > 0 and a["step_ms"] > 0
    assert a["gather_scatter_ms"] >= 0 and sum(v for k, v in a.items() if k.startswith("stage_")) > 0
    c = run_tick(12, 1, periods=4, peers=6, warmup=2, seed=2)  # other poses: other commands
    assert c["digest"] != a["digest"]
    sub = run_tick(12, 2, periods=4, peers=0, warmup=2)
    assert sub["ticks"] == 8 and sub["cpu_period_ms"] > sub["cpu_tick_p50_ms"] * 0.5
    fits = fixed_and_per_robot([a, {**a, "robots": 24, "cpu_tick_p50_ms": a["cpu_tick_p50_ms"] + 1.2}])
    assert abs(fits[0]["cpu_tick_p50_per_robot_us"] - 100.0) < 1e-6


def test_the_cli_reports_json_and_refuses_bad_counts(capsys, tmp_path):
    out = tmp_path / "tick.json"
    assert main(["--tick", "--robots", "8,16", "--subticks", "1", "--periods", "2", "--digest-robots", "6",
                 "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert [r["robots"] for r in got["rows"]] == [8, 16] and got["fits"][0]["subticks"] == 1
    assert len(got["step_digests"][0]["step_digest"]) == 64
    try:
        main(["--tick", "--subticks", "0"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "--subticks in 1..8" in capsys.readouterr().err


def test_a_worker_of_three_pays_the_peers_exchange_and_its_parts_add_up():
    """`run_tick(workers=3, parts=True)`: worker w0 of a 30-robot fleet steps its own share only, decodes the
    other two workers' messages and sends its own; its parts (each one's own CPU) and ``rest`` add up to the
    tick's CPU; batched and per-robot replies are both caught (a digest each, reproducible)."""
    for keys in ("batched-bin", "per-robot"):
        a = run_tick(30, 1, periods=6, warmup=2, workers=3, keys=keys, parts=True)
        b = run_tick(30, 1, periods=6, warmup=2, workers=3, keys=keys, parts=True)
        assert a["digest"] == b["digest"] and 0 < a["robots"] < 30 and a["fleet"] == 30
        assert a["part_peers_in_ms"] > 0 and a["part_peers_out_ms"] > 0 and a["part_step_ms"] > 0
        parts = sum(v for k, v in a.items() if k.startswith("part_"))
        assert parts == pytest.approx(a["cpu_tick_mean_ms"], rel=1e-6)
        assert a["part_rest_ms"] >= 0
    alone = run_tick(30, 1, periods=4, warmup=2, workers=1, keys="batched-bin", parts=True)
    assert alone["robots"] == 30 and alone["part_peers_out_ms"] == 0 and alone["part_peers_rows_ms"] == 0


def test_part_timers_count_each_parts_own_time():
    """A part called inside another is taken out of the outer one (statuses inside commands out)."""
    import time

    from bench.tick_cost import PartTimers

    def spin(s: float) -> None:
        t0 = time.thread_time()
        while time.thread_time() - t0 < s:
            pass

    class Node:
        def _send_commands(self) -> None:
            spin(0.02)
            self._publish_status()

        def _publish_status(self) -> None:
            spin(0.03)

    node = Node()
    pt = PartTimers()
    for name, attr in (("commands_out", "_send_commands"), ("statuses", "_publish_status")):
        setattr(node, attr, pt._wrap(name, getattr(node, attr)))
    node._send_commands()
    got = pt.take()
    assert got["statuses"] == pytest.approx(0.03, abs=0.01)
    assert got["commands_out"] == pytest.approx(0.02, abs=0.01)
    assert pt.take()["statuses"] == 0.0
