"""The safety layer's neighbours and pairs: who constrains whom, before the 2-D programs are solved.

`planning.safety.safe_commands` calls these compiled kernels round the step's pair finder
(`planning.control.spatial_hash.pairs`): `_neighbours` builds the neighbour arrays (M tracks, then the N
robots), their horizons and the finder's reach; `_neighbour_pairs` keeps the finder's pairs of the same group
within each pair's own reach, sorted by robot, with the shares of the avoidance (ORCA's half each against a
driving robot: van den Berg, Guy, Lin, Manocha, "Reciprocal n-body collision avoidance", ISRR 2011) and the
pairs' horizons (`_pair_horizon`); `_clip_age` clips the pose ages the wall rule budgets. Each is the numpy
reference's arithmetic in the same order (tests/planning/_safety_numpy.py), bit for bit
(tests/planning/test_fused_stages.py).

World frame; metres, m/s, seconds.
"""

from __future__ import annotations

import numba
import numpy as np

#: Longest horizon [s] a slow robot is given (`_pair_horizon`).
_LONGEST_S = 10.0
#: Longest pose age [s] the wall rule budgets (`RobotBatch.pose_age`; the node calls a pose stale sooner).
_MAX_AGE_S = 1.0


@numba.njit(cache=True, nogil=True, inline="always")
def _fmax(a, b):  # pragma: no cover - compiled
    """``np.maximum`` of two floats (NaN if either is)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True, nogil=True, inline="always")
def _fmin(a, b):  # pragma: no cover - compiled
    """``np.minimum`` of two floats (NaN if either is)."""
    return a if (a <= b or a != a) else b


@numba.njit(cache=True, nogil=True, inline="always")
def _speed0(s):  # pragma: no cover - compiled
    """``np.nan_to_num(s, posinf=0.0)`` of one float."""
    if s != s or s == np.inf:
        return 0.0
    if s == -np.inf:
        return -1.7976931348623157e308
    return s


@numba.njit(cache=True, nogil=True)
def _clip_age(age):  # pragma: no cover - compiled
    """``np.clip(np.nan_to_num(age), 0.0, _MAX_AGE_S)`` [s]."""
    out = np.empty(age.shape[0])
    for i in range(age.shape[0]):
        a = age[i]
        if a != a:
            a = 0.0
        out[i] = _fmin(_fmax(a, 0.0), _MAX_AGE_S)
    return out


@numba.njit(cache=True, nogil=True)
def _neighbours(pos, vel, rad, vmax, active, tpos, tvel, trad, tau_o, tau_r, gap):  # pragma: no cover
    """The layer's neighbours (M tracks, then the N robots) and the pair finder's input, as
    the numpy reference (tests/planning/_safety_numpy.py) builds them: ``opos``, ``ovel``, ``orad``, ``tau``,
    ``ospeed`` (M + N), the finite ones ``sel`` with their ``centre``, ``reach`` (capped at 1e6) and
    ``owner`` (the served robot each is, by its index among the served, -1: none), and the served robots
    ``look``."""
    n, m = pos.shape[0], tpos.shape[0]
    o = m + n
    opos = np.empty((o, 2))
    ovel = np.empty((o, 2))
    orad = np.empty(o)
    tau = np.empty(o)
    ospeed = np.empty(o)
    for j in range(m):
        opos[j, 0], opos[j, 1] = tpos[j, 0], tpos[j, 1]
        ovel[j, 0], ovel[j, 1] = tvel[j, 0], tvel[j, 1]
        orad[j] = trad[j]
        tau[j] = tau_o
        ospeed[j] = np.hypot(tvel[j, 0], tvel[j, 1])
    vmax_all, vmin, rmax = vmax[0], vmax[0], rad[0]
    for i in range(n):
        j = m + i
        opos[j, 0], opos[j, 1] = pos[i, 0], pos[i, 1]
        ovel[j, 0], ovel[j, 1] = vel[i, 0], vel[i, 1]
        orad[j] = rad[i]
        tau[j] = tau_r
        ospeed[j] = vmax[i]
        vmax_all = _fmax(vmax_all, vmax[i])
        vmin = _fmin(vmin, vmax[i])
        rmax = _fmax(rmax, rad[i])
    local = np.full(n, -1, np.int64)  # a served robot's index among the served (the finder's robots)
    look = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        if active[i]:
            local[i] = k
            look[k] = i
            k += 1
    look = look[:k]
    sel = np.empty(o, np.int64)
    ns = 0
    for j in range(o):  # a neighbour with a non-finite state is no constraint (and no crash)
        if (np.isfinite(opos[j, 0]) and np.isfinite(opos[j, 1]) and np.isfinite(ovel[j, 0])
                and np.isfinite(ovel[j, 1])):
            sel[ns] = j
            ns += 1
    sel = sel[:ns]
    centre = np.empty((ns, 2))
    reach = np.empty(ns)
    owner = np.empty(ns, np.int64)
    vm = _fmax(vmin, 1e-6)
    for q in range(ns):
        j = sel[q]
        # slow robots look further ahead (`_pair_horizon`): the longest horizon any robot may use
        tl = _fmax(tau[j], _fmin(2.0 * (rmax + orad[j] + gap) / vm, _LONGEST_S))
        r = tl * (_speed0(ospeed[j]) + vmax_all) + orad[j] + rmax + gap
        centre[q, 0], centre[q, 1] = opos[j, 0], opos[j, 1]
        reach[q] = _fmin(r, 1e6)
        owner[q] = -1 if j < m else local[j - m]
    return opos, ovel, orad, tau, ospeed, sel, centre, reach, owner, look


@numba.njit(cache=True, nogil=True)
def _neighbour_pairs(pos, rad, vmax, look, ii, jj, sel, opos, orad, tau, ospeed, drives, m, gap, rgroup,
                     tgroup):  # pragma: no cover - compiled
    """The finder's pairs (served robot ``look[ii]``, neighbour ``sel[jj]``) of the same group (``rgroup``
    (N), ``tgroup`` (M): the worlds stepped side by side) cut to each pair's own reach,
    ordered by robot (stably: by neighbour within a robot, as the finder gives them per robot), as
    the numpy reference (tests/planning/_safety_numpy.py): ``start`` (N + 1), ``jj``, ``resp`` (0.5: a robot
    that drives shares the avoidance), the pairs' horizons and the most pairs of a robot."""
    n, p = pos.shape[0], ii.shape[0]
    gi = np.empty(p, np.int64)
    gj = np.empty(p, np.int64)
    gt = np.empty(p)
    count = np.zeros(n + 1, np.int64)
    k = 0
    for q in range(p):
        i, j = look[ii[q]], sel[jj[q]]
        if rgroup[i] != (tgroup[j] if j < m else rgroup[j - m]):
            continue
        # the finder's reach is the batch's widest; each pair's own (its robot's and neighbour's)
        own_tau = _fmax(tau[j], _fmin(2.0 * (rad[i] + orad[j] + gap) / _fmax(vmax[i], 1e-6), _LONGEST_S))
        own_reach = own_tau * (_speed0(ospeed[j]) + vmax[i]) + orad[j] + rad[i] + gap
        dx = pos[i, 0] - opos[j, 0]
        dy = pos[i, 1] - opos[j, 1]
        r = _fmin(own_reach, 1e6)
        if dx * dx + dy * dy <= r * r:
            gi[k], gj[k], gt[k] = i, j, own_tau
            count[i + 1] += 1
            k += 1
    start = np.empty(n + 1, np.int64)
    start[0] = 0
    nmax = 0
    for i in range(n):
        start[i + 1] = start[i] + count[i + 1]
        nmax = max(nmax, count[i + 1])
    fill = start[:n].copy()
    out_j = np.empty(k, np.int64)
    resp = np.empty(k)
    tau_p = np.empty(k)
    for q in range(k):  # a stable counting sort by robot
        i = gi[q]
        s = fill[i]
        fill[i] += 1
        j = gj[q]
        out_j[s] = j
        tau_p[s] = gt[q]
        resp[s] = 1.0 if j < m else (0.5 if drives[j - m] else 1.0)
    return start, out_j, resp, tau_p, nmax


def _pair_horizon(tau: np.ndarray, R: np.ndarray, vmax: np.ndarray | float) -> np.ndarray:
    """Horizon [s] of a pair: ``tau``, lengthened to the time a slow robot needs to step aside.

    Stepping aside by the combined radius R [m] takes R / max_speed; twice that
    (at most `_LONGEST_S`) lets a 0.1 m/s robot clear a 0.4 m/s obstacle met
    head-on (the Table 3 traps), which a 2 s horizon sees only 1 m ahead.
    """
    return np.maximum(tau, np.minimum(2.0 * R / np.maximum(vmax, 1e-6), _LONGEST_S))
