"""The safety layer: each robot's command replaced by the closest velocity safe over a short horizon.

A stage of the one control law (`planning.controller.step`, after the mode's
command and the predictive evasion, before the acceleration limit and the
kinematics), so the simulator and the Zenoh node get the same rule. Per robot
it solves a small 2-D program in velocity space, compiled with numba and
batched over robots:

    minimise |v - u|  over v  subject to  |v| <= max_speed,
                                          |v - v_now| <= max_accel * dt   (holonomic robots),
                                          a set of half-planes  v . n_k <= b_k

where u is the mode's command (the preferred velocity) and the half-planes are

- **walls**: every blocked boundary cell (and the ring of cells just outside
  the map) within braking reach of the robot, whose nearest point lies at
  distance d in direction n: ``v . n <= b(d - r - safety_gap_walls)`` with
  ``b(D)^2 / (2 max_accel) + b T = D``: at that approach speed the robot,
  holding the command for T and then braking, stops before its disc
  touches the cell. T is the time the command is really in force measured
  from the pose it answers: one tick ``dt`` plus the robot's ``pose_age``
  (`RobotBatch.pose_age`: how old the pose was at the tick, plus the
  expected delivery to the robot; the Zenoh node measures it, the simulator
  has none, T = dt), and with an old pose the braking deceleration shrinks
  to max_accel dt / T (`wall_speed`). The half-plane through the cell's
  nearest point excludes the whole (convex) cell, so a robot at a corner or in a corridor gets every
  wall it needs, not only the nearest;
- **other Lodestar robots**: ORCA half-planes (van den Berg, Guy, Lin,
  Manocha, "Reciprocal n-body collision avoidance", ISRR 2011) over the
  horizon ``safety_tau_robots``, each robot taking half the avoidance (the
  step serves every robot, so parked ones yield too); inside the gap each
  takes all of it and may close only halfway to contact over the horizon;
- **robot contact** (the wall rule for a pair, `_contact_line`): within braking reach of another
  robot, ``v . n <= v_now . n + resp (b(D) - (v_now - w) . n)``, D the free distance between the
  discs and b the wall rule's speed: two robots that both keep it stop before they touch. With
  ``safety_pair_responsibility`` (off by default), of two driving the same way along their line of
  centres the one behind takes the whole closing and keeps its braking distance to a leader that may
  brake at ``max_accel``, and the one ahead may stop (Responsibility-Sensitive Safety, Shalev-Shwartz et
  al. 2017: `planning.safety_lines.contact_bound`);
- **tracked obstacles**: the same velocity-obstacle half-plane under their
  constant-velocity prediction, over ``safety_tau_obstacles``, with full
  responsibility; head-on or within the horizon of a collision, its leg on the robot's own side of
  the track's line of travel, never across it in front of the track (`planning.safety_lines`).

The program is solved by an incremental randomised-style 2-D linear program
in the manner of RVO2's ``linearProgram1/2/3`` (written here from the paper's
description): constraints are added one at a time; when the current optimum
violates one, the new optimum lies on that constraint's line (a 1-D problem).
Where no velocity satisfies every half-plane, the least-violating one (the
smallest largest violation, in m/s) within the speed and acceleration limits
is taken (``linearProgram3``'s idea): the acceleration polygon stays hard,
walls and then the robot contact rule stay hard while they can be met with
it, then the tracks' half-planes while every one of them can be met too, so
only the robots' ORCA lines are relaxed (a person does not give way; two
robots both can: docs/obstacles.md "A walker's line before the robots'");
where a track cannot be met, the tracks and the ORCA lines are relaxed
together (relaxing the tracks alone pushed a robot into a boxed-in one,
tests/planning/test_safety_walker_push.py); where the contact rule cannot
be met, the least-violating velocity for it alone wins, and where not even the
walls can be met, the least-violating velocity for the walls alone (braking).
So a track in contact, whose half-plane asks for a change of metres per second,
can no longer make the program relax every robot pair up to that violation and
push a robot into another (docs/obstacles.md). A robot
whose acceleration-limited command already satisfies every half-plane is left
alone after one dot product per constraint.

Differential-drive robots get the 2-D optimum as the direction to steer to
(the step's heading controller turns towards it) and a cap on their forward
speed: the largest v for which the velocity they actually produce, v along
their current heading, satisfies every half-plane (a 1-D program). A
diff-drive robot can brake along its heading at any time, so walls stay safe;
scoring (v, w) candidates would cost far more for little gain at 20 Hz, where
the heading turns by at most max_yaw_rate * dt (0.075 rad) per tick.

Frames and units: world frame; metres, m/s, seconds.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

import planning.controller as _controller  # `_pairs`: the step's spatial-hash pair finding (imported lazily)
from planning.safety_lines import (
    _EPS,
    _RECOVER_S,
    _contact_line,
    _det,
    _halfplane,
    _vo_line,
    _wall_b,
    track_side,
)
from planning.safety_pairs import _MAX_AGE_S, _clip_age, _neighbour_pairs, _neighbours
from planning.track_turns import _drop_ahead

if TYPE_CHECKING:
    from planning.controller import ControllerParams, RobotBatch, StaticField, Tracks

__all__ = ["CHANGED_EPS", "WALL_BRAKE", "command_horizon", "safe_commands", "wall_speed"]

#: A command counts as changed by the layer when it moved by more than this [m/s].
CHANGED_EPS = 1e-3
#: Sides of the polygon inscribed in the acceleration disc (hard constraints of holonomic robots).
_ACCEL_SIDES = 8
#: Most wall half-planes per robot (the nearest cells are kept).
_MAX_WALLS = 48
#: Deceleration towards walls, as a share of max_accel, that the layer can always deliver: the polygon
#: inscribed in the acceleration disc reaches cos(pi / 8) of it, and braking towards two perpendicular walls
#: at once (a corner) leaves 1 / sqrt(2) of that to each.
WALL_BRAKE = math.cos(math.pi / _ACCEL_SIDES) / math.sqrt(2.0)
#: Share of the gap between discs that the layer already treats as contact.
_CONTACT_SHARE = 0.2


def wall_speed(D: np.ndarray | float, max_accel: float, dt: float,
               age: np.ndarray | float = 0.0) -> np.ndarray:
    """Largest approach speed [m/s] towards a wall at free distance ``D`` [m] that still stops in time.

    Solves ``b^2 / (2 a) + b T = D`` for b >= 0 with T = ``dt`` + ``age``
    [s] and a = `WALL_BRAKE` * ``max_accel`` * ``dt`` / T [m/s^2]: the
    command is in force for one tick of ``dt`` after it acts, and ``age``
    (the age of the pose it was computed on at the tick, plus its delivery;
    0 in the simulator) before that; then the robot brakes, and each later
    command, computed on a pose as old, can take only ``max_accel`` * ``dt``
    off the velocity that pose reported, the velocity of T before: the
    deceleration shrinks by dt / T. For D < 0 (inside the gap) it is
    D / 0.5 s: move away, gently. The same rule as the compiled `_walls`
    (`_wall_b`); with ``age`` 0 exactly the rule without it.

    >>> a = 1.0 / WALL_BRAKE
    >>> round(float(wall_speed(0.125 + 0.025, a, 0.05)), 6)
    0.5
    >>> round(float(wall_speed(0.25 + 0.05, a, 0.05, age=0.05)), 6)  # held 0.1 s, braked at half: 0.3 m
    0.5
    """
    D = np.asarray(D, float)
    hold, a = command_horizon(dt, max_accel, age)
    pos = a * (-hold + np.sqrt(hold * hold + 2.0 * np.maximum(D, 0.0) / a))
    return np.where(D >= 0.0, pos, D / max(_RECOVER_S, dt))


def command_horizon(dt: float, max_accel: float,
                    age: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """How long a command is safe for, and the braking the wall rule counts on after: its validity horizon.

    The budget `wall_speed` bounds a command with: it is in force for ``hold`` = ``dt`` + ``age`` [s]
    counted from the pose it answers (``age``: that pose's age at the tick plus the command's delivery,
    [s], clipped to [0, `_MAX_AGE_S`] as the compiled rule does; 0 in the simulator), then the robot
    brakes at ``brake`` = `WALL_BRAKE` * ``max_accel`` * ``dt`` / ``hold`` [m/s^2] (at age 0 exactly
    `WALL_BRAKE` * ``max_accel``). Driven longer than ``hold`` without a newer command, or braked more
    gently, the command may reach a wall the rule kept it from. The robot-robot rule (ORCA, half the
    avoidance each) needs no longer one: it counts on the other robot's next command a tick later, so the
    wall rule's ``hold`` bounds both. The controller node sends both with each command
    (`clients.protocol.Command` ``hold_s``, ``brake``); the robot side drives the command unchanged until
    ``pose_t + hold`` on its own clock and then brakes at least at ``brake``
    (`clients.command_filter.command_hold`), as a base's cmd_vel timeout, but per command.

    >>> h, b = command_horizon(0.05, 1.0, 0.05)
    >>> float(h), round(float(b), 4)
    (0.1, 0.3266)
    """
    age = np.asarray(age, float)
    # np.clip(np.nan_to_num(age), 0, _MAX_AGE_S), compiled for an array (`_clip_age`, a tick's fixed cost)
    age = _clip_age(np.ascontiguousarray(age).reshape(-1)).reshape(age.shape) if age.ndim else \
        np.clip(np.nan_to_num(age), 0.0, _MAX_AGE_S)
    hold = dt + age
    a = max(float(max_accel) * WALL_BRAKE, 1e-9)
    return hold, np.where(age > 0.0, a * dt / hold, a)


def safe_commands(
    params: ControllerParams,
    robots: RobotBatch,
    vel: np.ndarray,
    u: np.ndarray,
    active: np.ndarray,
    tracks: Tracks,
    field: StaticField | None,
    dt: float,
    cull: bool | None = None,
    turn_src: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """The closest safe velocity to each robot's command (the safety stage of `planning.controller.step`).

    Parameters
    ----------
    params : ControllerParams
        Uses ``max_accel`` and the ``safety_*`` parameters.
    robots : RobotBatch
        Positions, radii, speed limits, kinematics, headings and groups (N).
    vel : ndarray of shape (N, 2)
        Measured world velocities [m/s], already within each robot's max_speed.
    u : ndarray of shape (N, 2)
        The mode's command (preferred velocity) [m/s], within max_speed.
    active : ndarray of shape (N,) of bool
        Robots the layer serves (the step serves all: a parked robot, command
        0, steps aside from what would hit it); the others keep their command
        and count as still obstacles (full responsibility for the served ones).
    tracks : Tracks
        Moving obstacles (M), predicted at constant velocity.
    field : StaticField or None
        The static map's distance field (blocked cells hold 0); None: no walls.
    dt : float
        Time to the next tick [s].
    cull : bool, optional
        Passed to the step's pair finder (`planning.controller._pairs`).
    turn_src : ndarray of shape (K,) of int, optional
        The last K tracks are lane-end images (`planning.track_turns.turn_images`), image k standing
        for track ``turn_src[k]``: a robot ahead of that track has no pair with its image
        (`planning.track_turns.image_pairs`).

    Returns
    -------
    u_safe : ndarray of shape (N, 2)
        Safe world velocity [m/s]; for holonomic robots within max_accel * dt
        of ``vel`` wherever the layer changed it (the step's acceleration
        limit then leaves it as is).
    v_cap : ndarray of shape (N,) or None
        Differential-drive robots: largest safe forward speed [m/s] along the
        current heading (+inf where unconstrained, may be < 0: back off);
        None when there is no diff-drive robot.
    changed : ndarray of shape (N,) of bool
        The layer moved the (acceleration-limited) command by more than
        `CHANGED_EPS` (holonomic robots; the step adds the diff-drive speed cap).
    """
    p = params
    n = len(robots.pos)
    if n == 0 or not _count(active):
        any_diff = bool(_count(robots.diff_drive)) if n else False
        return u, (_full(n, np.inf) if any_diff else None), _zeros(n, bool)
    # the arithmetic of the numpy reference (tests/planning/_safety_numpy.py) in two compiled calls round
    # the step's pair finder (`_finder_input`, `_safe_kernel`: the layer's many small numpy steps and kernel
    # calls were most of a small batch's safety stage, docs/sharding.md "fixedcost" and "safetyfloor")
    m = len(tracks)
    pos = _contig(robots.pos, _F64)
    diff = _contig(robots.diff_drive, np.bool_)
    if m == 0 and n == 1 and field is None:  # a robot alone, no track, no wall: nothing can bind
        return _unchanged(u, diff)
    vel = _contig(vel, _F64)
    rad, vmax = _contig(robots.radius, _F64), _contig(robots.max_speed, _F64)
    active = _contig(active, np.bool_)
    tpos, tvel, trad = _contig(tracks.pos, _F64), _contig(tracks.vel, _F64), _contig(tracks.radius, _F64)
    gap, tau_o, tau_r = float(p.safety_gap_robots), float(p.safety_tau_obstacles), float(p.safety_tau_robots)
    look_pos, centre, reach, owner = _finder_input(pos, vel, rad, vmax, active, tpos, tvel, trad, tau_o,
                                                   tau_r, gap)
    ii, jj = _controller._pairs(look_pos, centre, reach, owner, cull)
    if len(ii) == 0 and field is None:  # no neighbour in reach and no walls: every command stands
        return _unchanged(u, diff)
    oo = getattr(robots, "obstacle_only", None)  # an obstacle-only row is not served, yet drives: reciprocal
    age = getattr(robots, "pose_age", None)  # how long each command is in force before the next (walls)
    if field is not None:
        dist = _contig(field.dist, _F64)
        ox, oy = field.origin
        res = float(field.resolution)
        has_field = True
    else:
        dist, ox, oy, res, has_field = _NO_FIELD, 0.0, 0.0, 1.0, False
    out, cap, changed = _safe_kernel(
        pos, vel, _contig(u, _F64), rad, vmax, diff, _contig(robots.yaw, _F64), active,
        _NO_BOOL if oo is None else _contig(oo, np.bool_),
        _NO_INT if robots.group is None else _contig(robots.group, np.int64),
        tpos, tvel, trad, _NO_INT if tracks.group is None else _contig(tracks.group, np.int64),
        tau_o, tau_r, gap, ii, jj,
        _NO_INT if turn_src is None else _contig(turn_src, np.int64),
        dist, float(ox), float(oy), res, has_field, float(p.safety_gap_walls), float(p.max_accel), float(dt),
        _NO_F64 if age is None else _contig(age, _F64).reshape(n), bool(p.safety_pair_responsibility))
    return out, (cap if _count(diff) else None), changed


# numpy's names bound once (a tick's fixed cost: `np.` look-ups and `ndarray.any()`, 1-5 us a call)
_F64 = np.float64
_contig, _array, _full, _zeros, _count = (np.ascontiguousarray, np.array, np.full, np.zeros,
                                           np.count_nonzero)


def _unchanged(u: np.ndarray, diff: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """`safe_commands`' answer where no half-plane binds: a copy of ``u`` [m/s], no cap (+inf) for the
    diff-drive robots ``diff`` (None if there is none), nothing changed."""
    n = len(u)
    return _array(u, _F64, order="C"), (_full(n, np.inf) if _count(diff) else None), _zeros(n, bool)


#: Stand-ins for an absent optional row array (`_safe_kernel` reads none of it then).
_NO_BOOL = np.zeros(0, np.bool_)
_NO_INT = np.zeros(0, np.int64)
_NO_F64 = np.zeros(0)


@numba.njit(cache=True, nogil=True)
def _finder_input(pos, vel, rad, vmax, active, tpos, tvel, trad, tau_o, tau_r, gap):  # pragma: no cover
    """The pair finder's input (`planning.safety_pairs._neighbours`): the served robots' positions and the
    neighbours' centres, reaches and owners."""
    _, _, _, _, _, _, centre, reach, owner, look = _neighbours(pos, vel, rad, vmax, active, tpos, tvel, trad,
                                                               tau_o, tau_r, gap)
    if look.shape[0] == pos.shape[0]:
        return pos, centre, reach, owner
    return pos[look], centre, reach, owner


