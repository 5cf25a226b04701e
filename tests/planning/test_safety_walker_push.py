"""A walker must not push one robot into another through the safety layer (planning/safety.py).

Cut from ``lodestar bench traffic --only lifelong --robots 60 --duration 600 --obstacles 8 --maps narrow``
(seed 1, walkers 0.5-1.5 m/s; docs/obstacles.md "A walker pushed one robot into another"): at 164.5 s
r037 ran north in the cross aisle x = 30.25 ahead of walker o4 (0.93 m/s) that caught it, and fled west
into r043, which stood at the rack end, boxed in by walls and r054. The walker's in-contact half-plane
asked for a ~3.6 m/s change; the least-violating program then relaxed every robot-pair half-plane up to
that violation, and the pair touched 0.75 s later (0.375 m between centres, radii 0.25 m).
"""

from __future__ import annotations

import numpy as np
from _safety_replay import RADIUS, closest_robots, replay  # tests/planning (on sys.path under pytest)

#: every robot within 2.5 m of r037 at 164.5 s: x, y [m], vx, vy [m/s] measured, ux, uy [m/s] its command
SCENE = np.array([
    (29.313, 4.823, +0.317, -0.136, +0.500, -0.009),  # r028
    (30.048, 7.068, -0.236, +0.441, -0.482, +0.133),  # r037
    (29.312, 6.326, +0.056, +0.139, -0.078, +0.126),  # r042
    (29.300, 7.599, -0.000, -0.112, +0.073, -0.495),  # r043
    (29.302, 9.119, -0.046, -0.078, -0.004, -0.272),  # r053
    (29.822, 7.564, -0.093, +0.471, -0.500, +0.004),  # r054
])
#: walkers o4 and o8 walking their lanes: x, y [m], vx, vy [m/s]
WALKERS = np.array([(30.25, 6.552, 0.0, 0.9286), (30.25, 10.1, 0.0, -1.5)])




def test_a_walker_catching_a_robot_does_not_push_it_into_another():
    traj, walkers = replay(SCENE, WALKERS, ["o4", "o8"], 2.0, accel=False)
    closest = closest_robots(traj)
    assert closest >= 2 * RADIUS, f"robots touched: {closest:.3f} m between centres"
    # the walker did catch r037 (the scene is the one that went wrong, not a quieter one)
    w = np.hypot(*(traj[:, 1] - walkers[:, 0]).T)
    assert w.min() < RADIUS + 0.3 + 0.05
