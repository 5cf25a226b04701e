"""Lifelong tasks through passages (issue 10): with coordination, tasks keep being completed, no robot
starves, nobody deadlocks or collides (`bench.traffic.lifelong_run`, simulated time).

The map is the corridor instance's (two 6 m rooms joined by a 10 m corridor 0.9 m wide): random goals in
both rooms, so about half of all tasks cross the corridor, against the traffic of the other room.
"""

from __future__ import annotations

from planning.scenario import load_scenario
from planning.traffic.instances import corridor_swap


def test_lifelong_tasks_through_a_corridor_keep_flowing():
    from bench.traffic import lifelong_run

    grid = load_scenario(corridor_swap()).grid
    row = lifelong_run(grid, 6, 240.0, True, seed=3)
    assert row["robot_contacts"] == 0 and row["wall_contacts"] == 0, row
    assert row["stuck_not_waiting"] == 0, row          # nobody stuck outside a queue
    assert row["min_tasks"] >= 1, row                  # no robot starved
    assert row["tasks"] >= 12, row
    # tasks keep being completed: no 60 s window without one
    gaps = row["task_gaps_s"]
    assert max(gaps) < 60.0, row
