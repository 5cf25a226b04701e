"""The safety layer passes a track on the robot's own side, never across its path in front of it
(planning/safety_lines.py; docs/obstacles.md "Robots raced the walkers").

Cut from ``lodestar bench traffic --only lifelong --robots 60 --duration 600 --obstacles 8 --maps narrow``
(seed 1, coordination on, walkers 0.5-1.5 m/s): at 8 s r026 stood at (24.16, 11.58), 0.9 m east of the
cross aisle x = 23.25 that walker o3 (0.79 m/s) walked north behind it, on its way north-west across the
lane. The mode's command stepped east, out of the lane; the layer's half-plane for o3, the head-on rule's
right leg (the relative velocity pointed straight at the walker), sent it west into the lane, 0.05 m/s
more every other tick, until the walker caught it at 14.75 s (0.03 m off the walker's line).
"""

from __future__ import annotations

import numpy as np

from planning.safety_lines import _det, _vo_line, track_side

R_ROBOT, R_OBST = 0.25, 0.3
#: the layer's combined radius for a track (radii, a fifth of the gap as contact) and the pair horizon
#: (`planning.safety_pairs._pair_horizon`: 2 (r_i + r_o + gap) / max_speed = 2.4 s)
R0 = R_ROBOT + R_OBST + 0.2 * 0.05
TAU = 2.0 * (R_ROBOT + R_OBST + 0.05) / 0.5


def _line(rel, v, w, own):
    """Line of `_vo_line` for a robot at the origin moving at v, a track at ``rel`` moving at w."""
    L = np.zeros((1, 4))
    _vo_line(L, 0, rel[0], rel[1], v[0] - w[0], v[1] - w[1], R0 + 0.05, R0, TAU, 0.05, 1.0, v[0], v[1], own)
    return L[0]


def _allows(line, v):
    return _det(line[2], line[3], line[0] - v[0], line[1] - v[1]) <= 1e-9


def test_the_leg_keeps_the_robot_on_its_side_of_the_tracks_path():
    # r026 at 9.65 s: robot 0.8 m east of the lane, walker 2.3 m behind it walking north
    rel, v, w = (-0.80, -2.32), (-0.155, 0.401), (0.0, 0.79)
    assert track_side(*rel, *w) == 1.0
    robot_rule = _line(rel, v, w, 0.0)            # the robot-pair rule: the head-on right leg, into the lane
    track_rule = _line(rel, v, w, track_side(*rel, *w))
    east = (0.297, 0.127)                          # the mode's command: out of the lane
    assert not _allows(robot_rule, east) and _allows(track_rule, east)
    # a robot west of the same walker gets the mirror image: out of the lane to the west
    assert track_side(0.80, -2.32, *w) == -1.0
    west = _line((0.80, -2.32), (0.155, 0.401), w, -1.0)
    assert _allows(west, (-0.297, 0.127)) and not _allows(west, (0.297, 0.127))
    # crossing: a robot west of a lane with a walker coming south at it waits (west), never cuts across
    rel, v, w = (0.6, 2.3), (0.327, -0.378), (0.0, -1.21)
    assert track_side(*rel, *w) == 1.0
    cross = _line(rel, v, w, 1.0)
    assert _allows(cross, (-0.2, -0.3)) and not _allows(cross, (0.35, -0.3))
    # a standing track, or a robot on its line: no side, the nearest boundary as for robots
    assert track_side(-0.8, -2.3, 0.0, 0.0) == 0.0 and track_side(0.0, -2.3, 0.0, 0.79) == 0.0


def test_a_robot_beside_a_walkers_lane_steps_out_of_it_instead_of_into_it():
    from bench.traffic import lifelong_map
    from planning.scenario import ObstacleSpec, RobotSpec, Scenario
    from planning.simulate import run_scenarios

    grid, _ = lifelong_map("narrow")
    robot = RobotSpec("r026", (24.16, 11.58), (22.5, 20.0), 0.5, R_ROBOT)
    north, south = ((23.25, 23.1), (23.25, 1.85)), ((23.25, 1.85), (23.25, 23.1))
    o3 = ObstacleSpec("o3", R_OBST, start=(23.25, 8.24), waypoints=north, speed=0.7857, loop=True)
    o7 = ObstacleSpec("o7", R_OBST, start=(23.25, 11.98), waypoints=south, speed=1.357, loop=True)
    sc = Scenario("r026", grid, 0.05, 16.0, "predictive", 20.0, {}, (robot,), (o3, o7))
    res = run_scenarios([sc])[0]
    log = res.log
    gap = np.hypot(*(log.pos[:, 0, None, :] - log.track_pos).transpose(2, 0, 1)) - R_ROBOT - R_OBST
    assert res.robots[0].obstacle_collisions == 0 and res.robots[0].wall_collisions == 0
    assert np.nanmin(gap) > 0.2, np.nanmin(gap, axis=0)   # 0.365 m; before: -0.353 m (o3 struck it at 7.4 s)
    assert np.nanmin(gap[:, 0]) < 1.0                      # o3 did come by (the scene that went wrong)
    assert log.pos[:, 0, 1].max() > 15.0                   # and the robot went on north beside the lane
