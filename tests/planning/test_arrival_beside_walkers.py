"""A robot held just off its goal by a walker's repulsion has arrived (`planning.control.arrival`).

The scene is cut from `lodestar bench traffic --only lifelong --robots 60 --duration 600 --obstacles 8
--maps narrow` (seed 1, coordination on; docs/obstacles.md "Walker runs' 30 s windows, classified"): at 36.0 s
r040 was 0.34 m from its goal (9.45, 10.45), 0.6 m east of the cross aisle x = 8.95, with walkers o2
(0.64 m/s) and o6 (1.21 m/s) coming north up that aisle 6.4 and 7.1 m away. It came to 0.11 m of its goal,
was held there, then driven off it and did not arrive for 33 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from planning.control.arrival import held_off_goal
from planning.scenario import ObstacleSpec, RobotSpec, Scenario
from planning.simulate import SIM_STATES, run_scenario
from planning.warehouse import generate_warehouse

GOAL = (9.45, 10.45)
LANE = ((8.95, 23.1), (8.95, 1.85))   # the cross aisle x = 8.95, walked north first


@pytest.fixture(scope="module")
def grid():
    return generate_warehouse(1, aisle_width=0.9, cross_aisles=3).grid


def _scene(grid, **params):
    walkers = (ObstacleSpec("o2", 0.3, start=(8.95, 3.74), waypoints=LANE, speed=0.643, loop=True),
               ObstacleSpec("o6", 0.3, start=(8.95, 3.06), waypoints=LANE, speed=1.214, loop=True))
    robot = RobotSpec("r040", (9.60, 10.15), GOAL, 0.5, 0.25)
    far = RobotSpec("far", (36.15, 2.15), (33.45, 22.85), 0.5, 0.25)   # keeps the world running 30 s
    sc = Scenario("arrive beside a lane", grid, 0.05, 30.0, "predictive", 20.0, params, (robot, far), walkers)
    res = run_scenario(sc)
    log = res.log
    reached = np.flatnonzero(log.state[:, 0] == SIM_STATES.index("reached"))
    to_goal = np.hypot(*(log.pos[:, 0] - GOAL).T)
    gap = np.nanmin(np.hypot(*(log.track_pos - log.pos[:, :1]).transpose(2, 0, 1)), axis=1) - 0.55
    return res, (float(log.t[reached[0]]) if len(reached) else None), to_goal, gap


def test_a_robot_held_off_its_goal_by_walkers_arrives_and_stays(grid):
    res, t_arrive, to_goal, gap = _scene(grid)
    assert t_arrive is not None and t_arrive < 2.0       # main: 14.7 s
    k = int(round(t_arrive / 0.05))
    assert to_goal[k:].max() <= 0.25              # parked: the walkers no longer push it off
    assert gap.min() > 0.0                        # both walkers pass it (the layer keeps it clear)
    assert res.log.t[-1] >= 29.9                  # ... over the whole 30 s
    assert all(m.obstacle_collisions == 0 and m.wall_collisions == 0 for m in res.robots)
    # the scenario metrics count the arrival (within track_goal_tolerance, state "reached")
    assert res.robots[0].reached and res.robots[0].time_to_goal == pytest.approx(t_arrive)


def test_without_the_rule_the_walkers_drive_it_off_its_goal(grid):
    # track_goal_tolerance at goal_tolerance switches the stage off: main's behaviour before the rule
    _res, t_arrive, to_goal, _gap = _scene(grid, track_goal_tolerance=0.1)
    assert to_goal[:40].min() < 0.15              # it came within 0.15 m in the first 2 s ...
    assert t_arrive is None or t_arrive > 10.0    # ... but did not arrive for more than 10 s
    assert to_goal.max() > 1.5                    # driven 1.5 m and more off its goal


def _held(pos, goal_d, opos, ovel, owner, tolerance=0.25, elliptic=True, force=(-1.0, 0.0)):
    # the goal lies +x of each robot; the force points -x (pushed off it) unless told
    n, o = len(pos), len(opos)
    ii = np.repeat(np.arange(n), o)
    jj = np.tile(np.arange(o), n)
    pos = np.asarray(pos, float)
    goal = pos + np.asarray(goal_d, float)[:, None] * [1.0, 0.0]
    return held_off_goal(pos, np.full(n, 0.25), np.asarray(goal_d, float), goal, np.tile(force, (n, 1)),
                         np.ones(n, bool), np.full(n, elliptic), ii, jj, np.asarray(opos, float),
                         np.asarray(ovel, float), np.full(o, 0.3), np.asarray(owner), tolerance=tolerance,
                         k1=5.0, b=3.0)


def test_held_needs_a_track_in_range_the_goal_within_the_tolerance_and_no_headway():
    pos = [[0.0, 0.0]]
    ahead = [[0.0, -6.0]]                          # a walker 6 m away coming at 1.5 m/s
    assert _held(pos, [0.2], ahead, [[0.0, 1.5]], [-1]).tolist() == [True]
    assert _held(pos, [0.2], ahead, [[0.0, 1.5]], [-1], force=(0.3, 0.5)).tolist() == [False]  # closing
    assert _held(pos, [0.2], ahead, [[0.0, 1.5]], [-1], force=(0.0, 0.5)).tolist() == [True]   # sideways
    assert _held(pos, [0.3], ahead, [[0.0, 1.5]], [-1]).tolist() == [False]     # beyond the tolerance
    assert _held(pos, [0.2], ahead, [[0.0, -1.5]], [-1]).tolist() == [False]    # walking away: out of range
    assert _held(pos, [0.2], ahead, [[0.0, 0.0]], [-1]).tolist() == [False]     # standing 6 m off: > b
    assert _held(pos, [0.2], ahead, [[0.0, 1.5]], [1]).tolist() == [False]      # a robot, not a track
    assert _held(pos, [0.2], ahead, [[0.0, 1.5]], [-1], elliptic=False).tolist() == [False]  # circle of b
    assert _held(pos, [0.2], [[0.0, -2.0]], [[0.0, 0.0]], [-1], elliptic=False).tolist() == [True]