@numba.njit(cache=True, nogil=True)
def _safe_kernel(pos, vel, u, rad, vmax, diff, yaw, active, oo, rgroup, tpos, tvel, trad, tgroup, tau_o,
                 tau_r, gap, ii, jj, src, dist, ox, oy, res, has_field, gap_w, amax, dt, age,
                 lead):  # pragma: no cover - compiled
    """`safe_commands` after the pair finder, in one call: the neighbours again (`_neighbours`, O(N + M)),
    the pairs (`_neighbour_pairs`, then `planning.track_turns._drop_ahead` for the ``src`` images), the
    clipped pose ages (`_clip_age`) and the programs (`_solve`). Empty ``oo``, ``rgroup``, ``tgroup``,
    ``age``: none given (no obstacle-only row, group 0, age 0). Returns ``out``, ``cap``, ``changed``."""
    n, m = pos.shape[0], tpos.shape[0]
    opos, ovel, orad, tau, ospeed, sel, _, _, _, look = _neighbours(pos, vel, rad, vmax, active, tpos, tvel,
                                                                    trad, tau_o, tau_r, gap)
    drives = active.copy()
    if oo.shape[0]:
        for i in range(n):
            drives[i] = active[i] or oo[i]
    rg = rgroup if rgroup.shape[0] else np.zeros(n, np.int64)
    tg = tgroup if tgroup.shape[0] == m else np.zeros(m, np.int64)
    start, pj, resp, pair_tau, nmax = _neighbour_pairs(pos, rad, vmax, look, ii, jj, sel, opos, orad, tau,
                                                       ospeed, drives, m, gap, rg, tg)
    if src.shape[0]:
        start, pj, resp, pair_tau, nmax = _drop_ahead(pos, start, pj, resp, pair_tau, m, src, tpos, tvel)
    ages = _clip_age(age) if age.shape[0] else np.zeros(n)
    out = u.copy()
    cap = np.full(n, np.inf)
    changed = np.zeros(n, np.bool_)
    _solve(pos, vel, u, rad, vmax, diff, yaw, active, start, pj, opos, ovel, orad, resp, pair_tau, gap, m,
           dist, ox, oy, res, has_field, gap_w, amax, dt, ages, nmax, out, cap, changed, lead)
    return out, cap, changed


