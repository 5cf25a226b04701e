"""Lifelong tasks through a passage (issue 10): with coordination, tasks keep being completed, no robot
starves, nobody is stuck or collides (`bench.traffic.lifelong_run`, simulated time).

Two 3.5 m rooms joined by a 2.5 m corridor 0.9 m wide (robots of 0.25 m), random goals in both rooms, so
about half of all tasks cross the corridor against the traffic of the other room.
"""

from __future__ import annotations

from planning.scenario import grid_from_rects


def test_lifelong_tasks_through_a_corridor_keep_flowing():
    from bench.traffic import lifelong_run

    w, h = 9.5, 3.5
    walls = [[0, 0, w, 0.1], [0, h - 0.1, w, h], [0, 0, 0.1, h], [w - 0.1, 0, w, h]]
    grid = grid_from_rects(w, h, 0.05, rects=walls + [[3.5, 0, 6.0, 1.3], [3.5, 2.2, 6.0, h]])
    row = lifelong_run(grid, 5, 150.0, True, seed=3)
    assert row["robot_contacts"] == 0 and row["wall_contacts"] == 0, row
    assert row["stuck_not_waiting"] == 0, row          # nobody stuck outside a queue
    assert row["false_arrivals"] == 0, row             # no "reached" away from a goal (a released hold)
    assert row["min_tasks"] >= 2, row                  # no robot starved
    assert row["tasks"] >= 15, row
    assert max(row["task_gaps_s"]) < 40.0, row          # tasks keep being completed
