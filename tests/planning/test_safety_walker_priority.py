"""A walker's half-plane is relaxed only after every robot-robot ORCA line (planning/safety.py, `_solve`):
a person does not give way, two robots both can (docs/obstacles.md "A walker's line before the robots'").

Cut from ``lodestar bench traffic --only lifelong --robots 60 --full --obstacles 8 --maps narrow`` (seed 1,
coordination on, walkers 0.5-1.5 m/s, main 193adf7): at 771.3 s r016 stood in the cross aisle x = 23.25,
0.35 m west of the line walker o7 (1.36 m/s) walked north on, 1.7 m behind it, and its mode's command led
west, out of the lane. r033 stood 0.65 m to its west-north-west. The walker's line could not be met within
one tick's acceleration, so the program took the least-violating velocity for the walker's line *and*
the robots' ORCA lines together, and balanced the walker against r033's ORCA line: r016 left the lane at
0.1-0.2 m/s and o7 grazed it at 772.6 s (the run's only avoidable walker contact in 30 minutes).
"""

from __future__ import annotations

import numpy as np
from _safety_replay import RADIUS, closest_robots, replay  # tests/planning (on sys.path under pytest)

#: every robot within 2.5 m of r016 at 771.3 s: x, y [m], vx, vy [m/s] (the layer's input), ux, uy [m/s]
#: its mode's command
SCENE = np.array([
    (24.119, 9.879, +0.096, -0.491, +0.096, -0.491),  # r004
    (21.890, 10.563, +0.142, -0.054, +0.029, +0.038),  # r015
    (22.903, 9.094, -0.171, -0.022, -0.485, +0.121),  # r016
    (22.253, 8.449, +0.025, -0.052, -0.432, +0.113),  # r024
    (22.333, 9.348, -0.187, -0.202, +0.149, -0.477),  # r033
    (22.073, 6.853, -0.316, -0.388, -0.297, -0.402),  # r045
    (22.297, 10.239, -0.066, -0.290, +0.127, -0.216),  # r048
])
R016 = 2
#: the walkers within 5 m, walking the cross aisle's lane north (o3 ahead of r016, o7 behind it):
#: x, y [m], vx, vy [m/s]
WALKERS = np.array([(23.25, 12.972, 0.0, 0.7857), (23.25, 7.364, 0.0, 1.3571)])
O7 = 1




def test_a_robot_leaving_a_walkers_lane_is_not_held_in_it_by_a_neighbours_orca_line():
    traj, walkers = replay(SCENE, WALKERS, ["o3", "o7"], 3.0, accel=True)
    clearance = np.hypot(*(traj[:, R016] - walkers[:, O7]).T) - RADIUS - 0.3
    assert clearance.min() > 0.0, f"walker o7 touched r016: {clearance.min():.3f} m"
    # the walker did come by (the scene is the one that went wrong, not a quieter one)
    assert clearance.min() < 0.15
    closest = closest_robots(traj)
    assert closest >= 2 * RADIUS, f"robots touched: {closest:.3f} m between centres"
