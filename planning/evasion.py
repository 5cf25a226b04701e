"""Predictive mode's time-to-collision evasion: per-robot horizons, candidate velocities and their cost.

Called by `planning.controller.step` after the APF command is formed: for each
robot of a predictive-mode world, the closest approach of every pair in range
under the command is checked against the horizon (`horizons`); threatened
robots replace their command by the best of a fan of candidate velocities
(`evade`), scored by a compiled collision cost (`_collision_cost`), progress
towards the anchor and the static map.

Frames and units: world frame, metres, m/s, seconds (docs/architecture.md section 2).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from planning.safety_lines import STANDING_SPEED

__all__ = ["evade", "horizons", "keep_right", "limit_escape", "room_along"]

_EPS = 1e-12
#: keep_right: another robot is oncoming when its velocity points within ~45 degrees of straight at this
#: robot's direction of travel (v_j . a < -0.7 |v_j|). With any closing speed (v_j . a < -0.05 m/s) robots
#: crossing at the intersection kept right too: 17.9 s mean time to goal against 16.9 s with the layer of
#: h/safety 26fe536; with its 0455ff1 both give the same (17.6 and 17.8 s), the narrower rule is kept.
_ONCOMING = 0.7
#: `evade`: a robot nearer a track's line than this [m] is on it (no own side)
_ON_LINE = 1e-3


def _norm(v: np.ndarray) -> np.ndarray:
    return np.hypot(v[:, 0], v[:, 1])

def room_along(field, pos: np.ndarray, dirs: np.ndarray, radius: np.ndarray, *, margin: float,
               reach: float, iters: int = 6) -> np.ndarray:
    """Free distance [m] a disc can travel from ``pos`` along ``dirs`` keeping ``margin`` from walls.

    Sphere tracing on the static map's distance field (Hart, "Sphere tracing", 1996): from s = 0,
    step by the clearance left above the margin at pos + s dir, ``iters`` times. Every step is
    safe, so the result never overshoots a wall; it may fall short of an oblique one
    (conservative). A disc already within the margin gets the room it has without coming closer
    than it is: it creeps on by half a cell while the clearance does not shrink.

    Parameters
    ----------
    field : planning.controller.StaticField
    pos : ndarray (P, 2)       start points [m], world frame
    dirs : ndarray (P, 2)      unit directions [-]
    radius : ndarray (P,)      disc radii [m]
    margin : float             clearance [m] to keep
    reach : float              no room beyond this [m] is looked for
    iters : int                tracing steps

    Returns
    -------
    ndarray (P,)
        In [0, reach]; 0 when the disc is within ``margin`` of a wall and ``dirs`` points at it.
    """
    pos = np.ascontiguousarray(pos, float).reshape(-1, 2)
    dirs = np.ascontiguousarray(dirs, float).reshape(-1, 2)
    radius = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, float), (len(pos),)))
    out = np.empty(len(pos))
    _room(field.dist, float(field.origin[0]), float(field.origin[1]), float(field.resolution), pos, dirs,
          radius, float(margin), float(reach), int(iters), out)
    return out


@numba.njit(cache=True, nogil=True)
def _dist_at(dist, ox, oy, res, x, y):  # pragma: no cover - compiled
    """`StaticField.sample`'s bilinear distance [m] at one world point (clamped at the edges)."""
    H, W = dist.shape
    u = (x - ox) / res - 0.5
    v = (y - oy) / res - 0.5
    i0 = min(max(int(math.floor(u)), 0), max(W - 2, 0))
    j0 = min(max(int(math.floor(v)), 0), max(H - 2, 0))
    i1 = min(i0 + 1, W - 1)
    j1 = min(j0 + 1, H - 1)
    fu = min(max(u - i0, 0.0), 1.0)
    fv = min(max(v - j0, 0.0), 1.0)
    return ((1 - fu) * (1 - fv) * dist[j0, i0] + fu * (1 - fv) * dist[j0, i1]
            + (1 - fu) * fv * dist[j1, i0] + fu * fv * dist[j1, i1])


