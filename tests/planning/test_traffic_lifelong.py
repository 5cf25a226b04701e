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


def test_each_robot_draws_the_same_goals_whoever_arrives_first():
    """Common random numbers: robot k's n-th goal does not depend on the order robots arrive in, so a
    seed's runs with and without coordination give every robot the same tasks
    (`bench.traffic.GoalStreams`)."""
    import numpy as np

    from bench.traffic import GoalStreams

    pool = np.random.default_rng(0).uniform(0.0, 40.0, (400, 2))
    ids = [f"r{k:03d}" for k in range(6)]
    here = np.array([20.0, 20.0])
    a, b = GoalStreams(pool, ids, seed=3), GoalStreams(pool, ids, seed=3)
    in_turn = {rid: [a.next(rid, here).tolist() for _ in range(5)] for rid in ids}
    shuffled: dict[str, list] = {rid: [] for rid in ids}
    for rid in np.random.default_rng(1).permutation(ids * 5):
        shuffled[str(rid)].append(b.next(str(rid), here).tolist())
    assert shuffled == in_turn
    assert len({tuple(g[0]) for g in in_turn.values()}) == len(ids)   # the robots' streams differ
    assert all(np.hypot(*(np.array(g) - here)) > 3.0 for gs in in_turn.values() for g in gs)
