"""Compiled stages of `planning.control.pipeline`: the same arithmetic as the numpy they replace, in one call.

A worker's tick pays every numpy call of the step once per tick whatever its share of the fleet (about 1-3 us
each on small arrays): with 3 workers of 1000 robots each pays it for 333, and the fleet three times
(docs/sharding.md "A worker's per-tick fixed cost, cut (fixedcost)"). The kernels here do one stage's work
per robot in one loop, in the same order of floating-point operations as the numpy code (``np.hypot`` is
the same C function; no fast-math, no contraction), so every result is bit for bit the numpy code's:
`tests/planning/test_fused_stages.py` compares them with the numpy reference on random batches (NaN, paths
of every length, goals reached, failed robots), and `bench.step_replay` replays recorded steps.
"""

from __future__ import annotations

import numba
import numpy as np

from planning.anchors import anchor_after
from planning.control.state import FAILED, IDLE, NAVIGATING, REACHED, STUCK

__all__ = ["actuation_kernel", "anchors_kernel", "command_kernel", "obstacles_kernel", "parked_kernel",
           "progress_kernel",
           "reference_kernel", "within_kernel"]

_EPS = 1e-12  # planning.apf._EPS


@numba.njit(cache=True, nogil=True)
def anchors_kernel(wp, nwp, pos, index, reached0, remaining, failed, follow, switch_radius, goal_tolerance,
                   xi, d_star):  # pragma: no cover - compiled
    """The anchors stage of N robots (`planning.control.pipeline.anchors` for the rows it computes).

    ``wp`` (N, K, 2) paths [m], ``nwp`` (N,) their lengths, ``pos`` (N, 2) [m], ``index`` (N,) the carried
    anchors, ``reached0`` (N,) the carried flag, ``remaining`` (N, K) [m] path length after each waypoint,
    ``failed`` (N,), ``follow`` (N,) robots that follow the waypoints (the others aim at the goal). The
    anchor rule, `planning.anchors.anchor_after` (advance while within ``switch_radius`` [m]), then the goal
    reached within ``goal_tolerance`` [m], the active robots and the attraction (`planning.apf.attraction`,
    gain ``xi`` [1/s], conic beyond ``d_star`` [m]; 0 for inactive robots). Returns has_path, anchor_idx,
    anchor (N, 2), reached, to_goal [m], active, f_att (N, 2), dist_to_go [m]."""
    n = pos.shape[0]
    has_path = np.empty(n, np.bool_)
    idx_out = np.empty(n, np.int64)
    anchor = np.empty((n, 2))
    reached = np.empty(n, np.bool_)
    to_goal = np.empty(n)
    active = np.empty(n, np.bool_)
    f_att = np.empty((n, 2))
    dist_to_go = np.empty(n)
    for i in range(n):
        hp = nwp[i] > 0
        last = max(nwp[i] - 1, 0)
        idx = anchor_after(wp, nwp, pos, index, follow, switch_radius, i)
        ax, ay = wp[i, idx, 0], wp[i, idx, 1]
        tg = np.hypot(wp[i, last, 0] - pos[i, 0], wp[i, last, 1] - pos[i, 1])
        r = reached0[i] or (hp and tg <= goal_tolerance)
        act = hp and not r and not failed[i]
        dx, dy = ax - pos[i, 0], ay - pos[i, 1]
        dist = np.hypot(dx, dy)
        to_go = dist + remaining[i, idx]
        if act:
            # xi * min(to_go, d_star), as np.minimum (NaN passes)
            mag = xi * (to_go if (to_go <= d_star or to_go != to_go) else d_star)
            s = mag / (dist if (dist >= _EPS or dist != dist) else _EPS)
            f_att[i, 0], f_att[i, 1] = dx * s, dy * s
        else:
            f_att[i, 0], f_att[i, 1] = 0.0, 0.0
        has_path[i], idx_out[i], reached[i], to_goal[i], active[i] = hp, idx, r, tg, act
        anchor[i, 0], anchor[i, 1] = ax, ay
        dist_to_go[i] = to_go
    return has_path, idx_out, anchor, reached, to_goal, active, f_att, dist_to_go


