"""The repulsion between robots and moving obstacles: eq. 3-7 and the section 5.4 escape summed over the
pairs in range (compiled with numba over `planning.apf`'s scalar kernels).

**Yield beside a lane, don't race it** (``lane_gap``; the fleet's local layer, `planning.control.pipeline.
forces`): eq. 7's range is an ellipse stretched ahead of a moving obstacle, so a robot ahead of it is
repelled partly *along* its velocity. When the robot is outside the obstacle's swept lane (its centre
more than r_i + r_o + ``lane_gap`` off the obstacle's line of travel: standing still, it is passed with
that gap) that forward part only makes it run ahead of the obstacle, and an obstacle as fast as the robot
keeps it in range: a robot evading to a wall beside a 0.5 m/s obstacle raced it 18 m up the bundled
warehouse's west aisle and back (`lodestar bench traffic --obstacles 4`, 60 robots; docs/obstacles.md).
There the repulsion's component along the obstacle's velocity, where it points forward, is dropped:
the robot keeps the sideways part (and the escape) and yields in place; in the lane (a head-on meeting)
eq. 3-7 apply unchanged. The range itself (eq. 5-7) stays the paper's.

World frame, metres, m/s; forces in attraction units (`planning.apf`).
"""

from __future__ import annotations

import math

import numba

from planning import apf
from planning.control.vectors import EPS as _EPS

__all__ = ["pair_forces"]


@numba.njit(cache=True, nogil=True)
def pair_forces(pos, rad, opos, ovel, orad, ii, jj, ell_r, b, k1, eta, rho_min, gain, ogain,
                f_rep, f_esc, lane_gap=-1.0, lane_obstacles=0):  # pragma: no cover - compiled
    """Sum eq. 3-7 and the section 5.4 escape over the pairs, with `planning.apf`'s scalar kernels.

    ``ogain`` (per obstacle) scales both; 0 skips the obstacle. Obstacles ``j < lane_obstacles`` get the
    lane rule of the module docstring with ``lane_gap`` [m] (negative: off, the paper's law) on robots
    with eq. 7's elliptic range (``ell_r``: elliptic and predictive modes; the circle of apf and guided
    has no forward stretch).
    """
    for q in range(ii.shape[0]):
        i, j = ii[q], jj[q]
        rx = pos[i, 0] - opos[j, 0]
        ry = pos[i, 1] - opos[j, 1]
        dist = math.sqrt(rx * rx + ry * ry)
        rho = dist - rad[i] - orad[j]
        rho0 = apf.rho0_1(rx, ry, ovel[j, 0], ovel[j, 1], k1, b) if ell_r[i] else b
        if not rho < rho0 or ogain[j] == 0.0:
            continue
        mag = apf.repulsion_1(rho, rho0, eta, rho_min) * ogain[j]
        if dist > _EPS:
            fx, fy = rx / dist * mag, ry / dist * mag
            if lane_gap >= 0.0 and j < lane_obstacles and ell_r[i]:
                fx, fy = _beside_lane(rx, ry, ovel[j, 0], ovel[j, 1], rad[i] + orad[j] + lane_gap, fx, fy)
            f_rep[i, 0] += fx
            f_rep[i, 1] += fy
        else:
            f_rep[i, 0] += mag  # coincident centres: pushed along +x
        if ell_r[i] and gain > 0.0:
            ex, ey = apf.escape_1(rx, ry, ovel[j, 0], ovel[j, 1], mag, gain)
            f_esc[i, 0] += ex
            f_esc[i, 1] += ey



@numba.njit(cache=True, nogil=True)
def _beside_lane(rx, ry, vx, vy, clear, fx, fy):  # pragma: no cover - compiled
    """The repulsion (fx, fy) of an obstacle moving at (vx, vy) on a robot at rel (rx, ry) [m], without its
    forward part (along v) when the robot is more than ``clear`` [m] off the obstacle's line of travel."""
    speed = math.sqrt(vx * vx + vy * vy)
    if speed <= 1e-9:
        return fx, fy
    dx, dy = vx / speed, vy / speed
    if abs(rx * dy - ry * dx) < clear:
        return fx, fy
    ahead = fx * dx + fy * dy
    if ahead <= 0.0:
        return fx, fy
    return fx - ahead * dx, fy - ahead * dy
