"""`lodestar bench traffic-live`: the smallest instance through the real stack, and its stall bookkeeping.

The smoke run is the console script end to end (router in the bench process, ``lodestar controller`` and the
spawned robots, ~20 s of real time for 1 + 1 robots through a 1.5 m corridor 0.9 m wide): both robots take
turns and arrive in the simulator and live, none touches anything, and the live row carries the node's own
tick counts and the load. No timing is asserted beyond what the run itself measured.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bench.traffic_live import (
    _controller_counts,
    _Progress,
    contact_onsets,
    coordinator_replay,
    robot_contact_onsets,
    save_log,
)
from planning.scenario import load_scenario

LODESTAR = str(Path(sys.executable).with_name("lodestar"))


@pytest.mark.timeout(150)
def test_smallest_instance_simulated_and_live(tmp_path):
    out = tmp_path / "live.json"
    r = subprocess.run([LODESTAR, "bench", "traffic-live", "--only", "oneshot", "--instances",
                        "short corridor 1+1", "--save", str(tmp_path / "runs"), "--json", str(out)],
                       capture_output=True, text=True, timeout=140)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "traffic-live" and doc["errors"] == [] and doc["lifelong"] == []
    sim, live = doc["oneshot"]
    assert (sim["run"], live["run"]) == ("simulated", "live")
    for row in (sim, live):
        assert row["instance"] == "short corridor 1+1" and row["robots"] == 2
        assert row["success"] and row["arrived"] == 2, row
        assert row["robot_contacts"] == 0 and row["wall_contacts"] == 0, row
        assert row["makespan_s"] > 0 and row["soc_s"] >= row["makespan_s"], row
    assert sim["max_cmd_gap_s"] == pytest.approx(0.05, abs=1e-6)   # one command per simulated step
    # live: at least one period between commands; the node counted its ticks, the run its load
    assert live["max_cmd_gap_s"] >= 0.04 and live["first_move_s"] is not None, live
    assert live["ticks"] > 0 and 0 <= live["missed_ticks"] <= live["ticks"], live
    assert live["load_before"] >= 0 and live["load_after"] >= 0
    assert live["robot_tick_gap_max_s"] > 0
    assert live["wall_contact_onsets"] == [] and live["cmd_gaps"] > 100 > live["cmd_gaps_over_0_25_s"], live
    # the node's tick timing (printed by lodestar controller at exit): ticks skip, never burst
    assert live["tick_interval_p50_ms"] >= 0.9 * 50.0, live
    assert 0 < live["tick_p50_ms"] <= live["tick_p99_ms"] <= live["tick_max_ms"], live
    assert live["robot_contact_onsets"] == []
    assert "short corridor 1+1" in r.stdout and "live" in r.stdout   # the table
    # the kept run replays through a coordinator beside a ticker (the tick-interference check)
    saved = Path(live["saved"])
    assert saved.is_file() and (tmp_path / "runs" / (saved.stem + "-controller.log")).is_file()
    got = coordinator_replay(saved.with_suffix(""), alone_s=0.5)
    assert got["robots"] == 2 and got["replay_cpu_s"] > 0 and got["ticker_alone"]["ticks"] >= 5, got
    assert got["ticker_beside_coordinator"]["ticks"] >= 1 and got["ticker_alone"]["max_ms"] >= 0, got


def test_unknown_instance_is_one_line_and_exit_2():
    r = subprocess.run([LODESTAR, "bench", "traffic-live", "--instances", "nowhere 9"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "nowhere 9" in r.stderr


def test_stall_bookkeeping_from_statuses():
    p = _Progress()
    p.feed("a", 0.0, "navigating", "g1", 10.0)
    p.feed("a", 20.0, "navigating", "g1", 9.8)        # 0.2 m: not progress
    p.feed("a", 35.0, "navigating", "g1", 9.4)        # 0.6 m closer after 35 s: a stall of 35 s
    p.feed("b", 0.0, "navigating", "h1", 8.0)
    p.feed("b", 1.0, "waiting", "h1", 8.0)
    p.feed("b", 39.0, "navigating", "h1", 8.0)        # 38 s queued for a turn
    p.feed("b", 41.0, "navigating", "h1", 7.0)
    p.feed("c", 0.0, "navigating", "k1", 5.0)
    p.feed("c", 10.0, "reached", "k1", 0.1)           # arrived: parked, never stalled
    p.feed("c", 50.0, "reached", "k1", 0.1)
    p.feed("d", 0.0, "navigating", "m1", 5.0)
    p.feed("d", 25.0, "navigating", "m2", 12.0)       # a new goal counts as progress
    s = p.summary(60.0)
    assert s["robots_heard"] == 4
    # a: 35 s; b: 41 s, of which 3 s not waiting; d: 35 s open at the end (25 -> 60)
    assert s["deadlocked"] == 3 and s["stuck_not_waiting"] == 2
    assert s["longest_without_progress_s"] == pytest.approx(41.0) and s["robots_that_waited"] == 1
    assert p.arrived_within(30.0) == 1 and p.arrived_within(5.0) == 0   # c's one arrival, at 10 s


def _fake_run(pos: np.ndarray, radius: float = 0.25) -> SimpleNamespace:
    t = np.arange(len(pos)) * 0.05
    n = pos.shape[1]
    log = SimpleNamespace(t=t, pos=pos, cmd=np.zeros_like(pos), state=np.zeros((len(t), n), int),
                          goal=pos[-1], robot_ids=[f"r{k}" for k in range(n)],
                          robot_radius=np.full(n, radius))
    return SimpleNamespace(log=log, final_state=np.array(["reached"] * n))


def test_robot_contact_onsets_pairs_depth_and_duration(tmp_path):
    # r0 stands at the origin, r1 drives through it along x at 1 m/s, r2 stays 5 m away
    x = np.linspace(-2.0, 2.0, 81)                     # 0.05 s samples, 0.05 m apart
    pos = np.zeros((81, 3, 2))
    pos[:, 1, 0], pos[:, 1, 1] = x, 0.3                # closest 0.3 m < 0.5 m: contact 0.2 m deep
    pos[:, 2] = (5.0, 5.0)
    got = robot_contact_onsets(_fake_run(pos))
    assert len(got) == 1, got
    (o,) = got
    assert o["robots"] == ["r0", "r1"] and o["depth_m"] == pytest.approx(0.2, abs=1e-6)
    inside = np.hypot(x, 0.3) < 0.5                    # |x| < 0.4 m: 0.8 s at 1 m/s
    assert o["t_s"] == pytest.approx(float(np.arange(81)[inside][0] * 0.05))
    assert o["duration_s"] == pytest.approx((inside.sum()) * 0.05, abs=0.051)
    assert o["speeds_m_s"] == [0.0, pytest.approx(1.0)]
    pos[:, 1, 1] = 0.6                                 # never closer than 0.6 m: none
    assert robot_contact_onsets(_fake_run(pos)) == []
    save_log(tmp_path / "run.npz", _fake_run(pos))     # the post-mortem file holds the trajectories
    back = np.load(tmp_path / "run.npz")
    assert back["pos"].shape == (81, 3, 2) and list(back["robot_ids"]) == ["r0", "r1", "r2"]


def test_controller_counts_reads_ticks_and_tick_timing(tmp_path):
    log = tmp_path / "controller.log"
    log.write_text("lodestar controller abc: 20 Hz\n"
                   "lodestar controller: 2099 ticks, 30 missed deadlines, 104900 commands, 0 dropped "
                   "messages\n"
                   "lodestar controller: tick interval p50 50.0 p99 73.0 max 269.6 ms, tick duration p50 3.9 "
                   "p99 29.2 max 269.6 ms\n")
    c = _controller_counts(log)
    assert (c["ticks"], c["missed_ticks"]) == (2099, 30)
    got = (c["tick_interval_p50_ms"], c["tick_interval_p99_ms"], c["tick_interval_max_ms"])
    assert got == (50.0, 73.0, 269.6)
    assert (c["tick_p50_ms"], c["tick_p99_ms"], c["tick_max_ms"]) == (3.9, 29.2, 269.6)
    assert _controller_counts(tmp_path / "missing.log")["tick_p99_ms"] is None


def test_wall_contact_onset_counts_commands_over_the_wall_rule():
    sc = load_scenario({"name": "wall", "dt": 0.05, "map": {"width": 4, "height": 2, "resolution": 0.05,
                                                             "rects": [[3.0, 0.0, 4.0, 2.0]]},
                        "robots": [{"id": "r0", "start": [1.0, 1.0], "goal": [2.5, 1.0]}]})
    x = 1.0 + 0.025 * np.arange(80)                   # 0.5 m/s towards the wall at x = 3 m, into it
    pos = np.stack([x, np.ones_like(x)], axis=1)[:, None, :]
    run = _fake_run(pos)
    run.log.cmd[:, 0] = (0.5, 0.0)
    (o,) = contact_onsets(sc, run)
    assert o["robot"] == "r0" and o["t_s"] == pytest.approx(float(np.argmax(x > 2.75)) * 0.05)
    over, n = (int(v) for v in o["over_wall_bound_2s"].split("/"))
    assert n in (40, 41) and 0 < over < n, o          # 2 s of commands; full speed is too fast near the wall
    run.log.cmd[:] = np.nan                           # no fresh command: nothing to judge
    (o,) = contact_onsets(sc, run)
    assert o["over_wall_bound_2s"] == "0/0" and o["cmd_age_s"] is None