@numba.njit(cache=True, nogil=True)
def _room(dist, ox, oy, res, pos, dirs, radius, margin, reach, iters, out):  # pragma: no cover - compiled
    half = 0.5 * res
    creep = half  # [m] the step while the clearance is at its floor and not shrinking
    for p in range(pos.shape[0]):
        x, y, dx, dy, r = pos[p, 0], pos[p, 1], dirs[p, 0], dirs[p, 1], radius[p]
        s = 0.0
        floor = min(margin, _dist_at(dist, ox, oy, res, x, y) - half - r)  # inside the margin: no closer
        for _ in range(iters):
            c = _dist_at(dist, ox, oy, res, x + dx * s, y + dy * s) - half - r
            step = max(c - floor, 0.0)
            if step < creep:  # at the floor: creep on while the clearance does not shrink (away or along)
                c2 = _dist_at(dist, ox, oy, res, x + dx * (s + creep), y + dy * (s + creep)) - half - r
                if c2 >= c - 1e-9:
                    step = creep
            s = min(s + step, reach)
            if s >= reach or step <= 1e-6:
                break
        out[p] = s


def limit_escape(p, field, pos: np.ndarray, radius: np.ndarray, vmax: np.ndarray, u: np.ndarray,
                 f_att: np.ndarray, avoiding: np.ndarray) -> np.ndarray:
    """Cap the sideways part of avoiding robots' commands by the room the walls leave on that side.

    The repulsion of eq. 3-7 and the escape of section 5.4 push a robot
    sideways off its path whatever lies there. Here, for each robot that is
    ``avoiding`` something, the command's component perpendicular to the
    attraction (direction e) is limited to the speed from which it can still
    brake before the wall with half its acceleration, sqrt(max_accel room)
    (the turn back along the path uses the other half: with all of it the
    robot overshot the margin by 0.12 m). The room is the free distance along
    e (`room_along`, keeping ``safety_margin``) from the robot and from the
    points 0.5 ... 3 s ahead at full speed along the attraction, the way it
    goes once the obstacle has passed: a wall block just ahead counts
    (measured along the command instead, a 1 m/s robot dodged down beside such
    a block and then drove into its side). Without walls (no field) u is
    unchanged, so the paper's empty-world runs are untouched.

    Parameters
    ----------
    p : ControllerParams
    field : StaticField or None
    pos, u, f_att : ndarray (N, 2)   positions [m], commands [m/s], attraction
    radius, vmax : ndarray (N,)      [m], [m/s]
    avoiding : ndarray (N,) bool     robots whose command has a repulsion or escape part

    Returns
    -------
    ndarray (N, 2)
        The limited commands [m/s] (a copy when any changed).
    """
    if field is None or not avoiding.any():
        return u
    an = _norm(f_att)
    sel = np.flatnonzero(avoiding & (an > _EPS))
    if not len(sel):
        return u
    a = f_att[sel] / an[sel, None]
    us = u[sel]
    lat = us - a * np.einsum("pk,pk->p", us, a)[:, None]
    ln = _norm(lat)
    keep = ln > 1e-6
    sel, a, lat, ln = sel[keep], a[keep], lat[keep], ln[keep]
    if not len(sel):
        return u
    e = lat / ln[:, None]
    k = len(sel)
    taus = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    ahead = a * vmax[sel, None]
    starts = np.concatenate([pos[sel] + ahead * tau for tau in taus])
    # beyond vmax^2 / max_accel of room the cap is above max_speed: no need to look farther
    reach = float((vmax[sel] ** 2).max()) / p.max_accel + 0.01
    room = room_along(field, starts, np.tile(e, (len(taus), 1)), np.tile(radius[sel], len(taus)),
                      margin=p.safety_margin, reach=reach).reshape(len(taus), k).min(axis=0)
    cap = np.sqrt(p.max_accel * room)
    over = np.maximum(ln - cap, 0.0)
    if not over.any():
        return u
    u = u.copy()
    u[sel] -= e * over[:, None]
    return u


