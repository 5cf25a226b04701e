"""A goal at a passage's mouth between two rack ends is reached (issue 10; the controller's static field).

Narrow-aisle map, 60 robots, 30 min, seed 1 (main at c514929): 5 robots had 30 s windows of 37-76 s at
(24.2-24.7, 18.1-18.3), all with the goal (24.45, 18.15), 0.07 m west of the west mouth of aisle 33
(24.52, 18.15). Traced, the robot stood 0.12 m short of that goal, "navigating", for 15 s with nobody
near: the static map's repulsion from the two rack ends balanced the attraction outside the controller's
``goal_tolerance`` (0.1 m), so it never arrived, stood in the mouth's lane and was cleared off it
(`planning.traffic.lanes`) whenever the aisle was used, and the next robot sent to that goal
queued behind it. A lone robot without coordination stopped there too (0.118 m), so no coordinator rule
could make the goal reachable: the static repulsion now fades within ``rho0_static`` of the goal
(`planning.control.pipeline.forces`). Of the bench's 400 task points of that run this was the only one a
lone robot did not reach (docs/traffic-rounds.md, "The goal at aisle 33's mouth").
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.traffic import RADIUS, SPEED, lifelong_world
from planning.controller import ControllerParams, ControllerState, RobotBatch, Tracks, static_field, step
from planning.scenario import RobotSpec, Scenario, grid_from_rects
from planning.simulate import run_scenarios

GOAL = (24.45, 18.15)


@pytest.mark.parametrize("coordination", [False, True])
@pytest.mark.parametrize("start", [(22.6, 16.5), (22.6, 19.5)])
def test_a_robot_reaches_a_goal_between_two_rack_ends_at_an_aisles_mouth(start, coordination):
    grid = lifelong_world("narrow")
    sc = Scenario("goal at a mouth", grid, 0.05, 20.0, "predictive", 20.0, {},
                  (RobotSpec("r0", start, GOAL, SPEED, RADIUS),), ())
    res = run_scenarios([sc], coordination=coordination)[0]
    d = np.hypot(*(res.log.pos[:, 0] - np.asarray(GOAL)).T)
    assert res.robots[0].reached, f"stopped {d[-1]:.3f} m from the goal"
    assert d[-1] <= 0.1 + 1e-9
    assert res.robots[0].wall_collisions == 0


def test_the_fade_is_finite_without_a_static_range_at_the_goal():
    # rho0_static = 0 (no wall repulsion) is a valid setting: a robot standing on its goal then divided 0 / 0
    f = static_field(grid_from_rects(10, 6, 0.1, (0, 0), [(4, 0, 5, 4)]))
    goal = np.array([[3.6, 2.0]])
    batch = RobotBatch(pos=goal.copy(), vel=np.zeros((1, 2)), yaw=np.zeros(1), radius=np.full(1, RADIUS),
                       max_speed=np.full(1, SPEED), diff_drive=np.zeros(1, bool),
                       waypoints=np.repeat(goal[:, None, :], 2, axis=1), n_waypoints=np.full(1, 2),
                       remaining=np.zeros((1, 2)), failed=np.zeros(1, bool), key=np.arange(1))
    params = ControllerParams(mode="predictive", rho0_static=0.0)
    with np.errstate(invalid="raise", divide="raise"):
        res = step(params, batch, ControllerState.initial(batch.pos, 0.0), Tracks.empty(), t=0.0, dt=0.05,
                   field=f)
    assert np.isfinite(res.f_static).all() and np.isfinite(res.cmd_xy).all()