#: The field of a batch without walls (`_solve` reads none of it then).
_NO_FIELD = np.zeros((1, 1))


# --------------------------------------------------------------------------- compiled kernels
# A line k is row k of an (K, 4) array: a point (x, y) and a unit direction (dx, dy); the feasible
# side is on its left: det(d, p - v) <= 0. The neighbours' lines are `planning.safety_lines`.


@numba.njit(cache=True, nogil=True)
def _lp1(L, k, radius, ox, oy, use_dir, res):  # pragma: no cover - compiled
    """Best point on line k subject to lines 0..k-1 and |v| <= radius; False if none exists.

    Objective: closest to (ox, oy), or (use_dir) farthest along the unit direction (ox, oy).
    """
    px, py, dx, dy = L[k, 0], L[k, 1], L[k, 2], L[k, 3]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False  # the line misses the speed disc
    s = math.sqrt(disc)
    t_lo = -dot - s
    t_hi = -dot + s
    for j in range(k):
        qx, qy, ex, ey = L[j, 0], L[j, 1], L[j, 2], L[j, 3]
        # on v = p + t d, constraint j reads  t * det(e, d) >= det(e, q - p)
        B = _det(ex, ey, dx, dy)
        A = _det(ex, ey, qx - px, qy - py)
        if abs(B) <= _EPS:
            if A > _EPS:
                return False  # parallel and on the wrong side of j
            continue
        t = A / B
        if B > 0.0:
            t_lo = max(t_lo, t)
        else:
            t_hi = min(t_hi, t)
        if t_lo > t_hi:
            return False
    if use_dir:
        t = t_hi if ox * dx + oy * dy > 0.0 else t_lo
    else:
        t = min(max(dx * (ox - px) + dy * (oy - py), t_lo), t_hi)
    res[0] = px + t * dx
    res[1] = py + t * dy
    return True


