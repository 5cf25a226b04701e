"""The evasion passes a track on the robot's own side of its line of travel, never across it in front
(`planning.evasion.evade`; docs/obstacles.md "Walker contacts on the per-robot goal draw, traced").

The scenes are cut from the walker runs of ``/work/wt/tools/runw.py`` (60 robots, 8 walkers at 0.5-1.5 m/s,
seed 1), main 5668d73: one robot, the walker, the walls (and r031 beside r005), each from the robot's and
the walker's positions at the cut, the robot's goal where it next stopped.

- warehouse, coordination on, r005 x o8 at 745.15 s: o8 (1.5 m/s) turned round at the east aisle's north
  end at 742.0 s, 3.9 m north of r005, which was crossing the lane behind it towards its goal to the
  south-east. The evasion chose south-east, in front of the walker; the robot raced it south inside its
  band and was grazed.
- narrow, coordination off, r001 x o7 at 1315.05 s: o7 (1.36 m/s) came north up the cross aisle x = 23.25;
  from 1311.0 s the evasion sent r001 west at 0.5 m/s across the aisle, 3-4 m in front of the walker, then
  back into the corner at the lane's end, where the walker reached it.
"""

from __future__ import annotations

import numpy as np

from planning.evasion import _collision_cost

R_ROBOT, R_OBST = 0.25, 0.3


def _side_cost(cand, rel, ovel, side, own, horizon=4.8):
    """The side part of `_collision_cost` for candidates ``cand`` (K, 2) of one robot against one obstacle
    (``rel`` robot minus obstacle [m], ``ovel`` [m/s]) committed on ``side``: committed minus not."""
    def cost(key):
        out = np.zeros((1, len(cand)))
        _collision_cost(np.asarray(cand, float)[None], np.zeros(1, np.int64), np.zeros(1, np.int64),
                        np.asarray([rel], float), np.asarray([0.6]), np.asarray([ovel], float),
                        np.asarray([7], np.int64), np.asarray([key], np.int64), np.asarray([side], np.int64),
                        np.asarray([horizon]), np.asarray([own]), out)
        return out[0]
    return list(cost(7) - cost(8))


def test_a_candidate_across_a_tracks_line_ahead_of_it_costs_the_wrong_side():
    # a walker 4 m south coming north at 1.4 m/s; the robot 0.7 m east of its line
    rel, o = (0.7, 4.0), (0.0, 1.4)
    west, east, wait, behind = (-0.5, 0.0), (0.5, 0.0), (0.0, 0.0), (-0.2, 0.0)
    # across its line ahead of it (at 1.4 s, 2.0 m ahead) costs; away, waiting, or across behind it (at
    # 3.5 s, 0.9 m behind) does not
    assert _side_cost([west, east, wait, behind], rel, o, side=-1, own=True) == [3.0, 0.0, 0.0, 0.0]
    # the old rule: the side of the west command's miss vector (-1) made the crossing the right side
    assert _side_cost([west, east], rel, o, side=-1, own=False) == [0.0, 3.0]
    # once it has gone by, its line is behind it: free
    assert _side_cost([west], (0.7, -1.0), o, side=-1, own=True) == [0.0]
    # a robot on the line, or a standing track (own False: `_own_side_tracks`), keeps the committed side
    assert _side_cost([west, east], (0.0, 4.0), o, side=-1, own=True) == [0.0, 3.0]
    assert _side_cost([west, east], rel, (0.0, 0.0), side=-1, own=False) == [0.0, 3.0]


def _scene(map_name, robots, walker, duration):
    from bench.traffic import lifelong_map
    from planning.scenario import ObstacleSpec, RobotSpec, Scenario
    from planning.simulate import run_scenarios

    grid, _ = lifelong_map(map_name)
    specs = tuple(RobotSpec(rid, start, goal, 0.5, R_ROBOT) for rid, start, goal in robots)
    oid, start, waypoints, speed = walker
    o = ObstacleSpec(oid, R_OBST, start=start, waypoints=waypoints, speed=speed, loop=True)
    res = run_scenarios([Scenario(oid, grid, 0.05, duration, "predictive", 20.0, {}, specs, (o,))])[0]
    log = res.log
    gap = np.hypot(*(log.pos[:, 0, :] - log.track_pos[:, 0]).T) - R_ROBOT - R_OBST
    return res, log, gap


def test_r005_does_not_race_a_fast_walker_down_its_lane():
    # warehouse at 739.0 s: o8 walking north up the east aisle x = 34.6, turning round at y = 23.0 at 742.0 s
    north = ((34.6, 23.0), (34.6, 2.0))
    res, log, gap = _scene("warehouse", [("r005", (33.41, 18.85), (35.04, 10.33)),
                                         ("r031", (33.22, 16.72), (34.17, 19.8))],
                           ("o8", (34.6, 18.5), north, 1.5), 8.0)
    assert all(r.obstacle_collisions == 0 and r.wall_collisions == 0 for r in res.robots)
    t = log.t + 739.0
    coming = (t > 742.0) & (log.track_pos[:, 0, 1] > log.pos[:, 0, 1])   # o8 turned, still north of r005
    assert coming.any() and np.nanmin(gap) < 1.0                          # o8 did come by
    # the old rule (main 5668d73): south in o8's band in front of it, 0.14 m; the new: back west, 0.39 m
    assert np.nanmin(gap) > 0.25, np.nanmin(gap)


def test_r001_waits_beside_the_cross_aisle_instead_of_crossing_in_front_of_the_walker():
    # narrow at 1310.0 s: o7 coming north up the cross aisle x = 23.25 to its end at y = 23.1
    north = ((23.25, 23.1), (23.25, 1.85))
    res, log, gap = _scene("narrow 0.9 m aisles", [("r001", (24.44, 22.2), (10.65, 22.75))],
                           ("o7", (23.25, 15.96), north, 1.3571428571428572), 6.0)
    r = res.robots[0]
    assert r.obstacle_collisions == 0 and r.wall_collisions == 0
    coming = log.track_pos[:, 0, 1] < log.pos[:, 0, 1] - 1.0             # o7 south of r001, coming north
    off = np.abs(log.pos[:, 0, 0] - 23.25)                                # r001's offset from o7's line
    # the old rule (main 5668d73): across the aisle in front of o7 (0.06 m off its line, o7 2 m away), then
    # back into the corner at the lane's end; the new: r001 waits east of the aisle (0.9 m off; 1.2 m gap)
    assert coming.any() and off[coming].min() > R_ROBOT + R_OBST, off[coming].min()
    assert np.nanmin(gap) > 0.25, np.nanmin(gap)
