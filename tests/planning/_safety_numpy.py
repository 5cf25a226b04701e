"""The safety layer's neighbour search in numpy: the reference of `planning.safety_pairs`' compiled kernels.

`safe_commands` builds the layer's neighbours and pairs in two compiled calls (docs/sharding.md
"fixedcost"); this is the numpy code they replaced, kept as the test oracle they must match bit for bit.
"""

from __future__ import annotations

import numpy as np

import planning.controller as _controller
from planning.safety import _solve
from planning.safety_pairs import _MAX_AGE_S, _pair_horizon


def safe_commands_numpy(params, robots, vel, u, active, tracks, field, dt, cull=None, turn_src=None):  # noqa: ANN001
    """`planning.safety.safe_commands` as numpy code around the solver `_solve`: the reference the compiled
    `_neighbours` and `_neighbour_pairs` must match bit for bit (tests/planning/test_fused_stages.py)."""
    p = params
    n = len(robots.pos)
    changed = np.zeros(n, bool)
    any_diff = bool(robots.diff_drive.any()) if n else False
    v_cap = np.full(n, np.inf) if any_diff else None
    if n == 0 or not active.any():
        return u, v_cap, changed
    pos = np.ascontiguousarray(robots.pos, float)
    rad, vmax = robots.radius, robots.max_speed
    m = len(tracks)
    vmax_all = float(vmax.max())
    rmax = float(rad.max())

    # -- neighbours: tracks and the other robots, culled by the step's pair finder -----------
    opos = np.concatenate([tracks.pos, pos])
    ovel = np.concatenate([tracks.vel, vel])
    orad = np.concatenate([tracks.radius, rad])
    ok = np.isfinite(opos).all(axis=1) & np.isfinite(ovel).all(axis=1)
    tspeed = np.hypot(tracks.vel[:, 0], tracks.vel[:, 1]) if m else np.zeros(0)
    tau = np.concatenate([np.full(m, p.safety_tau_obstacles), np.full(n, p.safety_tau_robots)])
    ospeed = np.concatenate([tspeed, vmax])
    # slow robots look further ahead (`_pair_horizon`): the longest horizon any robot may use per obstacle
    tau_long = _pair_horizon(tau, rmax + orad + p.safety_gap_robots, float(vmax.min()))
    reach = tau_long * (np.nan_to_num(ospeed, posinf=0.0) + vmax_all) + orad + rmax + p.safety_gap_robots
    owner = np.concatenate([np.full(m, -1, np.int64), np.arange(n, dtype=np.int64)])
    sel = np.flatnonzero(ok)  # a neighbour with a non-finite state is no constraint (and no crash)
    srv = None if active.all() else np.flatnonzero(active)
    if srv is None or srv[-1] == len(srv) - 1:  # all, or the served first: they look with their own indices
        k = n if srv is None else len(srv)
        ii, jj = _controller._pairs(pos[:k], np.ascontiguousarray(opos[sel]), np.minimum(reach[sel], 1e6),
                                    owner[sel], cull)
    else:  # only the served robots look for neighbours: per robot the same pairs, in the same order (by j)
        local = np.full(m + n, -1, np.int64)
        local[m + srv] = np.arange(len(srv))
        ii, jj = _controller._pairs(pos[srv], np.ascontiguousarray(opos[sel]), np.minimum(reach[sel], 1e6),
                                    local[sel], cull)
        ii = srv[ii]
    jj = sel[jj]
    keep = active[ii]
    if robots.group is not None or tracks.group is not None:
        rgroup = robots.group if robots.group is not None else np.zeros(n, np.int64)
        tgroup = tracks.group if tracks.group is not None else np.zeros(m, np.int64)
        keep &= rgroup[ii] == np.concatenate([tgroup, rgroup])[jj]
    if turn_src is not None and len(turn_src):  # no pair of a robot and the image of a track it is ahead of
        m0 = m - len(turn_src)
        img = (jj >= m0) & (jj < m)
        src = np.asarray(turn_src)[np.where(img, jj - m0, 0)]
        d = pos[ii] - tracks.pos[src]
        keep &= ~(img & (d[:, 0] * tracks.vel[src, 0] + d[:, 1] * tracks.vel[src, 1] > 0.0))
    ii, jj = ii[keep], jj[keep]
    # The finder's reach is the batch's widest (fastest robot, largest radius, slowest horizon); cut each
    # pair to its own, so a robot's constraints depend on it and its neighbour only, never on the other
    # robots (or the other scenarios) stepped in the same batch.
    own_tau = _pair_horizon(tau[jj], rad[ii] + orad[jj] + p.safety_gap_robots, vmax[ii])
    own_reach = own_tau * (np.nan_to_num(ospeed[jj], posinf=0.0) + vmax[ii]) + orad[jj] + rad[ii] \
        + p.safety_gap_robots
    d = pos[ii] - opos[jj]
    near = np.einsum("pk,pk->p", d, d) <= np.minimum(own_reach, 1e6) ** 2
    ii, jj = ii[near], jj[near]
    order = np.argsort(ii, kind="stable")
    ii, jj = ii[order], jj[order]
    start = np.searchsorted(ii, np.arange(n + 1)).astype(np.int64)
    # robot neighbours that drive share the avoidance; tracks and parked robots do not move for us
    resp = np.ones(len(jj))
    rob = jj >= m
    oo = getattr(robots, "obstacle_only", None)  # an obstacle-only row is not served, yet drives: reciprocal
    resp[rob] = np.where((active if oo is None else active | oo)[jj[rob] - m], 0.5, 1.0)
    pair_tau = _pair_horizon(tau[jj], rad[ii] + orad[jj] + p.safety_gap_robots, vmax[ii])

    if field is not None:
        dist = field.dist
        ox, oy = field.origin
        res = float(field.resolution)
        has_field = True
    else:
        dist = np.zeros((1, 1))
        ox = oy = 0.0
        res = 1.0
        has_field = False

    # how long each command is in force before the next one, counted from the pose it answers (the wall rule)
    age = getattr(robots, "pose_age", None)
    age = np.zeros(n) if age is None else np.ascontiguousarray(np.clip(np.nan_to_num(age), 0.0, _MAX_AGE_S),
                                                                float).reshape(n)
    out = np.ascontiguousarray(u, float).copy()
    cap = np.full(n, np.inf)
    nmax = int(np.max(np.diff(start))) if n else 0
    _solve(pos, np.ascontiguousarray(vel, float), np.ascontiguousarray(u, float),
           np.ascontiguousarray(rad, float), np.ascontiguousarray(vmax, float),
           np.ascontiguousarray(robots.diff_drive, np.bool_), np.ascontiguousarray(robots.yaw, float),
           np.ascontiguousarray(active, np.bool_), start, np.ascontiguousarray(jj, np.int64),
           np.ascontiguousarray(opos), np.ascontiguousarray(ovel), np.ascontiguousarray(orad, float),
           resp, np.ascontiguousarray(pair_tau, float), float(p.safety_gap_robots), m,
           np.ascontiguousarray(dist, float), float(ox), float(oy), res, has_field, float(p.safety_gap_walls),
           float(p.max_accel), float(dt), age, nmax, out, cap, changed,
           bool(getattr(p, "safety_pair_responsibility", False)))
    return out, (cap if any_diff else None), changed