@numba.njit(cache=True, nogil=True)
def _lp2(L, nl, radius, ox, oy, use_dir, res):  # pragma: no cover - compiled
    """Optimum over lines 0..nl-1 and the speed disc; returns nl, or the first line that made it infeasible.

    On failure ``res`` holds the optimum of the lines before the failing one.
    """
    if use_dir:
        res[0] = ox * radius
        res[1] = oy * radius
    else:
        oo = ox * ox + oy * oy
        if oo > radius * radius:
            f = radius / math.sqrt(oo)
            res[0] = ox * f
            res[1] = oy * f
        else:
            res[0] = ox
            res[1] = oy
    keep = np.empty(2)
    for k in range(nl):
        if _det(L[k, 2], L[k, 3], L[k, 0] - res[0], L[k, 1] - res[1]) > 0.0:
            keep[0], keep[1] = res[0], res[1]
            if not _lp1(L, k, radius, ox, oy, use_dir, res):
                res[0], res[1] = keep[0], keep[1]
                return k
    return nl


@numba.njit(cache=True, nogil=True)
def _lp3(L, nl, n_hard, begin, radius, res, scratch):  # pragma: no cover - compiled
    """Least-violating velocity: minimise the largest violation of the soft lines n_hard..nl-1.

    Lines 0..n_hard-1 stay hard. Each time a soft line is violated by more
    than the current worst, the optimum moves as far into it as the hard lines
    and the equal-violation bisectors with the earlier soft lines allow.
    """
    worst = 0.0
    keep = np.empty(2)
    for i in range(begin, nl):
        px, py, dx, dy = L[i, 0], L[i, 1], L[i, 2], L[i, 3]
        if _det(dx, dy, px - res[0], py - res[1]) <= worst:
            continue
        k = 0
        for h in range(n_hard):
            scratch[k, :] = L[h, :]
            k += 1
        for j in range(n_hard, i):
            qx, qy, ex, ey = L[j, 0], L[j, 1], L[j, 2], L[j, 3]
            dd = _det(dx, dy, ex, ey)
            if abs(dd) <= _EPS:
                if dx * ex + dy * ey > 0.0:
                    continue  # same direction: j is never the worse one where i is worst
                bx = 0.5 * (px + qx)
                by = 0.5 * (py + qy)
            else:
                t = _det(ex, ey, px - qx, py - qy) / dd
                bx = px + t * dx
                by = py + t * dy
            cx = ex - dx
            cy = ey - dy
            cn = math.sqrt(cx * cx + cy * cy)
            if cn <= _EPS:
                continue
            scratch[k, 0] = bx
            scratch[k, 1] = by
            scratch[k, 2] = cx / cn
            scratch[k, 3] = cy / cn
            k += 1
        keep[0], keep[1] = res[0], res[1]
        # push as far as possible into line i: along its inward normal
        if _lp2(scratch, k, radius, -dy, dx, True, res) < k:
            res[0], res[1] = keep[0], keep[1]  # rounding only: the old result is feasible there
        worst = _det(dx, dy, px - res[0], py - res[1])


