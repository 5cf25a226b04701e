"""A robot without fresh commands brakes on its own (clients.command_filter.stale_scale), issue 12."""

from __future__ import annotations

import numpy as np
import pytest

from clients.command_filter import STALE_DECEL, STALE_HOLD_S, stale_scale
from clients.sim_robot import SimFleet, SimRobot


def test_hold_then_brake_then_stopped_by_the_timeout() -> None:
    speed = np.full(5, 0.8)
    age = np.array([0.0, STALE_HOLD_S, STALE_HOLD_S + 0.2, 0.49, np.inf])
    got = stale_scale(speed, age, timeout_s=0.5)
    want = [1.0, 1.0, (0.8 - STALE_DECEL * 0.2) / 0.8, (0.8 - STALE_DECEL * (0.49 - STALE_HOLD_S)) / 0.8, 0.0]
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert stale_scale(np.zeros(1), np.zeros(1), timeout_s=0.5)[0] == 1.0  # a zero command stays zero
    # hold until the timeout: the robots' behaviour before the rule
    old = stale_scale(speed[:2], np.array([0.5, 0.51]), timeout_s=0.5, hold_s=0.5)
    np.testing.assert_allclose(old, [1, 0])


@pytest.mark.parametrize("hold", [None, STALE_HOLD_S])
def test_a_sim_robot_that_loses_its_commands_stops_short(hold: float | None) -> None:
    f = SimFleet(None, [SimRobot("r1", 0.0, 0.0, max_speed=1.0)], rate_hz=50.0, cmd_timeout=0.5,
                 stale_hold_s=hold)
    f.step(now=0.0)
    f.apply_command("r1", vx=1.0, vy=0.0, v=0.0, w=0.0, now=0.0)
    for k in range(1, 60):
        f.step(now=k / 50.0)
    x = float(f.positions[0, 0])
    if hold is None:  # coasts at full speed until the timeout
        assert x == pytest.approx(0.5, abs=0.021)
    else:  # holds, then brakes at STALE_DECEL: 0.15 + 0.35 - 0.35^2 / 2 (stopped by the timeout)
        assert x == pytest.approx(STALE_HOLD_S + 0.35 - STALE_DECEL * 0.35 ** 2 / 2, abs=0.021)
        assert x < 0.45
    assert f.velocities.tolist() == [[0.0, 0.0]]
