"""The node puts each command's validity horizon on the wire (`service.node_tick` `_horizons`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from clients import protocol as P  # noqa: N812
from planning.controller import ControllerParams
from planning.safety import command_horizon
from service.node_tick import TickMixin


def _node(*, safety: bool = True, predict: bool = False) -> SimpleNamespace:
    params = ControllerParams.from_dict("elliptic", safety=safety)
    return SimpleNamespace(_params=params, options=SimpleNamespace(predict_poses=predict))


def test_horizon_columns_are_the_wall_rules_budget():
    node = _node()
    ages = {"a": 0.03, "b": 0.2}
    hold, brake = TickMixin._horizons(node, SimpleNamespace(takes_age=True), ["a", "b", "~peer"], ages, 0.05)
    want_h, want_b = command_horizon(0.05, node._params.max_accel, np.array([0.03, 0.2, 0.0]))
    np.testing.assert_allclose(hold[:, 0], want_h)
    np.testing.assert_allclose(brake[:, 0], want_b)
    # on the wire, counted from the pose the command answers
    c = P.Command.decode(P.encode_command(1.0, 0.3, 0.0, 0.0, 0.0, 1, 0.9, "navigating", "w0",
                                          float(hold[0, 0]), float(brake[0, 0])))
    assert c.hold_s == pytest.approx(0.08) and c.brake == pytest.approx(float(want_b[0]))


def test_no_horizon_without_the_layer_or_for_a_plugin_and_full_braking_with_prediction():
    builtin, plugin, ages = SimpleNamespace(takes_age=True), SimpleNamespace(takes_age=False), {"a": 0.1}
    assert TickMixin._horizons(_node(safety=False), builtin, ["a"], ages, 0.05) == []
    assert TickMixin._horizons(_node(), plugin, ["a"], ages, 0.05) == []
    node = _node(predict=True)  # the rule stepped on predicted poses (age 0): it braked at the full rate
    hold, brake = TickMixin._horizons(node, SimpleNamespace(takes_age=True), ["a"], {"a": 0.1}, 0.05)
    assert float(hold[0, 0]) == pytest.approx(0.15)
    assert float(brake[0, 0]) == pytest.approx(float(command_horizon(0.05, node._params.max_accel)[1]))
    # a command without a pose_t carries no horizon (it counts from the pose)
    raw = P.encode_command(1.0, 0.3, 0.0, 0.0, 0.0, 1, None, None, "w0", 0.1, 0.3)
    assert P.Command.decode(raw).hold_s is None
