"""The controller's per-robot store (planning/control/slots.py): every field declared once (issue 8)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planning.control import Controller, ControllerParams, ControllerState, RobotBatch, Tracks
from planning.control.slots import RobotSlots
from planning.control.state import slot_specs
from planning.errors import InvalidRequest


def test_columns_are_the_declared_fields_of_the_batch_and_the_state():
    s = RobotSlots(4)
    declared = set(slot_specs(RobotBatch)) | {f.name for f in dataclasses.fields(ControllerState)}
    assert set(s.cols) == declared
    assert {"pos", "vel", "yaw"}.isdisjoint(s.cols)  # measured each tick, never stored


def test_growth_and_widening_keep_every_robot_and_path():
    c = Controller(ControllerParams(mode="guided"))
    paths = {}
    for k in range(20):  # beyond the initial capacity of 8: two doublings
        c.set_robot(f"r{k}", radius=0.1 + 0.01 * k, max_speed=0.5)
        paths[f"r{k}"] = np.array([[0.0, k], [1.0, k]] + [[2.0 + j, k] for j in range(k % 5)])
        c.set_path(f"r{k}", paths[f"r{k}"])  # longer paths widen the waypoint columns
    assert c.slots.k == 6
    for rid, wp in paths.items():
        assert np.array_equal(c.path(rid), wp)
        assert c.slots["radius"][c.slots.slot(rid)] == pytest.approx(0.1 + 0.01 * int(rid[1:]))


def test_a_new_path_resets_exactly_the_carried_state():
    c = Controller(ControllerParams(mode="guided"))
    c.set_robot("r1", radius=0.2, max_speed=0.5)
    c.set_path("r1", np.array([[0.0, 0.0], [0.05, 0.0]]))
    out = c.step(0.0, {"r1": np.array([0.0, 0.0, 0.0, 0.0, 0.0])}, Tracks.empty(), 0.05)
    k = c.slots.slot("r1")
    assert out.state == ["reached"] and c.slots["reached"][k]
    c.set_path("r1", np.array([[0.0, 0.0], [5.0, 0.0]]))
    assert not c.slots["reached"][k] and np.isnan(c.slots["ref_pos"][k]).all()
    assert c.slots["anchor_index"][k] == 1 and c.slots["radius"][k] == 0.2  # the robot itself is kept


def test_gathered_state_of_fresh_robots_is_the_initial_state():
    s = RobotSlots(2)
    idx = np.array([s.add("a")[0], s.add("b")[0]])
    pos = np.array([[1.0, 2.0], [3.0, 4.0]])
    got, want = s.gather(idx, pos, 7.0), ControllerState.initial(pos, 7.0)
    for f in dataclasses.fields(ControllerState):
        a, b = getattr(got, f.name), getattr(want, f.name)
        assert a.dtype == b.dtype and np.array_equal(a, b), f.name


def test_unknown_robots_are_named():
    c = Controller(ControllerParams())
    with pytest.raises(InvalidRequest, match="^unknown robot 'ghost'$"):
        c.set_path("ghost", np.zeros((2, 2)))
    with pytest.raises(InvalidRequest, match="^pose for unknown robot 'ghost'$"):
        c.step(0.0, {"ghost": np.zeros(5)}, Tracks.empty(), 0.05)