def keep_right(p, field, pos: np.ndarray, radius: np.ndarray, vmax: np.ndarray, u: np.ndarray,
               f_att: np.ndarray, active: np.ndarray, ii: np.ndarray, jj: np.ndarray, opos: np.ndarray,
               ovel: np.ndarray, orad: np.ndarray, is_robot: np.ndarray) -> np.ndarray:
    """Keep right of oncoming robots: a sideways bias of the command, bounded by the walls' room.

    A robot i with another robot j ahead along its attraction a (0 < ahead <=
    ``keep_right_distance``), coming towards it (v_j . a < -max(0.05 m/s, 0.7 |v_j|),
    within about 45 degrees of head-on), and not
    yet passing on its left by r_i + r_j + ``keep_right_gap``, adds a velocity
    ``keep_right * max_speed`` towards its right (a rotated by -90 degrees).
    Both robots of a head-on pair do it, so they pass on the right like the
    head-on rule of the escape (section 5.4) and the traffic rule, each taking
    half the offset (the reciprocal idea of ORCA, van den Berg et al. 2011).
    The sideways speed is capped by sqrt(max_accel room), room the free
    distance to the right (`room_along`, keeping ``keep_right_gap``), so in a
    two-way aisle the robot settles in its right lane instead of bouncing
    between the walls and the other robot.

    Parameters
    ----------
    p : ControllerParams
    field : StaticField or None      no walls when None
    pos, u, f_att : ndarray (N, 2)   robots [m], commands [m/s], attraction
    radius, vmax : ndarray (N,)
    active : ndarray (N,) bool       robots the bias may change
    ii, jj : ndarray (P,)            robot-obstacle pairs in range (`planning.controller.step`)
    opos, ovel, orad : ndarray       every obstacle (tracks, then robots)
    is_robot : ndarray (len(opos),) bool

    Returns
    -------
    ndarray (N, 2)
        Commands [m/s], no faster than ``max_speed``.
    """
    if p.keep_right <= 0 or not len(ii):
        return u
    an = _norm(f_att)
    onc = np.zeros(len(u), np.bool_)
    _oncoming(np.ascontiguousarray(pos, float), np.ascontiguousarray(f_att, float), an,
              np.ascontiguousarray(radius, float), np.ascontiguousarray(active, np.bool_), ii, jj,
              np.ascontiguousarray(opos, float), np.ascontiguousarray(ovel, float),
              np.ascontiguousarray(orad, float), np.ascontiguousarray(is_robot, np.bool_),
              float(p.keep_right_distance), float(p.keep_right_gap), _ONCOMING, onc)
    if not onc.any():
        return u
    rob = np.flatnonzero(onc)
    a = f_att[rob] / an[rob, None]
    right = np.stack([a[:, 1], -a[:, 0]], 1)
    lat = p.keep_right * vmax[rob]
    if field is not None:
        reach = float((lat ** 2).max()) / p.max_accel + 0.01  # more room does not raise the cap
        room = room_along(field, pos[rob], right, radius[rob], margin=p.keep_right_gap, reach=reach)
        lat = np.minimum(lat, np.sqrt(p.max_accel * room))
    # the bias replaces whatever sideways part the command had towards the right
    us = u[rob]
    cur = np.einsum("pk,pk->p", us, right)
    add = np.maximum(lat - np.maximum(cur, 0.0), 0.0)
    un = us + right * add[:, None]
    spd = _norm(un)
    un *= np.minimum(1.0, vmax[rob] / np.maximum(spd, _EPS))[:, None]
    u = u.copy()
    u[rob] = un
    return u


