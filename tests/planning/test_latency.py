"""Latency compensation (`planning.control.latency.predict_poses`)."""

from __future__ import annotations

import numpy as np
import pytest

from planning.control.latency import MAX_HORIZON_S, predict_poses
from planning.kinematics import integrate


def test_zero_latency_is_the_identity_and_a_copy() -> None:
    poses = np.array([[1.0, 2.0, 0.3, 0.4, -0.2], [0.0, 0.0, 0.0, 0.0, 0.0]])
    out = predict_poses(poses, 0.0, 0.0)
    np.testing.assert_array_equal(out, poses)
    assert out is not poses
    out[0, 0] = 9.0
    assert poses[0, 0] == 1.0


def test_each_robot_advanced_by_its_own_age_plus_the_delay() -> None:
    poses = np.array([[1.0, 2.0, 0.3, 0.4, -0.2], [5.0, 5.0, 1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.3, 0.0]])
    out = predict_poses(poses, np.array([0.03, 0.0, -0.01]), 0.02)
    np.testing.assert_allclose(out[:, 0:2], [[1.0 + 0.4 * 0.05, 2.0 - 0.2 * 0.05],
                                            [5.0, 5.0 + 0.5 * 0.02],
                                            [0.3 * 0.01, 0.0]])  # a negative age counts as 0: 0.01 s
    np.testing.assert_array_equal(out[:, 2:], poses[:, 2:])  # heading and velocity as reported


def test_matches_the_motion_model_it_compensates() -> None:
    """A holonomic robot holding its velocity for the horizon ends where the prediction puts it."""
    pos, vel = np.array([[1.0, 1.0]]), np.array([[0.35, -0.2]])
    moved = integrate(pos, np.zeros(1), vel, vel.copy(), 0.075, diff_drive=np.zeros(1, bool),
                      max_speed=np.full(1, 0.5), max_accel=None, max_yaw_rate=np.full(1, 2.0))
    pred = predict_poses(np.column_stack([pos, [0.0], vel]), 0.05, 0.025)
    np.testing.assert_allclose(pred[:, 0:2], moved.pos, atol=1e-12)


def test_horizon_is_capped() -> None:
    out = predict_poses(np.array([[0.0, 0.0, 0.0, 1.0, 0.0]]), 10.0, 0.0)
    assert out[0, 0] == pytest.approx(MAX_HORIZON_S)


@pytest.mark.parametrize(("poses", "age", "delay", "match"), [
    (np.zeros((2, 4)), 0.0, 0.0, "shape"),
    (np.zeros((2, 5)), np.zeros(3), 0.0, "age_s"),
    (np.zeros((2, 5)), 0.0, -0.1, "delay_s"),
    (np.zeros((2, 5)), 0.0, float("nan"), "delay_s"),
])
def test_bad_input_named(poses: np.ndarray, age: object, delay: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        predict_poses(poses, age, delay)  # type: ignore[arg-type]
