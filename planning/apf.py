"""Artificial potential field forces of the seed paper, vectorised over robot-obstacle pairs.

Every public function takes arrays over P pairs (or N robots) and returns
arrays. Each formula is written once, as a compiled scalar kernel
(``rho0_1``, ``repulsion_1``, ``escape_1``): the public functions map it over
their arrays and the controller's fused pair loop calls the very same kernels,
so there is one copy of the control law. Forces are expressed in "attraction
units": the capped attraction has magnitude ``xi * d_star`` and the controller
turns a total force into a velocity command by normalising against it (see
`planning.controller`).

Frames and units: world frame, metres, m/s, radians (docs/architecture.md section 2).

References
----------
.. [1] The seed paper: global A* with line-of-sight pruning and a local
   artificial potential field with an elliptic repulsive range for moving
   obstacles. Equation numbers below (eq. 1-7, section 5.4) are the paper's;
   docs/architecture.md section 6 fixes their reading (the minus sign of eq. 1 and the
   a(1 - c^2) of eq. 7 are typos).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "attraction",
    "elliptic_rho0",
    "perpendicular_escape",
    "repulsion",
    "repulsion_magnitude",
]

_EPS = 1e-12


def attraction(pos: np.ndarray, anchor: np.ndarray, *, xi: float, d_star: float,
               remaining: np.ndarray | float = 0.0) -> np.ndarray:
    """Attractive force towards the current anchor (eq. 1-2), capped beyond ``d_star``.

    Parameters
    ----------
    pos : ndarray of shape (N, 2)
        Robot positions [m].
    anchor : ndarray of shape (N, 2)
        Current anchors q_a [m] (next pruned waypoint, or the goal).
    xi : float
        Attraction gain [1/s].
    d_star : float
        Distance [m] beyond which the field is conic (constant magnitude
        ``xi * d_star``), so far anchors do not dominate the repulsion.
    remaining : float or ndarray of shape (N,)
        Path length [m] still to go after the anchor. The magnitude uses the
        distance to go along the path, so an interior anchor pulls as hard as
        a far goal and the robot does not slow down at every waypoint; for the
        final anchor (remaining = 0) this is exactly eq. 1-2.

    Returns
    -------
    ndarray of shape (N, 2)
        F_att = xi * min(L, d_star) * (q_a - q) / |q_a - q|, L the distance to
        go; equal to xi * (q_a - q) near the goal (eq. 1-2 without the typo'd
        minus sign).

    Examples
    --------
    >>> attraction(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[0.5, 0.0], [10.0, 0.0]]),
    ...            xi=1.0, d_star=2.0).tolist()
    [[0.5, 0.0], [2.0, 0.0]]
    """
    d = np.asarray(anchor, float) - np.asarray(pos, float)
    dist = np.hypot(d[:, 0], d[:, 1])
    to_go = dist + np.asarray(remaining, float)
    mag = xi * np.minimum(to_go, d_star)
    return d * (mag / np.maximum(dist, _EPS))[:, None]


def elliptic_rho0(rel: np.ndarray, vel: np.ndarray, *, k1: float, b: float | np.ndarray) -> np.ndarray:
    """Repulsive range stretched along an obstacle's velocity (eq. 5-7).

    c = k1 * |v|, a = sqrt(b^2 + c^2), e = c / a and
    rho0 = a * (1 - e^2) / (1 - e * cos(theta)): a conic with the obstacle at
    a focus, theta the angle between (q - q_obs) and v.

    Parameters
    ----------
    rel : ndarray of shape (P, 2)
        q - q_obs, robot centre minus obstacle centre [m].
    vel : ndarray of shape (P, 2)
        Obstacle velocity v [m/s].
    k1 : float
        Stretch per unit speed [s]: c = k1 * |v| [m].
    b : float or ndarray of shape (P,)
        Range of a still obstacle [m] (the paper's b = k2 * eta).

    Returns
    -------
    ndarray of shape (P,)
        rho0 [m]; exactly ``b`` when v = 0, largest (a(1 + e)) along v and
        smallest (a(1 - e)) behind the obstacle.

    Examples
    --------
    >>> elliptic_rho0(np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 0.0]]),
    ...               k1=1.0, b=1.0).round(4).tolist()
    [1.0, 2.4142]
    """
    rel = np.ascontiguousarray(rel, float).reshape(-1, 2)
    vel = np.ascontiguousarray(vel, float).reshape(-1, 2)
    bb = np.ascontiguousarray(np.broadcast_to(np.asarray(b, float), (len(rel),)))
    return _rho0_all(rel, vel, float(k1), bb)


def repulsion_magnitude(rho: np.ndarray, rho0: np.ndarray, *, eta: float, rho_min: float) -> np.ndarray:
    """|F_rep| = eta * (1/rho - 1/rho0) / rho^2 inside the range, 0 beyond (eq. 3-4).

    Parameters
    ----------
    rho : ndarray of shape (P,)
        Clearance [m]: centre distance minus both radii (may be <= 0 on overlap).
    rho0 : ndarray of shape (P,) or float
        Range [m] of the obstacle's influence.
    eta : float
        Repulsion gain [m^3/s in attraction units].
    rho_min : float
        Clearance [m] below which the force stops growing (overlap or contact
        would otherwise give infinities).

    Returns
    -------
    ndarray of shape (P,)
        Non-negative magnitudes; 0 where rho >= rho0.

    Examples
    --------
    >>> repulsion_magnitude(np.array([0.5, 2.0]), 1.0, eta=1.0, rho_min=0.01).tolist()
    [4.0, 0.0]
    """
    rho = np.ascontiguousarray(rho, float).reshape(-1)
    rho0 = np.ascontiguousarray(np.broadcast_to(np.asarray(rho0, float), rho.shape))
    return _repulsion_all(rho, rho0, float(eta), float(rho_min))


def repulsion(rel: np.ndarray, rho: np.ndarray, rho0: np.ndarray, *, eta: float,
              rho_min: float) -> np.ndarray:
    """Repulsive force on the robot, pointing from the obstacle to the robot (eq. 3-4).

    Parameters
    ----------
    rel : ndarray of shape (P, 2)
        q - q_obs [m]; its direction is n (a coincident pair is pushed along +x).
    rho, rho0, eta, rho_min
        As in `repulsion_magnitude`.

    Returns
    -------
    ndarray of shape (P, 2)
        F_rep = eta * (1/rho - 1/rho0) / rho^2 * n.

    Examples
    --------
    >>> repulsion(np.array([[0.0, -1.0]]), np.array([0.5]), 1.0, eta=1.0, rho_min=0.01).tolist()
    [[0.0, -4.0]]
    """
    rel = np.asarray(rel, float)
    dist = np.hypot(rel[:, 0], rel[:, 1])
    n = np.where(dist[:, None] > _EPS, rel / np.maximum(dist, _EPS)[:, None], np.array([1.0, 0.0]))
    return n * repulsion_magnitude(rho, rho0, eta=eta, rho_min=rho_min)[:, None]


def perpendicular_escape(rel: np.ndarray, vel: np.ndarray, magnitude: np.ndarray, *,
                         gain: float) -> np.ndarray:
    """Escape component perpendicular to an approaching obstacle's velocity (section 5.4).

    Parameters
    ----------
    rel : ndarray of shape (P, 2)
        q - q_obs [m].
    vel : ndarray of shape (P, 2)
        Obstacle velocity v [m/s].
    magnitude : ndarray of shape (P,)
        |F_rep| of the pair; the escape is ``gain`` times it.
    gain : float
        Ratio of the perpendicular escape to the repulsion [-].

    Returns
    -------
    ndarray of shape (P, 2)
        ``gain * magnitude`` along the unit normal of v on the robot's side of
        the obstacle's line of motion; zero when the obstacle does not approach
        (rel . v <= 0) or stands still. Exactly on the line (head-on), the side
        is the robot's right as it faces the obstacle, i.e. the left normal of
        v, (-vy, vx) / |v|: both pass on the right, like traffic.

    Examples
    --------
    Head-on (obstacle coming along -x, robot on its line): escape towards -y,
    the right of a robot driving +x.

    >>> v = np.array([[-1.0, 0.0]])
    >>> perpendicular_escape(np.array([[-5.0, 0.0]]), v, np.array([1.0]), gain=1.0).tolist()
    [[0.0, -1.0]]
    >>> perpendicular_escape(np.array([[-5.0, 0.1]]), v, np.array([1.0]), gain=1.0).tolist()
    [[0.0, 1.0]]
    """
    rel = np.ascontiguousarray(rel, float).reshape(-1, 2)
    vel = np.ascontiguousarray(vel, float).reshape(-1, 2)
    mag = np.ascontiguousarray(np.broadcast_to(np.asarray(magnitude, float), (len(rel),)))
    return _escape_all(rel, vel, mag, float(gain))


# --------------------------------------------------------------------------- the scalar kernels


@numba.njit(cache=True, nogil=True)
def rho0_1(rx, ry, vx, vy, k1, b):  # pragma: no cover - compiled
    """Eq. 5-7 for one pair: rel (rx, ry) [m], obstacle velocity (vx, vy) [m/s] -> rho0 [m]."""
    speed = math.sqrt(vx * vx + vy * vy)
    dist = math.sqrt(rx * rx + ry * ry)
    c = k1 * speed
    a = max(math.sqrt(b * b + c * c), _EPS)
    e = c / a
    cos_t = (rx * vx + ry * vy) / max(dist * speed, _EPS)
    # a (1 - e^2) = b^2 / a: written this way it stays exact when e -> 0.
    return (b * b / a) / (1.0 - e * cos_t)


@numba.njit(cache=True, nogil=True)
def repulsion_1(rho, rho0, eta, rho_min):  # pragma: no cover - compiled
    """Eq. 3-4 magnitude for one pair: eta (1/rho - 1/rho0) / rho^2 inside the range, else 0."""
    if not rho < rho0:
        return 0.0
    r = max(rho, rho_min)
    m = eta * (1.0 / r - 1.0 / max(rho0, _EPS)) / (r * r)
    return m if m > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def escape_1(rx, ry, vx, vy, mag, gain):  # pragma: no cover - compiled
    """Section 5.4 for one pair: the escape (ex, ey), or (0, 0) unless the obstacle approaches."""
    speed = math.sqrt(vx * vx + vy * vy)
    if speed <= 1e-9 or rx * vx + ry * vy <= 0.0:
        return 0.0, 0.0
    # cross > 0: the robot lies left of v, on the side of the left normal (-vy, vx) / |v|;
    # exactly on the line (cross = 0) it takes that side too: the robot's right, facing the obstacle.
    cross = vx * ry - vy * rx
    s = gain * mag * (-1.0 if cross < 0.0 else 1.0) / speed
    return -vy * s + 0.0, vx * s + 0.0


@numba.njit(cache=True, nogil=True)
def _rho0_all(rel, vel, k1, b):  # pragma: no cover - compiled
    out = np.empty(rel.shape[0])
    for p in range(rel.shape[0]):
        out[p] = rho0_1(rel[p, 0], rel[p, 1], vel[p, 0], vel[p, 1], k1, b[p])
    return out


@numba.njit(cache=True, nogil=True)
def _repulsion_all(rho, rho0, eta, rho_min):  # pragma: no cover - compiled
    out = np.empty(rho.shape[0])
    for p in range(rho.shape[0]):
        out[p] = repulsion_1(rho[p], rho0[p], eta, rho_min)
    return out


@numba.njit(cache=True, nogil=True)
def _escape_all(rel, vel, mag, gain):  # pragma: no cover - compiled
    out = np.empty((rel.shape[0], 2))
    for p in range(rel.shape[0]):
        ex, ey = escape_1(rel[p, 0], rel[p, 1], vel[p, 0], vel[p, 1], mag[p], gain)
        out[p, 0] = ex
        out[p, 1] = ey
    return out