@numba.njit(cache=True, nogil=True)
def _oncoming(pos, f_att, an, radius, active, ii, jj, opos, ovel, orad, is_robot, dist, gap, cos_on,
              out):  # pragma: no cover - compiled
    """`keep_right`'s test over the pairs: out[i] when robot i has an oncoming robot to pass."""
    for q in range(ii.shape[0]):
        i, j = ii[q], jj[q]
        if out[i] or not is_robot[j] or not active[i] or an[i] <= _EPS:
            continue
        ax, ay = f_att[i, 0] / an[i], f_att[i, 1] / an[i]
        rx, ry = opos[j, 0] - pos[i, 0], opos[j, 1] - pos[i, 1]
        ahead = rx * ax + ry * ay
        if ahead <= 0.0 or ahead > dist:
            continue
        left = -(rx * ay - ry * ax)  # rel . right, right = (ay, -ax); the other's offset to my left
        need = radius[i] + orad[j] + gap
        if left >= need or left <= -need:
            continue
        closing = ovel[j, 0] * ax + ovel[j, 1] * ay
        if closing < -max(0.05, cos_on * math.sqrt(ovel[j, 0] ** 2 + ovel[j, 1] ** 2)):
            out[i] = True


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


def evade(p, robots, u, f_att, active, ii, jj, rel, opos, ovel, orad, okey, field, evade_key, evade_side,
          is_track: np.ndarray | None = None):
    """Predictive mode: replace threatened robots' commands by the best-scoring candidate velocity.

    A threatened robot commits to passing its most urgent threat on one side (``evade_key``, ``evade_side``:
    +1 with the obstacle on its right, -1 on its left, from the command's miss vector when the commitment
    starts); a candidate that passes the committed obstacle on the other side costs 3 (`_collision_cost`).

    **A track passes on the robot's own side of its line of travel** (``is_track``, per obstacle; None: no
    obstacle is a track). The miss vector's side is the relative velocity's, and against a walker faster
    than the robot it lay across the walker's line in front of it (docs/obstacles.md "Walker contacts on
    the per-robot goal draw, traced": r005 x o8, r001 x o7). So for a committed track that moves (above
    0.01 m/s), with the robot off its line, the side is the safety layer's: pass on your own side, never
    cut across in front (`planning.safety_lines`, the own-side leg of the velocity obstacle, Fiorini and
    Shiller, IJRR 1998; docs/obstacles.md "Robots cut across fast walkers' paths"). Each candidate's path
    is known here, so the rule is tested on it (constant velocities, as the collision cost): a candidate
    whose relative path crosses the track's line of travel ahead of the track within the horizon costs
    what passing a committed obstacle on the wrong side costs (3). Stepping away, waiting beside the line
    and crossing it behind the track cost nothing, and so does every candidate once the track has gone by
    (there `track_side`'s sign, made for a track still coming, would pick the leg in front of it). A
    standing track, or a robot on its line (no own side), keeps the committed side; robots as threats
    keep it too.

    Parameters
    ----------
    p : ControllerParams
    robots : the fleet (``radius``, ``max_speed``, ``pos``)
    u, f_att : ndarray (N, 2)            commands [m/s], attraction
    active : ndarray (N,) bool           robots that may evade
    ii, jj : ndarray (P,)                robot-obstacle pairs in range; rel (P, 2) robot minus obstacle [m]
    opos, ovel, orad, okey : ndarray     every obstacle's position [m], velocity [m/s], radius [m], identity
    field : StaticField or None
    evade_key, evade_side : ndarray (N,) the commitments of the last tick
    is_track : ndarray (len(opos),) bool or None

    Returns
    -------
    (u, threat_robot, evade_key, evade_side)
    """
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
    own = np.zeros(len(ovel), np.bool_) if is_track is None else _own_side_tracks(ovel, is_track)
    _collision_cost(np.ascontiguousarray(cand), pi_, pj, np.ascontiguousarray(prel), R[sel],
                    np.ascontiguousarray(ovel), okey, evade_key[tr], evade_side[tr].astype(np.int64),
                    hor[tr], own, cost)
    # Progress towards the anchor, and a little loyalty to the APF command.
    gdir = f_att[tr] / np.maximum(_norm(f_att[tr]), _EPS)[:, None]
    vms = np.maximum(vm, _EPS)
    cost += (1.0 - np.einsum("tkc,tc->tk", cand, gdir) / vms)
    cost += 0.2 * np.hypot(*(cand - u[tr][:, None, :]).transpose(2, 0, 1)) / vms
    if field is not None:
        # Walls: a candidate must leave the robot room to brake (v^2 / 2 a, plus one tick of
        # reaction at v) before its disc comes within safety_margin of a wall along its heading.
        # Point samples at 0.5, 1 and 2 s missed walls between them and ignored braking.
        sp = np.hypot(cand[..., 0], cand[..., 1]).reshape(-1)
        dirs = cand.reshape(-1, 2) / np.maximum(sp, _EPS)[:, None]
        stop = sp * sp / (2.0 * p.max_accel) + sp * 0.1
        room = room_along(field, np.repeat(robots.pos[tr], K, axis=0), dirs, np.repeat(robots.radius[tr], K),
                          margin=p.safety_margin, reach=float(stop.max()) + 0.1)
        short = np.where(sp > 1e-6, np.maximum(stop - room, 0.0), 0.0).reshape(len(tr), K)
        cost += 5.0 * (short > 0) + 10.0 * np.minimum(short / max(p.safety_margin, 1e-3), 2.0)
    best = np.argmin(cost, axis=1)
    u = u.copy()
    u[tr] = cand[np.arange(len(tr)), best]
    return u, threat_robot, evade_key, evade_side


