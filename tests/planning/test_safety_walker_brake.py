"""Where a walker's line cannot be met, the safety layer brakes towards the walker before it steps sideways
(planning/safety.py, `_solve`'s fallback, `_brake_lines`).

Cut from ``lodestar bench traffic --only lifelong --robots 60 --full --obstacles 8 --maps warehouse`` (seed 1,
coordination off, walkers 0.5-1.5 m/s, main 5668d73; docs/obstacles.md "Walker contacts on the per-robot goal
draw, traced", #3): at 1107.9 s r035 stood 0.07 m west of the line walker o6 (1.21 m/s) walked south on,
3.8 m ahead of it, drifting north, its mode's command leading south-west, out of the lane. r050 was 0.56 m to
its west and r054 0.63 m to its south, both driving north and not giving way. The walker's line could not be
met within one tick's acceleration, so the program took the least-violating velocity, which moved one tick's
acceleration along the line's normal and never braked the northward speed the robot had, while the robot
contact rule (hard) kept the neighbours' push: r035 drove into the walker at 0.23 m/s and touched it at
1109.90 s, 0.153 m deep.
"""

from __future__ import annotations

import numpy as np
from _safety_replay import RADIUS, replay  # tests/planning (on sys.path under pytest)

#: r035 and its neighbours at 1107.9 s: x, y [m], vx, vy [m/s] (the layer's input), ux, uy [m/s] the mode's
#: command
SCENE = np.array([
    (23.684, 8.126, +0.084, +0.134, -0.272, -0.420),  # r035
    (23.167, 7.900, -0.012, +0.500, +0.471, +0.169),  # r050
    (23.677, 7.501, -0.163, +0.306, -0.388, +0.293),  # r054
])
#: walker o6 walking the aisle x = 23.75 south: x, y [m], vx, vy [m/s]
WALKERS = np.array([(23.75, 11.893, 0.0, -1.2143)])


def test_a_robot_whose_walker_line_cannot_be_met_brakes_rather_than_drive_into_the_walker():
    from bench.traffic import lifelong_map

    grid, _ = lifelong_map("warehouse")
    # r035 drives the layer's command; r050 and r054 drive on as measured (in the run they did not give way)
    traj, walkers = replay(SCENE, WALKERS, ["o6"], 4.0, accel=True, grid=grid,
                           driven=np.array([True, False, False]))
    clearance = np.hypot(*(traj[:, 0] - walkers[:, 0]).T) - RADIUS - 0.3
    assert clearance.min() > 0.0, f"walker o6 touched r035: {clearance.min():.3f} m"
    # the walker did come by (the scene is the one that went wrong, not a quieter one): within 0.6 m
    assert clearance.min() < 0.6
    assert walkers[-1, 0, 1] < traj[0, 0, 1]
    # and braking did not push r035 into a neighbour
    gaps = np.hypot(*(traj[:, 1:] - traj[:, :1]).transpose(2, 0, 1))
    assert gaps.min() >= 2 * RADIUS, f"robots touched: {gaps.min():.3f} m between centres"
