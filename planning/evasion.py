"""Predictive mode's time-to-collision evasion: per-robot horizons, candidate velocities and their cost.

Called by `planning.controller.step` after the APF command is formed: for each
robot of a predictive-mode world, the closest approach of every pair in range
under the command is checked against the horizon (`horizons`); threatened
robots replace their command by the best of a fan of candidate velocities
(`evade`), scored by a compiled collision cost (`_collision_cost`), progress
towards the anchor and the static map.

Frames and units: world frame, metres, m/s, seconds (DESIGN section 2).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["evade", "horizons"]

_EPS = 1e-12


def _norm(v: np.ndarray) -> np.ndarray:
    return np.hypot(v[:, 0], v[:, 1])

def horizons(p, radius: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Look-ahead [s] per robot: ``horizon``, shortened for robots fast enough not to need it.

    Stepping aside by a disc diameter plus the margins takes about
    L / max_speed (L = 2 (radius + safety_margin)); four times that leaves room
    for reaction, acceleration and an obstacle faster than the robot. Slow
    robots (the paper's 0.1 m/s) keep the full horizon; a 0.5 m/s robot looks
    4.8 s ahead, which keeps big fleets from scoring far, harmless pairs.
    """
    need = 4.0 * 2.0 * (radius + p.safety_margin) / np.maximum(vmax, 1e-6)
    return np.minimum(p.horizon, need)


def evade(p, robots, u, f_att, active, ii, jj, rel, opos, ovel, orad, okey, field, evade_key, evade_side):
    """Predictive mode: replace threatened robots' commands by the best-scoring candidate velocity."""
    n = len(u)
    R = robots.radius[ii] + orad[jj] + p.safety_margin
    w = u[ii] - ovel[jj]
    ww = np.einsum("pk,pk->p", w, w)
    hor = horizons(p, robots.radius, robots.max_speed)
    tca = np.clip(-np.einsum("pk,pk->p", rel, w) / np.maximum(ww, _EPS), 0.0, hor[ii])
    miss = rel + w * tca[:, None]
    dmin = _norm(miss)
    threat_pair = active[ii] & (dmin < R)
    threat_robot = np.zeros(n, bool)
    threat_robot[ii[threat_pair]] = True
    # Commitment ends when the robot has no threat any more.
    evade_key = np.where(threat_robot, evade_key, -1)
    evade_side = np.where(threat_robot, evade_side, 0).astype(np.int8)
    if not threat_pair.any():
        return u, threat_robot, evade_key, evade_side

    # The most urgent threat of each robot: smallest time to the closest approach.
    tp = np.flatnonzero(threat_pair)
    order = np.lexsort((tca[tp], ii[tp]))
    tp = tp[order]
    first = np.ones(len(tp), bool)
    first[1:] = ii[tp][1:] != ii[tp][:-1]
    urgent = tp[first]
    ur = ii[urgent]
    new_commit = evade_key[ur] != okey[jj[urgent]]
    cross_u = w[urgent, 0] * miss[urgent, 1] - w[urgent, 1] * miss[urgent, 0]
    # cross < 0: the robot passes with the obstacle on its left, i.e. it keeps right; head-on (0) too.
    side0 = np.where(cross_u > 1e-9, 1, -1).astype(np.int8)
    evade_side[ur] = np.where(new_commit, side0, evade_side[ur])
    evade_key[ur] = okey[jj[urgent]]

    # Candidates for the threatened robots: headings around the attraction, at full and half speed, and zero.
    tr = np.flatnonzero(threat_robot)
    base = np.arctan2(f_att[tr, 1], f_att[tr, 0])
    nd = int(p.n_directions)
    ang = base[:, None] + np.arange(nd)[None, :] * (2 * np.pi / nd)
    vm = robots.max_speed[tr][:, None]
    cand = np.concatenate([
        np.stack([np.cos(ang) * vm, np.sin(ang) * vm], -1),
        np.stack([np.cos(ang) * vm * 0.5, np.sin(ang) * vm * 0.5], -1),
        np.zeros((len(tr), 1, 2)),
        u[tr][:, None, :],
    ], axis=1)  # (T, K, 2)
    K = cand.shape[1]
    local = np.full(n, -1, np.int64)
    local[tr] = np.arange(len(tr))
    sel = local[ii] >= 0
    pi_, pj = local[ii[sel]], jj[sel]
    prel = rel[sel]
    cost = np.zeros((len(tr), K))
    _collision_cost(np.ascontiguousarray(cand), pi_, pj, np.ascontiguousarray(prel), R[sel],
                    np.ascontiguousarray(ovel), okey, evade_key[tr], evade_side[tr].astype(np.int64),
                    hor[tr], cost)
    # Progress towards the anchor, and a little loyalty to the APF command.
    gdir = f_att[tr] / np.maximum(_norm(f_att[tr]), _EPS)[:, None]
    vms = np.maximum(vm, _EPS)
    cost += (1.0 - np.einsum("tkc,tc->tk", cand, gdir) / vms)
    cost += 0.2 * np.hypot(*(cand - u[tr][:, None, :]).transpose(2, 0, 1)) / vms
    if field is not None:
        for tau in (0.5, 1.0, 2.0):
            pts = robots.pos[tr][:, None, :] + cand * tau
            # nearest cell centre, one more half cell of doubt: thousands of look-ups per tick
            dd = field.distance_at(pts.reshape(-1, 2))
            clear = dd.reshape(len(tr), K) - field.resolution - robots.radius[tr][:, None]
            cost += 10.0 * np.maximum(p.safety_margin - clear, 0.0) / max(p.safety_margin, 1e-3)
    best = np.argmin(cost, axis=1)
    u = u.copy()
    u[tr] = cand[np.arange(len(tr)), best]
    return u, threat_robot, evade_key, evade_side


@numba.njit(cache=True, nogil=True)
def _collision_cost(cand, pi_, pj, prel, R, ovel, okey, evade_key, evade_side, horizon,
                    cost):  # pragma: no cover - compiled
    # horizon: (T,) look-ahead [s] of each threatened robot
    """Add each candidate velocity's collision cost against each obstacle pair of its robot.

    Per pair and candidate: the closest approach within the horizon under
    constant velocities; a shortfall below R (both radii + margin) costs
    10 x its relative depth + 5 x its urgency (1 - t / horizon); passing a
    committed obstacle on the other side costs 3.
    """
    K = cand.shape[1]
    for q in range(pi_.shape[0]):
        t = pi_[q]
        j = pj[q]
        rx, ry = prel[q, 0], prel[q, 1]
        committed = okey[j] == evade_key[t]
        for k in range(K):
            wx = cand[t, k, 0] - ovel[j, 0]
            wy = cand[t, k, 1] - ovel[j, 1]
            ww = max(wx * wx + wy * wy, _EPS)
            tk = min(max(-(rx * wx + ry * wy) / ww, 0.0), horizon[t])
            mx = rx + wx * tk
            my = ry + wy * tk
            short = R[q] - math.sqrt(mx * mx + my * my)
            c = 0.0
            if short > 0.0:
                c += 10.0 * short / R[q] + 5.0 * (1.0 - tk / horizon[t])
            if committed:
                side = 1 if wx * my - wy * mx > 0.0 else -1
                if side != evade_side[t]:
                    c += 3.0
            cost[t, k] += c
