"""The repulsion between robots and moving obstacles: eq. 3-7 and the section 5.4 escape summed over the
pairs in range (compiled with numba over `planning.apf`'s scalar kernels).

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
                 f_rep, f_esc):  # pragma: no cover - compiled
    """Sum eq. 3-7 and the section 5.4 escape over the pairs, with `planning.apf`'s scalar kernels.

    ``ogain`` (per obstacle) scales both; 0 skips the obstacle.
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
            f_rep[i, 0] += rx / dist * mag
            f_rep[i, 1] += ry / dist * mag
        else:
            f_rep[i, 0] += mag  # coincident centres: pushed along +x
        if ell_r[i] and gain > 0.0:
            ex, ey = apf.escape_1(rx, ry, ovel[j, 0], ovel[j, 1], mag, gain)
            f_esc[i, 0] += ex
            f_esc[i, 1] += ey

