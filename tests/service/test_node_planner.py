"""The controller node's plan jobs honour ``Goal.planner`` through the planner registry."""

from __future__ import annotations

import numpy as np

from clients.protocol import Goal
from planning import OccupancyGrid
from planning.guidance import plan_with_clearance
from service.node_state import PlanJob, run_plan_job


def _grid() -> OccupancyGrid:
    occ = np.zeros((12, 16), bool)
    occ[0:9, 7] = True  # a wall to go around
    return OccupancyGrid(occ, resolution=0.5)


def _job(planner):
    g = _grid()
    return PlanJob("r1", 1, lambda _mid: g, "m", (0.6, 0.6), (7.4, 0.6), 0.2, 0.1, planner)


def test_goal_planner_reaches_the_plan_job():
    g = Goal.decode(Goal(7.4, 0.6, map_id="m", planner="anyangle").encode())
    assert g.planner == "anyangle"
    done = run_plan_job(_job(g.planner))
    assert done.code is None, done.detail
    want = plan_with_clearance(_grid(), (0.6, 0.6), (7.4, 0.6), radius=0.2, clearance=0.1, planner="anyangle")
    assert np.allclose(done.waypoints, want.waypoints)
    astar = run_plan_job(_job(None))
    assert astar.code is None and done.length <= astar.length + 1e-9


def test_an_unknown_planner_fails_the_goal_with_a_named_error():
    done = run_plan_job(_job("rrt"))
    assert done.code == "INVALID_REQUEST" and done.waypoints is None
    assert "'rrt'" in done.detail and "astar" in done.detail
