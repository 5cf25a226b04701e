"""Holonomic and differential-drive integration (planning/kinematics.py; issue 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.kinematics import heading_command, integrate


def test_holonomic_moves_by_the_command_and_keeps_its_yaw():
    p, y, v = integrate(
        np.array([[1.0, 2.0]]), np.array([0.3]), np.zeros((1, 2)), np.array([[0.5, -0.2]]), 2.0
    )
    np.testing.assert_allclose(p, [[2.0, 1.6]])
    np.testing.assert_allclose(y, [0.3])
    np.testing.assert_allclose(v, [[0.5, -0.2]])


def test_speed_and_acceleration_limits():
    p, _, v = integrate(
        np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.array([[3.0, 4.0]]), 0.1, max_speed=1.0
    )
    np.testing.assert_allclose(v, [[0.6, 0.8]])
    _, _, v = integrate(
        np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.array([[1.0, 0.0]]), 0.1, max_accel=2.0
    )
    np.testing.assert_allclose(v, [[0.2, 0.0]])


def test_diff_drive_straight_and_exact_arc():
    p, y, v = integrate(
        np.zeros((1, 2)),
        np.array([math.pi / 2]),
        np.zeros((1, 2)),
        np.array([[1.0, 0.0]]),
        0.5,
        diff_drive=True,
    )
    np.testing.assert_allclose(p, [[0.0, 0.5]], atol=1e-12)
    # a full circle of radius v / w in 20 steps comes back to the start
    pos, yaw, vel = np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2))
    w = 2 * math.pi / 10.0
    for _ in range(20):
        pos, yaw, vel = integrate(pos, yaw, vel, np.array([[1.0, w]]), 0.5, diff_drive=True)
    np.testing.assert_allclose(pos, [[0.0, 0.0]], atol=1e-9)
    # after a quarter turn from yaw 0 the robot is at (R, R), R = v / w
    pos, yaw, _ = integrate(
        np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.array([[1.0, w]]), 2.5, diff_drive=True
    )
    r = 1.0 / w
    np.testing.assert_allclose(pos, [[r, r]], atol=1e-12)
    assert yaw[0] == pytest.approx(math.pi / 2)


def test_diff_drive_rotation_in_place_and_yaw_rate_limit():
    p, y, v = integrate(
        np.array([[1.0, 1.0]]),
        np.zeros(1),
        np.zeros((1, 2)),
        np.array([[0.0, 3.0]]),
        0.5,
        diff_drive=True,
        max_yaw_rate=1.0,
    )
    np.testing.assert_allclose(p, [[1.0, 1.0]])
    assert y[0] == pytest.approx(0.5)
    np.testing.assert_allclose(v, [[0.0, 0.0]])


def test_mixed_fleet_in_one_call():
    p, _, _ = integrate(
        np.zeros((2, 2)),
        np.array([0.0, math.pi]),
        np.zeros((2, 2)),
        np.array([[0.0, 1.0], [1.0, 0.0]]),
        1.0,
        diff_drive=np.array([False, True]),
    )
    np.testing.assert_allclose(p, [[0.0, 1.0], [-1.0, 0.0]], atol=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="dt"):
        integrate(np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.zeros((1, 2)), 0.0)
    with pytest.raises(ValueError, match="max_speed"):
        integrate(np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.zeros((1, 2)), 0.1, max_speed=-1)


def test_heading_command_turns_first_then_drives():
    vw = heading_command(np.array([[-1.0, 0.0], [1.0, 0.1]]), np.zeros(2), k_heading=2.0, max_yaw_rate=1.0)
    assert vw[0, 0] == 0.0 and vw[0, 1] == pytest.approx(1.0)  # 180 degrees off: turn in place
    assert vw[1, 0] == pytest.approx(math.hypot(1, 0.1) * math.cos(math.atan2(0.1, 1)))
    assert vw[1, 1] == pytest.approx(2.0 * math.atan2(0.1, 1))
