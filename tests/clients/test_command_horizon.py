"""The command's validity horizon: the safety layer says how long a command is safe, the robot brakes after.

Pure: `planning.safety.command_horizon` (the budget the wall rule bounded the command with),
`clients.command_filter.command_hold` / `stale_scale` (the robot side), and a `clients.sim_robot.SimFleet`
without a network fed real encoded commands (`clients.protocol.encode_command` with ``hold_s`` / ``brake``).
The closed loop: a robot driven straight at a wall by commands bounded with `planning.safety.wall_speed`
(each on a pose a hop old, with its age budgeted as the node does), and a worker that stalls once for
0.2-0.6 s in the middle of a tick (nothing comes meanwhile, and the command that tick computed arrives
only after the stall: a starved worker, docs/sharding.md "Crossing crowds").
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _wall_drive import DT, STEP, drive_at_wall  # tests/clients (on sys.path under pytest)

from clients import protocol as P  # noqa: N812
from clients.command_filter import STALE_DECEL, STALE_HOLD_S, command_hold, stale_scale
from clients.sim_robot import SimFleet, SimRobot
from planning.safety import WALL_BRAKE, command_horizon, wall_speed


def test_horizon_is_the_wall_rules_budget():
    # the hold and braking `wall_speed` solves with: b^2 / (2 brake) + b hold = D
    for age in (0.0, 0.03, 0.1, 0.4):
        hold, brake = command_horizon(DT, 2.0, age)
        b = float(wall_speed(0.5, 2.0, DT, age))
        assert float(hold) == pytest.approx(DT + age)
        assert b * b / (2 * float(brake)) + b * float(hold) == pytest.approx(0.5)
    assert float(command_horizon(DT, 2.0)[1]) == pytest.approx(2.0 * WALL_BRAKE)  # fresh pose: the full rate
    assert float(command_horizon(DT, 1.0, 5.0)[0]) == pytest.approx(DT + 1.0)    # capped as the rule is


def test_robot_side_hold_and_braking():
    # held until pose_t + hold_s on the robot's clock, then braked at the rule's rate or the robot's own
    hold, dec = command_hold(100.05, 100.0, 0.12, 1.3)
    assert float(hold) == pytest.approx(0.07) and float(dec) == 1.3
    hold, dec = command_hold(100.05, 100.0, 0.12, 0.3)
    assert float(dec) == STALE_DECEL                        # harder than the rule needs: its own rate
    s = stale_scale(np.full(3, 1.0), np.array([0.07, 0.17, 0.47]), timeout_s=0.5, hold_s=0.07, decel=1.3)
    np.testing.assert_allclose(s, [1.0, 0.87, 0.48])
    # arrived after its horizon (sent after a stall): braked from its arrival, as far as the rule has got
    hold, dec = command_hold(100.4, 100.0, 0.12, 1.3)
    assert float(stale_scale(np.array([1.0]), np.array([0.0]), timeout_s=0.5, hold_s=hold, decel=dec)[0]) \
        == pytest.approx(1.0 - 1.3 * 0.28)
    # no horizon (an older controller): as before it existed
    hold, dec = command_hold(100.05, math.nan, math.nan, math.nan)
    assert (float(hold), float(dec)) == (STALE_HOLD_S, STALE_DECEL)


def _drive_at_wall(fleet: SimFleet, **kw) -> float:
    def encode(t, cmd, seq, pose_t, hold_s, brake):
        return P.encode_command(t, cmd, 0.0, 0.0, 0.0, seq, pose_t=pose_t, hold_s=hold_s, brake=brake)
    return drive_at_wall(fleet, encode, P.cmd_key("r1"), **kw)


def _fleet(**kw) -> SimFleet:
    return SimFleet(None, [SimRobot("r1", 0.0, 0.0, max_speed=1.0)], rate_hz=1 / STEP, cmd_timeout=0.5,
                    follow_owner=False, record=False, **kw)


@pytest.mark.parametrize("stall_for", [0.2, 0.4, 0.6])
def test_a_stalled_worker_does_not_drive_its_robot_into_the_wall(stall_for):
    # max_accel 3 m/s^2: the wall rule counts on braking at up to 1.95 m/s^2, harder than the robots' own
    # 1 m/s^2 (at the default 1 m/s^2 it counts on 0.65 at most, and the robots' 1 m/s^2 covers it)
    stalls = np.arange(1.0, 2.6, 0.07)
    least_new = min(_drive_at_wall(_fleet(stale_hold_s=STALE_HOLD_S), max_accel=3.0, stall_at=s,
                                   stall_for=stall_for) for s in stalls)
    least_old = min(_drive_at_wall(_fleet(stale_hold_s=STALE_HOLD_S, use_horizon=False), max_accel=3.0,
                                   stall_at=s, stall_for=stall_for) for s in stalls)
    # with the horizon: within a robot cycle's travel at the last approach speed of the rule's bound
    assert least_new >= -1e-3, least_new
    if stall_for >= 0.4:  # the rule before it (hold 0.15 s from arrival, brake at 1 m/s^2) entered the wall
        assert least_old < -1e-2, (least_old, least_new)     # by 12 and 67 mm


def test_commands_in_time_are_not_braked():
    # a worker that keeps its schedule: every command arrives within its horizon, none is braked
    fleet = _fleet()
    least = _drive_at_wall(fleet, max_accel=1.0, stall_at=math.inf, stall_for=0.0)
    assert fleet.horizon_counts["with_horizon"] > 50
    assert fleet.horizon_counts["late_on_arrival"] == 0
    assert least >= -1e-3
