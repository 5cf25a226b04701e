"""The wall rule budgets the time a command is in force from the pose it answers (planning/safety.py,
`RobotBatch.pose_age`): a command computed on an old pose, held a tick after that, stops short of the wall."""

from __future__ import annotations

import numpy as np
import pytest

from planning import safety
from planning.controller import Controller, ControllerParams, Tracks
from planning.grid import OccupancyGrid
from planning.kinematics import integrate

DT = 0.05
RADIUS = 0.2


def corner_grid() -> OccupancyGrid:
    occ = np.zeros((40, 40), bool)
    occ[:, :3] = True  # wall on the left (x < 0.3)
    occ[:3, :] = True  # and at the bottom (y < 0.3)
    return OccupancyGrid(occ, resolution=0.1)


def least_gap(late_ticks: int, budget: bool, steps: int = 200) -> float:
    """Least free distance [m] between the robot's disc and the corner's walls over a run in which every
    command answers the pose of ``late_ticks`` ticks before (the node's stale pose and the command's
    delivery) and is held for one tick; ``budget``: the step is told that age (`Controller.step`'s
    ``pose_age``)."""
    grid = corner_grid()
    # driven at the walls on purpose: no sightline stage re-aiming it at its path in front of them
    c = Controller(ControllerParams(mode="guided", eta_static=0.0, max_accel=1.0, sightline=False), grid)
    c.set_robot("r", radius=RADIUS, max_speed=1.0)
    c.set_path("r", np.array([[2.5, 2.5], [-1.0, -1.0]]))  # the goal lies beyond the corner
    pos, yaw, vel = np.array([[2.2, 2.2]]), np.zeros(1), np.array([[-0.7, -0.7]])
    seen = [np.r_[pos[0], yaw, vel[0]]] * (late_ticks + 1)  # the poses the controller gets, oldest first
    age = {"r": late_ticks * DT} if budget else None
    least = np.inf
    for k in range(steps):
        out = c.step(k * DT, {"r": seen[0]}, Tracks.empty(), DT, pose_age=age)
        pos, yaw, vel = integrate(pos, yaw, vel, out.cmd_xy, DT, diff_drive=np.zeros(1, bool),
                                  max_speed=np.ones(1), max_accel=1.0, max_yaw_rate=c.params.max_yaw_rate)
        seen = [*seen[1:], np.r_[pos[0], yaw, vel[0]]]
        least = min(least, float(pos[0].min()) - 0.3 - RADIUS)  # both walls: x = 0.3, y = 0.3
    return least


@pytest.mark.parametrize("late_ticks", [4, 6])  # 0.2 and 0.3 s: a loaded node (docs/safety.md)
def test_a_command_on_an_old_pose_stops_short_of_the_corner_when_its_age_is_budgeted(late_ticks):
    # one tick of hold from an old pose: into the wall (0.12 and 0.49 m with the rule that ignored the age)
    assert least_gap(late_ticks, budget=False) < 0.0
    # it settles at the wall gap, touching neither wall
    assert least_gap(late_ticks, budget=True) == pytest.approx(ControllerParams().safety_gap_walls, abs=0.01)


def test_a_shorter_lag_keeps_the_whole_gap_only_with_the_age():
    gap = ControllerParams().safety_gap_walls
    assert least_gap(3, budget=False) < gap - 0.025  # 0.15 s: 29 mm into the gap without it
    assert least_gap(3, budget=True) == pytest.approx(gap, abs=0.003)


def test_no_age_is_the_simulators_rule_bit_for_bit():
    assert least_gap(0, budget=True) == least_gap(0, budget=False) > 0.0


def test_wall_speed_with_an_age_stops_in_time():
    a = safety.WALL_BRAKE  # of max_accel = 1
    for D in (0.0, 0.01, 0.1, 1.0):
        for age in (0.0, 0.03, 0.2):
            b = float(safety.wall_speed(D, 1.0, DT, age))
            hold = DT + age  # held that long from the pose, then braked at a dt / hold
            assert b * b / (2.0 * a * DT / hold) + b * hold == pytest.approx(D, abs=1e-12)
    assert float(safety.wall_speed(0.1, 1.0, DT, 0.1)) < float(safety.wall_speed(0.1, 1.0, DT))
