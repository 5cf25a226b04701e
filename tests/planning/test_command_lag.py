"""The control law brakes at its full rate when the measured velocity lags the commands (issue 12).

A live robot's pose leaves before the last command reached it; when a tick's command arrives after the
robot's next control cycle (a long tick, a loaded box) the velocity the controller sees is two commands old.
Anchored on that measurement, the acceleration limit repeated the old step instead of adding one: a robot
braking for a wall slowed at half ``max_accel`` and drove into it (the wall contacts of ``lodestar bench
failover --routes cross``, docs/sharding.md). `planning.control.pipeline.velocity_reference` anchors the
limit on the last command while it is consistent with the measurement.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from clients.geometry import clearance
from planning.control.state import ControllerState
from planning.controller import Controller, ControllerParams, Tracks
from planning.grid import OccupancyGrid

DT = 0.05


def _wall_run(lag: int, *, v0: float = 1.0, radius: float = 0.2, ticks: int = 100) -> float:
    """A robot driving at ``v0`` along a path through a wall at x = 4 m (only the safety layer stops it),
    each tick seeing the pose ``lag`` steps old (1: the robot reports the command it drives, the ideal
    loop). Returns the least clearance of the disc's centre to the wall [m]."""
    occ = np.zeros((40, 60), bool)
    occ[:, 40:] = True
    grid = OccupancyGrid(occ, resolution=0.1)
    ctrl = Controller(ControllerParams(), grid)
    ctrl.set_robot("a", radius=radius, max_speed=1.0)
    ctrl.set_path("a", np.array([[0.5, 2.0], [5.5, 2.0]]))
    pos, vel = np.array([1.0, 2.0]), np.array([v0, 0.0])
    states = [(pos.copy(), vel.copy())] * (lag + 1)
    least = np.inf
    for k in range(ticks):
        mp, mv = states[-lag]
        out = ctrl.step(k * DT, {"a": np.array([mp[0], mp[1], 0.0, mv[0], mv[1]])}, Tracks.empty(), DT)
        vel = np.asarray(out.cmd_xy[0], float)  # the robot drives it from its next step on
        pos = pos + vel * DT
        states.append((pos.copy(), vel.copy()))
        least = min(least, float(clearance(grid, pos[None], max_range=1.0)[0]))
    return least


@pytest.mark.parametrize("lag", [1, 2, 3])
@pytest.mark.parametrize("v0", [1.0, 0.6])
def test_a_lagging_pose_does_not_drive_the_robot_into_a_wall(lag: int, v0: float) -> None:
    least = _wall_run(lag, v0=v0)
    # before the fix: lag 2 and 3 drove the centre onto the wall (least clearance 0.000); lag 1 kept 0.30 m.
    # After it 0.31 / 0.28 / 0.26 m. (With a lag the robot then rocks before the wall, pulled by a path
    # through it and held off by the layer: delayed position feedback, never a contact.)
    assert least > 0.2 + 0.02, f"lag {lag}, v0 {v0}: the disc came within {least - 0.2:.3f} m of the wall"


def test_the_reference_is_the_measurement_when_the_robot_did_not_follow() -> None:
    """Pushed, stopped on its own, no command yet, or another worker's robot (no path): the measurement."""
    from planning.control.pipeline import CMD_LAG_TICKS, velocity_reference

    n = 4
    p = ControllerParams()
    robots = SimpleNamespace(max_speed=np.ones(n), n_waypoints=np.array([2, 2, 2, 0]),
                              obstacle_only=None)  # what it reads
    st = ControllerState.initial(np.zeros((n, 2)), 0.0)
    lim = CMD_LAG_TICKS * p.max_accel * DT
    prev = np.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0]])
    vel = np.array([[0.5 - 0.5 * lim, 0.0], [0.5 - 2.0 * lim, 0.0], [0.45, 0.0], [0.45, 0.0]])
    st = ControllerState(**{**st.__dict__, "cmd": prev, "cmd_t": np.array([1.0, 1.0, 0.5, 1.0])})
    ref = velocity_reference(p, robots, st, vel, 1.0 + DT, DT)
    np.testing.assert_allclose(ref[0], prev[0])  # follows, late: the command
    np.testing.assert_allclose(ref[1], vel[1])   # far from its command (pushed, blocked): the measurement
    np.testing.assert_allclose(ref[2], vel[2])   # the command is 11 ticks old
    np.testing.assert_allclose(ref[3], vel[3])   # no path: not commanded by this controller
    none = velocity_reference(p, robots, ControllerState.initial(np.zeros((n, 2)), 0.0), vel, 1.0, DT)
    np.testing.assert_allclose(none, vel)      # no command yet
