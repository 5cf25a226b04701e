"""A worker killed (SIGKILL) or hung (SIGSTOP, then SIGCONT) while a sharded fleet drives.

Two ``lodestar controller`` processes share a fleet of 12 robots (`bench.failover.run_fault`: router in
this process on a free loopback port, multicast off, 1 s lease; the robots follow only their owner and
record every command they hear). The benchmark (``lodestar bench failover``) runs the same with 50 robots;
12 keep this test near 10 s per fault on the shared 2-core box.

Tolerances: the issue's goals (0.5 s after a kill, 1.5 s after a hang with the 1 s lease) plus the longest
command gap the same run measured before the fault (the machine's own jitter in that run).
"""

from __future__ import annotations

import pytest

from bench.failover import run_fault

pytestmark = pytest.mark.timeout(240)


def _check_common(res: dict) -> None:
    assert res["arrived"] == res["robots"], res
    assert res["robot_collisions"] == 0 and res["wall_collisions"] == 0, res
    assert res["victim_robots"] >= 1 and res["taken_over"] == res["victim_robots"], res
    assert res["worker_exit_codes"]["w1"] == 0, res


def test_killed_worker_robots_are_taken_over_at_once(tmp_path):
    res = run_fault("kill", robots=12, fault_at=2.0, duration=60.0, tmp=tmp_path)
    _check_common(res)
    jitter = res["max_cmd_gap_before_fault_s"]
    assert res["max_cmd_gap_after_fault_s"] <= 0.5 + jitter, res
    assert res["robots_dual_over_one_tick"] == 0, res
    assert res["worker_exit_codes"]["w0"] == -9


def test_hung_worker_is_replaced_after_the_lease_and_does_not_fight_when_it_wakes(tmp_path):
    res = run_fault("hang", robots=12, fault_at=2.0, hang_for=2.5, duration=60.0, tmp=tmp_path)
    _check_common(res)
    jitter = res["max_cmd_gap_before_fault_s"]
    gap = res["max_cmd_gap_after_fault_s"]
    assert 0.8 * res["lease_s"] <= gap <= res["lease_s"] + 0.5 + jitter, res  # replaced after the lease
    # woken up, it takes its share back without two workers commanding one robot for more than a tick
    assert res["robots_dual_over_one_tick"] == 0, res
    assert res["max_dual_after_wake_s"] <= 1.5 / res["rate_hz"] + jitter, res