@numba.njit(cache=True, nogil=True)
def _walls(L, k0, x, y, r, vmax, dist, ox, oy, res, gap, amax, dt, hold, wd):  # pragma: no cover - compiled
    """Write wall half-planes from line k0 on; returns the line count after them.

    Every blocked cell with a free 4-neighbour (and the ring of cells just
    outside the map) whose square comes within braking reach gives
    v . n <= b(d - r - gap), n and d the direction and distance of the
    square's nearest point; ``amax`` is the braking deceleration [m/s^2],
    ``hold`` [s] the time the command is in force from the pose (`_wall_b`).
    ``wd`` (MAX, 3) is scratch: (d, nx, ny).
    """
    H, W = dist.shape
    reach = r + gap + vmax * vmax / (2.0 * amax) + vmax * hold + 0.5 * res
    ci = int(math.floor((x - ox) / res))
    cj = int(math.floor((y - oy) / res))
    edge = min(x - ox, y - oy, ox + W * res - x, oy + H * res - y)
    if 0 <= ci < W and 0 <= cj < H and edge > reach and dist[cj, ci] - 1.5 * res > reach:
        return k0  # nothing blocked within reach: the common case costs one look-up
    i0 = int(math.floor((x - reach - ox) / res))
    i1 = int(math.floor((x + reach - ox) / res))
    j0 = int(math.floor((y - reach - oy) / res))
    j1 = int(math.floor((y + reach - oy) / res))
    i0, i1 = max(i0, -1), min(i1, W)
    j0, j1 = max(j0, -1), min(j1, H)
    cnt = 0
    cap = wd.shape[0]
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            inside = 0 <= i < W and 0 <= j < H
            if inside:
                if dist[j, i] > 0.0:
                    continue
                boundary = ((i > 0 and dist[j, i - 1] > 0.0) or (i < W - 1 and dist[j, i + 1] > 0.0)
                            or (j > 0 and dist[j - 1, i] > 0.0) or (j < H - 1 and dist[j + 1, i] > 0.0))
                if not boundary:
                    continue
            x0 = ox + i * res
            y0 = oy + j * res
            qx = min(max(x, x0), x0 + res)
            qy = min(max(y, y0), y0 + res)
            nx = qx - x
            ny = qy - y
            d = math.sqrt(nx * nx + ny * ny)
            if d > reach:
                continue
            if d < _EPS:  # centre inside the cell: away from its centre
                nx = x0 + 0.5 * res - x
                ny = y0 + 0.5 * res - y
                nn = math.sqrt(nx * nx + ny * ny)
                if nn < _EPS:
                    continue
                nx /= nn
                ny /= nn
            else:
                nx /= d
                ny /= d
            if cnt < cap:
                wd[cnt, 0], wd[cnt, 1], wd[cnt, 2] = d, nx, ny
                cnt += 1
            else:  # full: replace the farthest kept cell if this one is nearer
                far = 0
                for q in range(1, cap):
                    if wd[q, 0] > wd[far, 0]:
                        far = q
                if d < wd[far, 0]:
                    wd[far, 0], wd[far, 1], wd[far, 2] = d, nx, ny
    k = k0
    for q in range(cnt):
        D = wd[q, 0] - r - gap
        _halfplane(L, k, wd[q, 1], wd[q, 2], _wall_b(D, amax, dt, hold))
        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _solve(pos, vel, u, rad, vmax, diff, yaw, active, start, jj, opos, ovel, orad, resp, tau, gap_r, m,
           dist, ox, oy, res, has_field, gap_w, amax, dt, age, nmax, out, cap, changed,
           lead):  # pragma: no cover - compiled
    n = pos.shape[0]
    size = _ACCEL_SIDES + _MAX_WALLS + 2 * nmax + 1
    L = np.empty((size, 4))
    scratch = np.empty((size, 4))
    wd = np.empty((_MAX_WALLS, 3))
    r2 = np.empty(2)
    lim = amax * dt
    inner = lim * math.cos(math.pi / _ACCEL_SIDES)
    abrake = max(amax * WALL_BRAKE, 1e-9)
    for i in range(n):
        if not active[i]:
            continue
        x, y = pos[i, 0], pos[i, 1]
        vx, vy = vel[i, 0], vel[i, 1]
        holo = not diff[i]
        # hard: the polygon inscribed in the acceleration disc around the current velocity
        nl = 0
        if holo:
            for s in range(_ACCEL_SIDES):
                a = 2.0 * math.pi * s / _ACCEL_SIDES
                nx, ny = math.cos(a), math.sin(a)
                _halfplane(L, nl, nx, ny, vx * nx + vy * ny + inner)
                nl += 1
        n_hard = nl
        if age[i] > 0.0:  # the pose is old: held longer, and braked on (`wall_speed`)
            hold = dt + age[i]
            ab = abrake * dt / hold
        else:
            hold, ab = dt, abrake
        if has_field:
            nl = _walls(L, nl, x, y, rad[i], vmax[i], dist, ox, oy, res, gap_w, ab, dt, hold, wd)
        n_wall = nl
        for q in range(start[i], start[i + 1]):
            if jj[q] >= m:
                nl = _contact_line(L, nl, opos[jj[q], 0] - x, opos[jj[q], 1] - y, vx, vy, ovel[jj[q], 0],
                                   ovel[jj[q], 1], rad[i] + orad[jj[q]] + _CONTACT_SHARE * gap_r, resp[q],
                                   vmax[i], ab, dt, hold, amax, lead)
        n_pair = nl
        # tracks' lines first, then the robots' ORCA lines: a person does not give way, a robot can
        for tr in range(2):
            for q in range(start[i], start[i + 1]):
                j = jj[q]
                if (j < m) != (tr == 0):
                    continue
                # "contact" a fifth of the gap early: relaxed (least-violating) answers eat into the gap
                R0 = rad[i] + orad[j] + _CONTACT_SHARE * gap_r
                rx, ry = opos[j, 0] - x, opos[j, 1] - y
                side = track_side(rx, ry, ovel[j, 0], ovel[j, 1]) if j < m else 0.0  # tracks: own side
                _vo_line(L, nl, rx, ry, vx - ovel[j, 0], vy - ovel[j, 1], R0 + gap_r, R0, tau[q], dt, resp[q],
                         vx, vy, side)
                nl += 1
            if tr == 0:
                n_track = nl
        if nl == n_hard:
            continue
        # the command the step would give without the layer: u, acceleration-limited
        px, py = u[i, 0], u[i, 1]
        if holo:
            ddx, ddy = px - vx, py - vy
            dn = math.sqrt(ddx * ddx + ddy * ddy)
            if dn > lim:
                px = vx + ddx * lim / dn
                py = vy + ddy * lim / dn
        feasible = True
        for k in range(n_hard, nl):
            if _det(L[k, 2], L[k, 3], L[k, 0] - px, L[k, 1] - py) > 1e-9:
                feasible = False
                break
        if not feasible:
            vm = vmax[i]
            got = _lp2(L, nl, vm, u[i, 0], u[i, 1], False, r2)
            if got < nl:
                if got >= n_track:  # the tracks met too: only the robots' ORCA lines give way (people don't)
                    _lp3(L, nl, n_track, got, vm, r2, scratch)
                elif got >= n_pair:  # walls and robot contact stay hard while they can be; the rest relaxed
                    _lp3(L, nl, n_pair, got, vm, r2, scratch)
                elif got >= n_wall:  # robots pressing in: the least-violating velocity for contact alone
                    _lp3(L, n_pair, n_wall, got, vm, r2, scratch)
                else:  # not even the walls can be met: the least-violating velocity for the walls alone
                    _lp3(L, n_wall, n_hard, got, vm, r2, scratch)
            out[i, 0], out[i, 1] = r2[0], r2[1]
            if (r2[0] - px) ** 2 + (r2[1] - py) ** 2 > CHANGED_EPS * CHANGED_EPS:
                changed[i] = True
        if not holo:
            # forward speed s along the heading h: each line reads  s * det(d, h) >= det(d, p)
            hx, hy = math.cos(yaw[i]), math.sin(yaw[i])
            best = math.inf
            for k in range(n_hard, nl):
                B = _det(L[k, 2], L[k, 3], hx, hy)
                if B < -_EPS:
                    best = min(best, _det(L[k, 2], L[k, 3], L[k, 0], L[k, 1]) / B)
            cap[i] = best
