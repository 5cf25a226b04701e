"""The node hands each robot's pose age to the wall rule (service/node_tick.py `_pose_ages`,
service/node_state.py `MapControl.step`); a plugin controller whose step takes no ages still runs
(docs/safety.md)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planning.control import ControllerParams, StepOutput, Tracks, register_controller
from planning.control import plugins as plugins_module
from planning.grid import OccupancyGrid
from service.node_state import MapControl
from service.node_tick import TickMixin


def _wall_grid() -> OccupancyGrid:
    occ = np.zeros((20, 40), bool)
    occ[:, :3] = True  # a wall at x < 0.3
    return OccupancyGrid(occ, resolution=0.1)


def _command_x(pose_age: dict[str, float] | None) -> float:
    """The x command [m/s] of a robot 0.5 m from a wall, driving at it at 0.6 m/s (a fresh controller)."""
    mc = MapControl(_wall_grid(), ControllerParams(mode="guided", eta_static=0.0))
    assert mc.takes_age
    mc.ctrl.set_robot("r", radius=0.2, max_speed=1.0)
    mc.ctrl.set_path("r", np.array([[1.5, 1.0], [-1.0, 1.0]]))  # the goal lies beyond the wall
    pose = {"r": np.array([1.0, 1.0, np.pi, -0.6, 0.0])}
    return float(mc.step(0.0, pose, Tracks.empty(), 0.05, pose_age).cmd_xy[0, 0])


def test_an_older_pose_gets_a_slower_command_towards_the_wall():
    fresh = _command_x(None)
    assert _command_x({"r": 0.0}) == fresh  # age 0: the simulator's rule
    assert -_command_x({"r": 0.1}) < -fresh - 0.01  # an old pose: the layer brakes harder towards the wall


class _Ageless:
    """A plugin controller whose step has the protocol's four arguments only."""

    def __init__(self, params, grid=None, **options):
        pass

    def set_robot(self, robot_id, **kw):
        pass

    def set_path(self, robot_id, waypoints):
        pass

    def remove_robot(self, robot_id):
        pass

    def step(self, t, poses, tracks, dt):
        return StepOutput.of(list(poses), np.zeros((len(poses), 2)))


@pytest.fixture
def ageless():
    before = dict(plugins_module._FACTORIES)
    register_controller("ageless", _Ageless)
    yield "ageless"
    plugins_module._FACTORIES.clear()
    plugins_module._FACTORIES.update(before)


def test_a_plugin_step_without_ages_is_called_without_them(ageless):
    mc = MapControl(_wall_grid(), ControllerParams(), ageless)
    assert not mc.takes_age
    out = mc.step(0.0, {"r": np.zeros(5)}, Tracks.empty(), 0.05, {"r": 0.2})
    assert out.ids == ["r"]


class _Tick(TickMixin):
    def __init__(self, rx: dict[str, float], last_tick_s: float):
        self._robots = {k: SimpleNamespace(pose_rx=v) for k, v in rx.items()}
        self.options = SimpleNamespace(rate_hz=20.0, command_delay_s=0.025)
        self.stats = SimpleNamespace(last_tick_s=last_tick_s)


def test_pose_ages_are_receipt_age_plus_tick_plus_delivery():
    node = _Tick({"a": 10.0, "b": 10.04}, last_tick_s=0.01)
    ages = node._pose_ages({"a": None, "b": None}, now=10.05)
    assert ages == pytest.approx({"a": 0.05 + 0.01 + 0.025, "b": 0.01 + 0.01 + 0.025})
    slow = _Tick({"a": 10.0}, last_tick_s=0.3)._pose_ages({"a": None}, now=10.05)  # a tick: at most a period
    assert slow["a"] == pytest.approx(0.05 + 0.05 + 0.025)
