"""The fleet emulator's random phases (`bench.fleet_emulator.PhaseSchedule`), the analysis of publications of
some robots only (`bench.zenoh_loop.answer_stats`), and `lodestar bench scale`'s --phase / --subticks."""

from __future__ import annotations

import numpy as np
import pytest

from bench import scale
from bench.fleet_emulator import PhaseSchedule
from bench.zenoh_loop import answer_stats
from clients import protocol as wire


def test_each_robot_publishes_once_a_period_at_its_own_phase():
    period, m = 0.05, 400
    s = PhaseSchedule(m, period, seed=3, start=1000.0)
    phases = (s.due - 1000.0) % period
    # spread over the period (on the 1 ms grid), not one instant
    assert len(np.unique(np.round(phases, 6))) > 40
    assert np.histogram(phases, bins=5, range=(0, period))[0].min() > m / 5 * 0.6
    t, taken = 1000.0, np.zeros(m, int)
    first_due = s.due.copy()
    while t < 1000.0 + 2.0:  # 2 s in 0.3 ms steps
        sel, at, nxt = s.take(t)
        if len(sel):
            assert at <= t + 2e-4 and nxt > t
        taken[sel] += 1
        t += 0.0003
    assert set(taken.tolist()) <= {39, 40, 41} and (s.rounds == taken).all()
    # steady: each robot still on its own grid
    k = (s.due - first_due) / period
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)


def test_a_late_take_skips_the_slots_it_missed():
    s = PhaseSchedule(1, 0.05, seed=0, start=0.0)
    d0 = float(s.due[0])
    sel, at, nxt = s.take(d0 + 0.12)  # 2.4 periods late
    assert sel.tolist() == [0] and at == d0
    assert nxt == pytest.approx(d0 + 0.15)


def test_answer_stats_counts_publications_of_some_robots():
    index = {"a": 0, "b": 1, "c": 2}
    cmd = lambda rid, pt, seq: wire.Command(0.0, 0.1, 0.0, 0.0, 0.0, seq, pt).encode()  # noqa: E731
    raw = [(1.010, 0, cmd("a", 1.000, 1)), (1.032, 2, cmd("c", 1.020, 1)), (1.060, 0, cmd("a", 1.050, 2))]
    sent = [(np.array([0]), np.array([1.000])), (np.array([1, 2]), np.array([1.005, 1.020])),
            (np.array([0]), np.array([1.050]))]
    st = answer_stats(raw, sent, 3, index, None)
    assert st["sent"] == 4 and st["answered"] == 3
    assert sorted(st["lat"]) == pytest.approx([0.010, 0.010, 0.012])


@pytest.mark.parametrize("argv", [["--phase", "free"], ["--phase", ""], ["--subticks", "0"],
                                  ["--subticks", "9"], ["--subticks", "x"]])
def test_bench_scale_refuses_a_bad_phase_or_subticks(argv, capsys):
    assert scale.main(["--robots", "4", *argv]) == 2
    assert "lodestar bench scale:" in capsys.readouterr().err


@pytest.mark.timeout(150)
def test_a_random_phase_fleet_against_workers_with_sub_ticks():
    """A real run (router, one worker at K = 2, one emulator process of robots at random phases): every robot
    commanded, the poses answered, the rows say which phase and K, and the workers' wait is reported."""
    row = scale.run_scale(20, 1, "per-robot", warmup=0.3, duration=1.0, emulators=1, phase="random",
                          subticks=2)
    assert "error" not in row, row
    assert row["phase"] == "random" and row["subticks"] == 2
    assert row["served"] == 1.0 and row["answered"] > 0.5, row
    assert row["emulator_processes"][0]["published"] > 0.5, row
    assert row["wait_mean_ms"] is not None and row["wait_max_p99_ms"] is not None
    assert row["lat_p99_ms"] is not None and row["lat_p99_ms"] > 0