@numba.njit(cache=True, nogil=True)
def obstacles_kernel(tpos, tvel, trad, pos, vel, rad, elliptic, k1, b, keep_right, D,
                     gap):  # pragma: no cover - compiled
    """The obstacles of a step (M tracks, then the N robots) and their reach, as the numpy of
    `planning.control.pipeline.obstacles` outside the predictive mode: ``opos``, ``ovel``, ``orad``,
    ``owner`` (the robot each is, -1: a track), ``centre`` and ``reach`` [m] (eq. 7's circumscribed circle
    when ``elliptic``, gain ``k1`` [s], range ``b`` [m]; widened for keep-right's oncoming test with
    ``keep_right``, its distance ``D`` [m] and ``gap`` [m])."""
    m, n = tpos.shape[0], pos.shape[0]
    o = m + n
    opos = np.empty((o, 2))
    ovel = np.empty((o, 2))
    orad = np.empty(o)
    owner = np.empty(o, np.int64)
    for j in range(m):
        opos[j, 0], opos[j, 1], ovel[j, 0], ovel[j, 1] = tpos[j, 0], tpos[j, 1], tvel[j, 0], tvel[j, 1]
        orad[j], owner[j] = trad[j], -1
    rmax = rad[0] if n else 0.0
    for i in range(n):
        j = m + i
        opos[j, 0], opos[j, 1], ovel[j, 0], ovel[j, 1] = pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1]
        orad[j], owner[j] = rad[i], i
        rmax = rmax if (rmax >= rad[i] or rmax != rmax) else rad[i]  # np.max (NaN passes)
    centre = np.empty((o, 2))
    reach = np.empty(o)
    bb = b * b
    for j in range(o):
        s = np.hypot(ovel[j, 0], ovel[j, 1])
        if elliptic:
            cc = k1 * s
            reach[j] = np.sqrt(bb + cc * cc) + orad[j] + rmax
            f = k1 * (1.0 if s > 0 else 0.0)
            centre[j, 0], centre[j, 1] = opos[j, 0] + ovel[j, 0] * f, opos[j, 1] + ovel[j, 1] * f
        else:
            reach[j] = b + orad[j] + rmax
            centre[j, 0], centre[j, 1] = opos[j, 0], opos[j, 1]
        if keep_right and j >= m and s > 0.05:
            # oncoming for robots up to D ahead of it: within 0.74 D + radii + gap of the point D / 2 ahead
            h = 0.5 * D / s
            cx, cy = opos[j, 0] + ovel[j, 0] * h, opos[j, 1] + ovel[j, 1] * h
            r = np.hypot(cx - centre[j, 0], cy - centre[j, 1]) + (0.74 * D + orad[j] + rmax + gap)
            reach[j] = reach[j] if (reach[j] >= r or reach[j] != reach[j]) else r
    return opos, ovel, orad, owner, centre, reach


@numba.njit(cache=True, nogil=True, inline="always")
def _min(a, b):  # pragma: no cover - compiled
    """``np.minimum(a, b)`` of two floats: ``a`` when ``a <= b`` or ``a`` is NaN, else ``b`` (NaN passes)."""
    return a if (a <= b or a != a) else b


