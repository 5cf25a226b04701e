"""Formulas of the APF forces (planning/apf.py; seed paper eq. 1-7 and section 5.4; issue 4)."""

from __future__ import annotations

import numpy as np
import pytest

from planning import apf


def _ring(n: int = 720, r: float = 1.0) -> np.ndarray:
    th = np.linspace(-np.pi, np.pi, n, endpoint=False)
    return r * np.stack([np.cos(th), np.sin(th)], 1), th


def test_attraction_is_eq_1_2_near_the_goal_and_capped_beyond_d_star():
    pos = np.zeros((3, 2))
    anchor = np.array([[0.3, 0.4], [3.0, 4.0], [30.0, 40.0]])
    f = apf.attraction(pos, anchor, xi=2.0, d_star=1.0)
    np.testing.assert_allclose(f[0], 2.0 * anchor[0])  # F = xi (q_a - q), pointing at the anchor
    np.testing.assert_allclose(np.hypot(*f[1:].T), [2.0, 2.0])  # conic: |F| = xi d_star
    np.testing.assert_allclose(f[2] / np.hypot(*f[2]), [0.6, 0.8])


def test_attraction_to_an_interior_anchor_uses_the_distance_still_to_go():
    f = apf.attraction(np.zeros((1, 2)), np.array([[0.2, 0.0]]), xi=1.0, d_star=1.0, remaining=5.0)
    np.testing.assert_allclose(f, [[1.0, 0.0]])


def test_rho0_equals_b_for_a_still_obstacle():
    rel, _ = _ring()
    rho0 = apf.elliptic_rho0(rel, np.zeros_like(rel), k1=3.0, b=1.7)
    np.testing.assert_allclose(rho0, 1.7)


def test_rho0_is_largest_along_v_with_a_times_one_plus_e():
    rel, th = _ring()
    v = np.array([0.6, -0.8])  # |v| = 1, heading -53 degrees
    k1, b = 2.0, 1.5
    rho0 = apf.elliptic_rho0(rel, np.tile(v, (len(rel), 1)), k1=k1, b=b)
    c = k1 * 1.0
    a = np.hypot(b, c)
    e = c / a
    k = int(np.argmax(rho0))
    assert abs(th[k] - np.arctan2(v[1], v[0])) < 2 * np.pi / len(th) + 1e-12
    assert rho0.max() == pytest.approx(a * (1 + e), rel=1e-4)
    assert rho0.min() == pytest.approx(a * (1 - e), rel=1e-4)  # behind the obstacle
    # eq. 7 is a conic with the obstacle at a focus: perpendicular to v it equals the semi-latus rectum
    perp = apf.elliptic_rho0(np.array([[0.8, 0.6]]), np.array([v]), k1=k1, b=b)
    assert perp[0] == pytest.approx(a * (1 - e * e))


def test_repulsion_points_away_from_the_obstacle_and_vanishes_beyond_rho0():
    rel, _ = _ring(r=2.0)
    dist = np.hypot(*rel.T)
    rho = dist - 0.4
    inside = apf.repulsion(rel, rho, np.full(len(rel), 3.0), eta=1.0, rho_min=0.01)
    cos = np.einsum("pk,pk->p", inside, rel) / (np.hypot(*inside.T) * dist)
    np.testing.assert_allclose(cos, 1.0)
    np.testing.assert_allclose(np.hypot(*inside.T), (1 / 1.6 - 1 / 3.0) / 1.6**2)  # eq. 3-4, eta = 1
    outside = apf.repulsion(rel, rho, np.full(len(rel), 1.5), eta=1.0, rho_min=0.01)
    assert not outside.any()
    assert apf.repulsion_magnitude(np.array([1.5]), 1.5, eta=1.0, rho_min=0.01)[0] == 0.0


def test_repulsion_stays_finite_on_contact_and_overlap():
    mag = apf.repulsion_magnitude(np.array([0.0, -0.3]), 1.0, eta=1.0, rho_min=0.05)
    assert np.isfinite(mag).all() and (mag > 0).all()


@pytest.mark.parametrize("rel_y, side", [(0.3, +1.0), (-0.3, -1.0)])
def test_escape_picks_the_side_away_from_the_obstacles_line(rel_y, side):
    # obstacle moving along -x towards a robot 5 m ahead of it, slightly above or below its line
    esc = apf.perpendicular_escape(
        np.array([[-5.0, rel_y]]), np.array([[-1.0, 0.0]]), np.array([2.0]), gain=1.5
    )
    np.testing.assert_allclose(esc, [[0.0, side * 3.0]])


def test_escape_passes_right_when_exactly_head_on():
    # a robot driving +x meets an obstacle coming along -x: its right is -y
    esc = apf.perpendicular_escape(
        np.array([[-5.0, 0.0]]), np.array([[-1.0, 0.0]]), np.array([1.0]), gain=1.0
    )
    np.testing.assert_allclose(esc, [[0.0, -1.0]])
    # rotated world, same rule: obstacle coming along -y towards a robot driving +y, whose right is +x
    esc = apf.perpendicular_escape(
        np.array([[0.0, -5.0]]), np.array([[0.0, -1.0]]), np.array([1.0]), gain=1.0
    )
    np.testing.assert_allclose(esc, [[1.0, 0.0]], atol=1e-12)


def test_no_escape_from_a_receding_or_still_obstacle():
    rel = np.array([[5.0, 0.1], [-5.0, 0.1]])
    esc = apf.perpendicular_escape(rel, np.array([[-1.0, 0.0], [0.0, 0.0]]), np.ones(2), gain=1.0)
    assert not esc.any()
