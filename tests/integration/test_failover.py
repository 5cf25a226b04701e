"""Worker faults while a sharded fleet drives: one killed (SIGKILL), another hung (SIGSTOP, then SIGCONT).

Three ``lodestar controller`` processes share a fleet of 12 robots (`bench.failover.run_fault("both")`:
router in this process on a free loopback port, multicast off, 1 s lease; the robots follow only their
owner and record every command they hear): w0 is killed 2 s after the goals, w1 hung 1.5 s later and woken
2.5 s after that. One fleet run for both faults keeps the test near 20 s on the shared 2-core box; the
benchmark (``lodestar bench failover``) runs each fault apart with 50 robots and two workers.

Tolerances: the issue's goals (0.5 s after a kill, 1.5 s after a hang with the 1 s lease) plus the longest
command gap the same run measured before the first fault (the machine's own jitter in that run).

Router restart: the router is a ``lodestar router`` process, killed (SIGKILL) and started again on the
same port; the two workers and the fleet are clients that nobody restarts. Bound on the time from the
new router being up to every robot commanded again: the clients' longest reconnection period
(`clients.zenoh_config.RECONNECT`, 1 s) plus 0.5 s, plus the jitter measured before the fault. Measured
0.11-0.14 s (12 robots, load 2-5).
"""

from __future__ import annotations

import pytest
import zenoh

from bench.failover import run_fault
from clients.zenoh_config import RECONNECT

pytestmark = pytest.mark.timeout(240)


def test_killed_and_hung_workers_robots_are_taken_over_and_the_woken_one_does_not_fight(tmp_path):
    res = run_fault("both", robots=12, fault_at=2.0, hang_for=2.5, duration=60.0, tmp=tmp_path)
    assert res["arrived"] == res["robots"], res
    assert res["robot_collisions"] == 0 and res["wall_collisions"] == 0, res
    assert res["victim_robots"] >= 1 and res["hang_robots"] >= 1, res
    jitter = res["max_cmd_gap_before_fault_s"]
    assert res["max_cmd_gap_after_kill_s"] <= 0.5 + jitter, res  # a dead process's token goes at once
    gap = res["max_cmd_gap_after_hang_s"]
    assert 0.8 * res["lease_s"] <= gap <= res["lease_s"] + 0.5 + jitter, res  # replaced after the lease
    # woken up, w1 takes its share back without two workers commanding one robot for more than a tick
    assert res["robots_dual_over_one_tick"] == 0, res
    assert res["max_dual_after_wake_s"] <= 1.5 / res["rate_hz"] + jitter, res
    assert res["worker_exit_codes"]["w0"] == -9 and res["worker_exit_codes"]["w2"] == 0, res


def test_router_restart_clients_reconnect_and_the_loop_resumes(tmp_path):
    res = run_fault("router", robots=8, fault_at=2.0, router_down=0.5, duration=60.0, tmp=tmp_path)
    assert res["arrived"] == res["robots"], res
    assert res["robot_collisions"] == 0 and res["wall_collisions"] == 0, res
    assert res["driving_at_fault"] >= 1 and res["resumed"] == res["driving_at_fault"], res
    jitter = res["max_cmd_gap_before_fault_s"]
    bound = RECONNECT["period_max_ms"] / 1000 + 0.5 + jitter
    assert res["resume_s_max"] <= bound, res
    # the whole outage as the robots saw it: the router down, then the reconnection
    assert res["max_cmd_gap_after_fault_s"] <= res["router_down_s"] + bound, res
    # both workers came back (their tokens re-declared by the sessions, no one restarted) and share again
    back = [w for t, w in res["membership_after_fault"] if w.startswith("SampleKind.PUT")]
    assert set(back) == {"SampleKind.PUT:w0", "SampleKind.PUT:w1"}, res
    assert res["robots_dual_over_one_tick"] == 0, res
    assert res["worker_exit_codes"] == {"w0": 0, "w1": 0}, res


def test_router_command_listens_stops_and_refuses_a_port_in_use(capsys):
    from clients.zenoh_config import free_port, make_config
    from service.cli import main as cli_main

    ep = f"tcp/127.0.0.1:{free_port()}"
    assert cli_main(["router", "--listen", ep, "--duration", "0.2"]) == 0
    assert f"listening on {ep}, lease 1 s" in capsys.readouterr().out
    with zenoh.open(make_config("router", listen=[ep])):
        assert cli_main(["router", "--listen", ep, "--duration", "0.2"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("lodestar router: error: cannot open the router") and err.count("\n") == 1, err
    assert cli_main(["router", "--lease", "0"]) == 2
    assert "--lease must be > 0" in capsys.readouterr().err