@numba.njit(cache=True, nogil=True, inline="always")
def _max(a, b):  # pragma: no cover - compiled
    """``np.maximum(a, b)`` of two floats (NaN passes)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True, nogil=True)
def command_kernel(f_att, f_rep, f_esc, f_static, vmax, to_goal, dist_to_go, active, xi, d_star, max_accel,
                   goal_tolerance, dt):  # pragma: no cover - compiled
    """The APF command [m/s] of N robots before the escape's wall limit and keep-right, as the numpy of
    `planning.control.pipeline.command`: the four forces (N, 2) summed, saturated at ``xi * min(d_star, L)``
    (L = ``dist_to_go`` [m]), braked within ``to_goal`` [m] at ``max_accel`` [m/s^2], and no further than the
    goal in ``dt`` [s]; 0 for inactive robots."""
    n = f_att.shape[0]
    u = np.empty((n, 2))
    brake_gain = 2.0 * max_accel
    half_tol = 0.5 * goal_tolerance
    dt_min = max(dt, 1e-6)
    for i in range(n):
        fx = f_att[i, 0] + f_rep[i, 0] + f_esc[i, 0] + f_static[i, 0]
        fy = f_att[i, 1] + f_rep[i, 1] + f_esc[i, 1] + f_static[i, 1]
        if not active[i]:
            u[i, 0], u[i, 1] = 0.0, 0.0
            continue
        fmag = np.hypot(fx, fy)
        vm, tg = vmax[i], to_goal[i]
        f_sat = xi * _max(_min(d_star, dist_to_go[i]), 1e-6)
        speed = vm * _min(1.0, fmag / f_sat)
        brake = np.sqrt(brake_gain * _max(tg - half_tol, 0.0))
        speed = _min(speed, _max(brake, _min(vm, 0.02)))
        speed = _min(speed, tg / dt_min)
        m = _max(fmag, _EPS)
        u[i, 0], u[i, 1] = fx / m * speed, fy / m * speed
    return u


@numba.njit(cache=True, nogil=True)
def actuation_kernel(vel, u, vmax, active, safety_changed, lim):  # pragma: no cover - compiled
    """The acceleration-limited world command [m/s] of N robots, within their ``vmax``, as the numpy of
    `planning.control.pipeline.actuation` (``vel`` the reference velocity, ``u`` the layer's command,
    ``lim`` = max_accel * dt [m/s]): 0 for a robot neither active nor changed by the layer that drives at
    most ``lim``; a non-finite command becomes 0 (`planning.control.vectors.within`)."""
    n = vel.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        vx, vy = vel[i, 0], vel[i, 1]
        dx, dy = u[i, 0] - vx, u[i, 1] - vy
        f = _min(1.0, lim / _max(np.hypot(dx, dy), _EPS))
        cx, cy = vx + dx * f, vy + dy * f
        if not active[i] and not safety_changed[i] and np.hypot(vx, vy) <= lim:
            cx, cy = 0.0, 0.0
        s = np.hypot(cx, cy)
        if np.isfinite(s):  # within(): scaled into |v| <= vmax
            scale = vmax[i] / _max(s, _max(vmax[i], 1e-12))
            out[i, 0], out[i, 1] = cx * scale, cy * scale
        else:
            out[i, 0], out[i, 1] = 0.0, 0.0
    return out


@numba.njit(cache=True, nogil=True)
def parked_kernel(pos, rad, active, ii, jj, owner, gap):  # pragma: no cover - compiled
    """The rule of `planning.parked.blocked_by_parked` (its entry point): which of N robots (``pos``
    (N, 2) [m], ``rad`` (N,) [m]) are ``active`` and within ``gap`` [m] (disc to disc) of a robot that is
    not, over the step's candidate pairs ``ii``, ``jj`` (``owner`` (M + N,): the robot each obstacle is,
    -1 a track): ``hypot(dx, dy) - r_i - r_j <= gap`` (tests/planning/test_fused_stages.py keeps the
    numpy form as its oracle)."""
    out = np.zeros(pos.shape[0], np.bool_)
    for k in range(ii.shape[0]):
        i, j = ii[k], owner[jj[k]]
        if j < 0 or not active[i] or active[j]:
            continue
        d = np.hypot(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]) - rad[i] - rad[j]
        if d <= gap:
            out[i] = True
    return out


@numba.njit(cache=True, nogil=True)
def progress_kernel(pos, active, ref_pos0, ref_t0, stuck0, pred_r, goal_only, crowd, replan, blocked,
                    has_path, reached, failed, t, stuck_distance, stuck_time, parked_time,
                    parked):  # pragma: no cover - compiled
    """The progress checker of N robots, as the numpy of `planning.control.pipeline.progress`: the
    reference pose and time (moved ``stuck_distance`` [m] since, or inactive: now), stuck (active and not
    moved for ``stuck_time`` [s]; with ``parked``, a replanning robot ``blocked`` by a parked one for
    ``parked_time``; ``blocked`` is read only then), who wants a replan (a robot replans with ``replan`` in
    the predictive mode ``pred_r``, or with the layer on, ``crowd``, in a mode with anchors, not
    ``goal_only``), the state codes (`planning.control.state`)."""
    n = pos.shape[0]
    ref_pos = np.empty((n, 2))
    ref_t = np.empty(n)
    stuck = np.empty(n, np.bool_)
    want = np.empty(n, np.bool_)
    code = np.empty(n, np.int64)
    for i in range(n):
        replans = (pred_r[i] or (crowd and not goal_only[i])) and replan
        moved = np.hypot(pos[i, 0] - ref_pos0[i, 0], pos[i, 1] - ref_pos0[i, 1]) >= stuck_distance
        if moved or not active[i]:
            ref_pos[i, 0], ref_pos[i, 1], rt = pos[i, 0], pos[i, 1], t
        else:
            ref_pos[i, 0], ref_pos[i, 1], rt = ref_pos0[i, 0], ref_pos0[i, 1], ref_t0[i]
        ref_t[i] = rt
        s = active[i] and (t - rt >= stuck_time)
        if parked:
            s = s or (replans and (t - rt >= parked_time) and blocked[i])
        stuck[i] = s
        want[i] = s and not stuck0[i] and replans
        k = NAVIGATING if has_path[i] else IDLE
        if s:
            k = STUCK
        if reached[i]:
            k = REACHED
        if failed[i]:
            k = FAILED
        code[i] = k
    return ref_pos, ref_t, stuck, want, code


@numba.njit(cache=True, nogil=True)
def within_kernel(v, vmax):  # pragma: no cover - compiled
    """`planning.control.vectors.within`: velocities (N, 2) [m/s] scaled into |v| <= vmax (N,), non-finite
    rows 0."""
    n = v.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        s = np.hypot(v[i, 0], v[i, 1])
        if np.isfinite(s):
            scale = vmax[i] / _max(s, _max(vmax[i], 1e-12))
            out[i, 0], out[i, 1] = v[i, 0] * scale, v[i, 1] * scale
        else:
            out[i, 0], out[i, 1] = 0.0, 0.0
    return out


@numba.njit(cache=True, nogil=True)
def reference_kernel(prev, cmd_t, vel, vmax, served, t, fresh_s, lag):  # pragma: no cover - compiled
    """`planning.control.pipeline.velocity_reference`'s rows: the last command ``prev`` (N, 2) [m/s] (within
    ``vmax``) where it is finite, at most ``fresh_s`` [s] old at ``t`` (``cmd_t`` [s]) and within ``lag``
    [m/s] of the measured ``vel``, for the ``served`` rows (a path, not obstacle-only); else ``vel``.
    Returns the reference and whether any row took its command."""
    n = vel.shape[0]
    out = np.empty((n, 2))
    anyok = False
    for i in range(n):
        px, py = prev[i, 0], prev[i, 1]
        ok = served[i] and np.isfinite(px) and np.isfinite(py) and (t - cmd_t[i] <= fresh_s) \
            and np.hypot(px - vel[i, 0], py - vel[i, 1]) <= lag
        if ok:
            anyok = True
            s = np.hypot(px, py)
            scale = vmax[i] / _max(s, _max(vmax[i], 1e-12))  # within(): s is finite here
            out[i, 0], out[i, 1] = px * scale, py * scale
        else:
            out[i, 0], out[i, 1] = vel[i, 0], vel[i, 1]
    return out, anyok