def _own_side_tracks(ovel: np.ndarray, is_track: np.ndarray) -> np.ndarray:
    """Obstacles passed on the robot's own side of their line of travel: the tracks that move (`evade`)."""
    return np.asarray(is_track, np.bool_) & (np.einsum("jk,jk->j", ovel, ovel) > STANDING_SPEED ** 2)


@numba.njit(cache=True, nogil=True)
def _collision_cost(cand, pi_, pj, prel, R, ovel, okey, evade_key, evade_side, horizon, own_side,
                    cost):  # pragma: no cover - compiled
    # horizon: (T,) look-ahead [s] of each threatened robot; own_side: (J,) obstacles passed on own side
    """Add each candidate velocity's collision cost against each obstacle pair of its robot.

    Per pair and candidate: the closest approach within the horizon under
    constant velocities; a shortfall below R (both radii + margin) costs
    10 x its relative depth + 5 x its urgency (1 - t / horizon); passing a
    committed obstacle on the other side costs 3. For a committed track of
    ``own_side`` with the robot off its line, the other side is across the
    track's line of travel ahead of it: the relative path d + w t (d robot
    minus track) meets the line, det(o, d + w t) = 0, at 0 < t <= horizon
    with (d + w t) . o > 0 (`evade`).
    """
    K = cand.shape[1]
    for q in range(pi_.shape[0]):
        t = pi_[q]
        j = pj[q]
        rx, ry = prel[q, 0], prel[q, 1]
        committed = okey[j] == evade_key[t]
        ox, oy = ovel[j, 0], ovel[j, 1]
        off = ox * ry - oy * rx  # det(o, d): |o| times the robot's offset from the track's line
        own = committed and own_side[j] and abs(off) > _ON_LINE * math.sqrt(ox * ox + oy * oy)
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
            if own:
                dow = ox * wy - oy * wx  # det(o, w) = det(o, candidate): how fast it closes on the line
                if dow != 0.0:
                    tc = -off / dow
                    if 0.0 < tc <= horizon[t] and (rx + wx * tc) * ox + (ry + wy * tc) * oy > 0.0:
                        c += 3.0  # crosses the track's line ahead of it
            elif committed:
                side = 1 if wx * my - wy * mx > 0.0 else -1
                if side != evade_side[t]:
                    c += 3.0
            cost[t, k] += c
