"""The one control law: `step`, a pure function run as a pipeline of named stages over a `Tick`.

Each stage reads what earlier stages put on the tick and adds its own; the order is `STAGES`:

==============  ==========================================================================================
``anchors``     advance each robot's anchor along its path, goal reached, attraction (eq. 1-2)
``sightline``   an anchor hidden behind a wall: aim at the first point in sight back along the path
                (`planning.control.sightline`)
``obstacles``   tracks plus the other robots as obstacles, and the pairs in range (`planning.control.
                spatial_hash`)
``forces``      repulsion and escape of the pairs (eq. 3-7, section 5.4) and the static map's repulsion
``arrival``     a robot held just off its goal by a moving obstacle's repulsion has arrived
                (`planning.control.arrival`)
``command``     force -> velocity (saturation, braking), the escape kept off walls, keep-right
                (`planning.evasion`)
``evasion``     predictive mode: time-to-collision evasion with a committed side (`planning.evasion`)
``give_way``    a robot pushing another backwards turns its command's part towards it to its right
                (`planning.control.giveway`)
``safety``      the safety layer: the closest safe velocity (`planning.safety`), against the tracks and
                their returns from a wall ahead (`planning.track_turns`)
``actuation``   acceleration limit and differential-drive heading control (`planning.kinematics`)
``progress``    the progress checker, parked-robot deadlocks (`planning.parked`) and the state codes
==============  ==========================================================================================

Obstacle-only rows (`RobotBatch.obstacle_only`: other workers' robots, a worker's resting ones) are obstacles
and nothing else: their position, velocity and radius enter the obstacles (and the safety layer's neighbours,
reciprocally as a robot's), but only the served rows look for pairs and get a safety program, and from
`OWN_ROWS_MIN` such rows on the stages compute anchors, the static field, the command, actuation and progress
for the served rows alone (`served_rows`, `own`, `every`): an obstacle-only row then gets a zero command,
"idle", and its state passes through. Every served row's values are bit for bit those of the same rows
stepped as full robots without a path (docs/sharding.md "Obstacle-only rows").

The same law runs in the simulator (sim time) and the Zenoh node (real time) through
`planning.control.controller.Controller`. World frame; metres, m/s, radians, seconds; forces in
attraction units (`planning.apf`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning import apf, safety
from planning.control.arrival import arrival
from planning.control.batch import RobotBatch, StepResult, Tracks
from planning.control.field import StaticField
from planning.control.forces import pair_forces
from planning.control.fused import (
    actuation_kernel,
    anchors_kernel,
    command_kernel,
    obstacles_kernel,
    parked_kernel,
    progress_kernel,
    reference_kernel,
    within_kernel,
)
from planning.control.giveway import give_way
from planning.control.modes import mode_code, mode_flags
from planning.control.params import ControllerParams
from planning.control.sightline import sightline
from planning.control.spatial_hash import pairs
from planning.control.state import IDLE, ControllerState
from planning.control.vectors import EPS, norm
from planning.evasion import evade, horizons, keep_right, limit_escape
from planning.kinematics import heading_command
from planning.track_turns import turn_images

__all__ = ["CMD_FRESH_TICKS", "CMD_LAG_TICKS", "STAGES", "Tick", "every", "own", "served_rows", "step",
           "velocity_reference"]

#: With the safety layer on, the predictive evasion scores candidates against tracks only: the layer
#: takes robot pairs reciprocally. Scoring robots too, the intersection's mean time to goal rose from
#: 17.8 s to 19.4 s and random tasks' from 23.3 s to 24.7 s (docs/crowd-behaviour.md).
EVADE_TRACKS_ONLY = True
#: The acceleration limit and the safety layer start from the robot's last command instead of its measured
#: velocity while the two differ by at most this many ticks of acceleration (`velocity_reference`).
CMD_LAG_TICKS = 3.0
#: ... and while that command is at most this many ticks old.
CMD_FRESH_TICKS = 4.0
#: From this many obstacle-only rows on (`RobotBatch.obstacle_only`) the per-row stages compute the served
#: rows alone (`served_rows`); below it every row, with the same results for the served rows: a numpy call on
#: a few dozen rows costs what it costs on a few, so taking the served rows out and back (`own`, `every`:
#: ~60 us a step) cost more than it saved (12 served + 31 obstacle-only rows: step 0.74 -> 0.82 ms; at
#: 125 + 330 it saves, docs/sharding.md "Obstacle-only rows"). The pair searches and the safety program skip
#: them always.
OWN_ROWS_MIN = 128


@dataclass(eq=False)
class Tick:
    """The working set of one `step`: its inputs, then what each stage adds (N robots, O = M + N obstacles).

    Inputs: ``p`` (params), ``robots``, ``state``, ``tracks``, ``t``, ``dt`` [s], ``field``, ``cull``;
    ``vel`` (measured) and ``v_ref`` (`velocity_reference`: what the robot drives now).
    The stages add, in order: anchors (``anchor_idx``, ``anchor``, ``reached``, ``active``, ``f_att``, ...),
    sightline (``aim``, ``out_of_sight``; it may re-aim ``f_att`` and ``dist_to_go``),
    obstacles (``opos``, ``ovel``, ``orad``, ``owner``, ``okey``, pairs ``ii``, ``jj``), forces
    (``f_rep``, ``f_esc``, ``f_static``), arrival (it may set ``reached`` and clear ``active``), the
    command ``u`` [m/s], evasion (``threat``, ``evade_key``, ``evade_side``), give_way (``giving_way``),
    safety (``safety_changed``, ``v_cap``), actuation (``cmd_xy``, ``cmd_vw``) and progress
    (``code``, ``new_state``, ``want_replan``). A tick lives for one step only: `step` stays pure.
    """

    p: ControllerParams
    robots: RobotBatch
    state: ControllerState
    tracks: Tracks
    t: float
    dt: float
    field: StaticField | None
    cull: bool | None
    n: int = 0
    #: the rows the per-row stages compute (`served_rows`): None (every row), a slice (a prefix) or indices;
    #: the others are obstacle-only (`RobotBatch.obstacle_only`): obstacles to the served rows, nothing else
    rows: Any = None
    #: when any row is obstacle-only, the served rows (they alone look for pairs): their count when they come
    #: first (the node's order), else their indices; None when every row is served
    sv: Any = None
    pos: Any = None
    vel: Any = None
    v_ref: Any = None
    rad: Any = None
    vmax: Any = None
    zeros2: Any = None
    # mode switches per robot
    goal_only: Any = None
    ell_r: Any = None
    pred_r: Any = None
    any_ell: bool = False
    any_pred: bool = False
    # anchors
    has_path: Any = None
    anchor_idx: Any = None
    anchor: Any = None
    reached: Any = None
    to_goal: Any = None
    active: Any = None
    f_att: Any = None
    dist_to_go: Any = None
    # sightline
    aim: Any = None
    out_of_sight: Any = None
    # obstacles
    m: int = 0
    opos: Any = None
    ovel: Any = None
    orad: Any = None
    owner: Any = None
    okey: Any = None
    ii: Any = None
    jj: Any = None
    crowd: bool = False
    # forces
    f_rep: Any = None
    f_esc: Any = None
    f_static: Any = None
    rel: Any = None
    # command and what follows
    u: Any = None
    threat: Any = None
    evade_key: Any = None
    evade_side: Any = None
    giving_way: Any = None
    safety_changed: Any = None
    v_cap: Any = None
    cmd_xy: Any = None
    cmd_vw: Any = None
    code: Any = None
    new_state: ControllerState | None = None
    want_replan: Any = None


def served_rows(robots: RobotBatch) -> slice | np.ndarray | None:
    """The rows of ``robots`` the per-row stages compute: None for every row (no obstacle-only row, or fewer
    than `OWN_ROWS_MIN`), else the rows that are not `RobotBatch.obstacle_only`, as a slice when they come
    first (the node's order: its own robots, then the other workers' and the resting ones) or as indices."""
    obs = robots.obstacle_only
    if obs is None or len(obs) < OWN_ROWS_MIN:
        return None
    sv = np.flatnonzero(~obs)
    if len(obs) - len(sv) < OWN_ROWS_MIN:
        return None
    return slice(0, len(sv)) if not len(sv) or sv[-1] == len(sv) - 1 else sv


# the kernels' arguments as C arrays of one dtype each (one compiled signature); ~73 a step, so the names are
# bound once (0.22 -> 0.09 us a call on small arrays, docs/sharding.md "floor")
_asc, _F64, _I64, _BOOL = np.ascontiguousarray, np.float64, np.int64, np.bool_
#: ``blocked`` when the parked test is off (the progress kernel reads it only when on)
_NO_ROWS = np.zeros(0, np.bool_)


def _f64(a: np.ndarray) -> np.ndarray:
    return _asc(a, _F64)


def _i64(a: np.ndarray) -> np.ndarray:
    return _asc(a, _I64)


def _b(a: np.ndarray) -> np.ndarray:
    return _asc(a, _BOOL)


def own(c: Tick, a: np.ndarray) -> np.ndarray:
    """The served rows of a per-row array (``a`` itself when every row is served; a view of a prefix)."""
    return a if c.rows is None else a[c.rows]


def every(c: Tick, a: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """The served rows' values ``a`` as a per-row array of every row: ``base``'s value (a copy) or zero in the
    obstacle-only rows, which no stage reads for a served robot (their state passes through unchanged)."""
    if c.rows is None:
        return a
    out = np.zeros((c.n, *a.shape[1:]), a.dtype) if base is None else base.copy()
    out[c.rows] = a
    return out


def modes(c: Tick) -> np.ndarray:
    """The mode switches of every row (``c.goal_only``, ``ell_r``, ``pred_r``, ``any_ell``, ``any_pred``; an
    obstacle-only row's mode widens the obstacles' reach as before); returns ``c.goal_only``."""
    p, robots = c.p, c.robots
    mcode = robots.mode if robots.mode is not None else np.full(c.n, mode_code(p.mode), np.int64)
    f_anchors, f_elliptic, f_predictive = mode_flags()
    c.goal_only = goal_only = ~f_anchors[mcode]
    c.ell_r = f_elliptic[mcode]
    c.pred_r = f_predictive[mcode]
    c.any_ell, c.any_pred = bool(np.count_nonzero(c.ell_r)), bool(np.count_nonzero(c.pred_r))
    return goal_only


def anchors(c: Tick) -> None:
    """Anchors and goals: advance along the path within ``switch_radius``; reached; attraction (eq. 1-2)."""
    p, robots, st = c.p, c.robots, c.state
    goal_only = modes(c)
    # the rest for the served rows only (`own`; obstacle-only rows: no path, inactive, state unchanged): one
    # compiled loop, the anchor rule (`planning.anchors.anchor_after`) and the arithmetic of `apf.attraction`
    has_path, anchor_idx, anchor, reached, to_goal, active, f_att, dist_to_go = anchors_kernel(
        _f64(own(c, robots.waypoints)), _i64(own(c, robots.n_waypoints)), _f64(own(c, c.pos)),
        _i64(own(c, st.anchor_index)), _b(own(c, st.reached)), _f64(own(c, robots.remaining)),
        _b(own(c, robots.failed)), _b(~own(c, goal_only)), float(p.switch_radius), float(p.goal_tolerance),
        float(p.xi), float(p.d_star))
    c.has_path, c.active = every(c, has_path), every(c, active)
    c.anchor_idx, c.reached = every(c, anchor_idx, st.anchor_index), every(c, reached, st.reached)
    c.anchor, c.to_goal, c.f_att, c.dist_to_go = every(c, anchor), every(c, to_goal), every(c, f_att), \
        every(c, dist_to_go)


def obstacles(c: Tick) -> None:
    """Dynamic obstacles (tracks plus the other robots) and the robot-obstacle pairs within reach."""
    p, tracks, n, pos, vel, rad = c.p, c.tracks, c.n, c.pos, c.vel, c.rad
    c.m = len(tracks)
    # with the safety layer on it takes robot pairs reciprocally (ORCA); the mode command keeps right
    c.crowd = crowd = p.safety
    if not c.any_pred:  # one compiled call: the arithmetic below (`planning.control.fused.obstacles_kernel`)
        c.opos, c.ovel, c.orad, c.owner, centre, reach = obstacles_kernel(
            _f64(tracks.pos), _f64(tracks.vel), _f64(tracks.radius), _f64(pos), _f64(vel), _f64(rad),
            c.any_ell, float(p.k1), float(p.b), bool(crowd and p.keep_right > 0 and n),
            float(p.keep_right_distance), float(p.keep_right_gap))
        _pairs_of(c, centre, reach)
    else:
        _obstacles_numpy(c)


def _obstacles_numpy(c: Tick) -> None:
    """`obstacles` in numpy, every mode: the predictive mode's path, and `obstacles_kernel`'s reference
    (tests/planning/test_fused_stages.py)."""
    p, robots, tracks, n, pos, vel, rad, vmax = c.p, c.robots, c.tracks, c.n, c.pos, c.vel, c.rad, c.vmax
    c.m = m = len(tracks)
    c.crowd = crowd = p.safety
    c.opos = opos = np.concatenate([tracks.pos, pos]) if n else tracks.pos
    c.ovel = ovel = np.concatenate([tracks.vel, vel]) if n else tracks.vel
    c.orad = orad = np.concatenate([tracks.radius, rad]) if n else tracks.radius
    c.owner = np.concatenate([np.full(m, -1, np.int64), np.arange(n, dtype=np.int64)])
    if c.any_pred:  # side commitments are per obstacle identity; other modes need no keys
        c.okey = np.concatenate([np.asarray([hash(s) for s in tracks.ids], np.int64).reshape(m), robots.key])
    b = p.b
    ospeed = norm(ovel) if len(ovel) else np.zeros(0)
    rmax = float(rad.max()) if n else 0.0
    if c.any_ell:
        # The range of eq. 7 is an ellipse with the obstacle at a focus: semi-major a, centre c
        # ahead along v. Its circumscribed circle culls 3-7x more pairs than a circle of a(1+e).
        cc = p.k1 * ospeed
        reach = np.sqrt(b * b + cc * cc) + orad + rmax
        centre = opos + ovel * (p.k1 * (ospeed > 0))[:, None]
    else:
        reach = np.full(len(opos), b) + orad + rmax
        centre = opos
    if c.any_pred:
        # Each robot looks ahead for its own horizon H_i (`horizons`). Anything that can close the
        # gap within it lies within H_i * vmax_i of the obstacle's swept segment [q, q + v H_i]:
        # a circle around the midpoint of [q, q + v max(H)] encloses them all.
        hor = horizons(p, rad, vmax)
        hmax = float(hor.max()) if n else 0.0
        reach_r = float((hor * vmax).max()) if n else 0.0
        mid = opos + ovel * (0.5 * hmax)
        sweep = np.minimum(0.5 * hmax * ospeed + reach_r, 30.0) + orad + rmax
        reach = np.maximum(reach, norm(mid - centre) + sweep)
    if crowd and p.keep_right > 0 and n:
        # keep_right: a moving robot j is oncoming for robots up to keep_right_distance D ahead of it,
        # within ~45 degrees of its velocity and r_i + r_j + gap of its line: all within 0.74 D + that
        # of the point D / 2 ahead of it (parked robots are never oncoming).
        D = p.keep_right_distance
        mv = np.flatnonzero(ospeed[m:] > 0.05) + m
        if len(mv):
            c_kr = opos[mv] + ovel[mv] * (0.5 * D / ospeed[mv])[:, None]
            r_kr = 0.74 * D + orad[mv] + rmax + p.keep_right_gap
            reach = reach.copy()
            reach[mv] = np.maximum(reach[mv], norm(c_kr - centre[mv]) + r_kr)
    _pairs_of(c, centre, reach)


def _pairs_of(c: Tick, centre: np.ndarray, reach: np.ndarray) -> None:
    """The robot-obstacle pairs ``c.ii``, ``c.jj`` within ``reach`` (O,) [m] of the obstacles' ``centre``
    (O, 2), looked for by the served rows only, of the same group."""
    robots, tracks, n, m, pos, owner = c.robots, c.tracks, c.n, c.m, c.pos, c.owner
    sv = c.sv
    if sv is None:
        ii, jj = pairs(pos, centre, reach, owner, c.cull)
    elif isinstance(sv, int):  # the served rows first: only they look, with their own indices
        ii, jj = pairs(pos[:sv], centre, reach, owner, c.cull)
    else:  # only the served rows look for their obstacles: per row the same pairs, in the same order (by j)
        local = np.full(len(owner), -1, np.int64)
        local[m + sv] = np.arange(len(sv))
        ii, jj = pairs(pos[sv], centre, reach, local, c.cull)
        ii = sv[ii]
    if robots.group is not None or tracks.group is not None:
        rgroup = robots.group if robots.group is not None else np.zeros(n, np.int64)
        tgroup = tracks.group if tracks.group is not None else np.zeros(m, np.int64)
        same = rgroup[ii] == np.concatenate([tgroup, rgroup])[jj]
        ii, jj = ii[same], jj[same]
    c.ii, c.jj = ii, jj


def forces(c: Tick) -> None:
    """Repulsion and escape of the pairs (eq. 3-7, section 5.4) and the static map's repulsion (eq. 3-4)."""
    p, n, pos, rad = c.p, c.n, c.pos, c.rad
    f_rep = np.zeros((n, 2))
    f_esc = np.zeros((n, 2))
    ogain = np.ones(len(c.opos))
    if c.crowd:  # robot pairs' APF terms get robot_repulsion
        ogain[c.m:] = p.robot_repulsion
    # with the layer on, a robot beside a track's lane yields instead of racing it (`planning.control.forces`)
    pair_forces(pos, rad, c.opos, c.ovel, c.orad, c.ii, c.jj, c.ell_r, p.b, p.k1, p.eta, p.rho_min,
                p.escape_gain if c.any_ell else 0.0, ogain, f_rep, f_esc,
                p.safety_margin if c.crowd else -1.0, c.m)
    c.rel = pos[c.ii] - c.opos[c.jj] if c.any_pred else None

    f_static = c.zeros2.copy()
    field = c.field
    if field is not None and n:
        dd, gg = field.sample(own(c, pos))
        rho_s = dd - 0.5 * field.resolution - own(c, rad)
        gn = norm(gg)
        ms = apf.repulsion_magnitude(rho_s, p.rho0_static, eta=p.eta_static, rho_min=p.rho_min)
        # fades to 0 within rho0_static of the goal (the goal-distance factor of Ge and Cui, "New
        # potential functions for mobile robot path planning", IEEE T-RA 2000, against goals not reachable
        # with obstacles nearby): the goal is a free point, but between two rack ends the walls' pushes
        # balanced the attraction 0.12 m short of it, outside ``goal_tolerance``, so the robot never
        # arrived (measured: narrow-aisle map, goal (24.45, 18.15) 0.07 m from an aisle's mouth)
        # (no fade without a static range: ms is 0 there, and 0 / 0 at the goal would be NaN)
        fade = np.minimum(own(c, c.to_goal) / p.rho0_static, 1.0) if p.rho0_static > 0 else 1.0
        f_static = every(c, gg / np.maximum(gn, EPS)[:, None] * (ms * fade * (gn > 1e-6))[:, None])

    active = c.active
    if np.count_nonzero(active) < n:  # the common tick: every robot navigating, nothing to clear
        idle = ~active
        f_rep[idle] = 0.0
        f_esc[idle] = 0.0
        f_static[idle] = 0.0
    c.f_rep, c.f_esc, c.f_static = f_rep, f_esc, f_static


def command(c: Tick) -> None:
    """The APF command: ``max_speed * F / max(|F|, xi * min(d_star, L))``, braking, escape off walls,
    keep-right (with the safety layer on)."""
    p, vmax, active, f_att = c.p, c.vmax, c.active, c.f_att
    # served rows only, one compiled loop (`planning.control.fused.command_kernel`)
    u = every(c, command_kernel(_f64(own(c, f_att)), _f64(own(c, c.f_rep)), _f64(own(c, c.f_esc)),
                                _f64(own(c, c.f_static)), _f64(own(c, vmax)), _f64(own(c, c.to_goal)),
                                _f64(own(c, c.dist_to_go)), _b(own(c, active)), float(p.xi), float(p.d_star),
                                float(p.max_accel), float(p.goal_tolerance), float(c.dt)))
    c.u = steer(c, u)


def steer(c: Tick, u: np.ndarray) -> np.ndarray:
    """The mode command ``u`` (N, 2) [m/s] with the escape kept off walls (elliptic modes) and keep-right
    (the safety layer on): the command stage's end."""
    p, pos, rad, vmax, active, f_att = c.p, c.pos, c.rad, c.vmax, c.active, c.f_att
    if c.any_ell:
        avoiding = active & c.ell_r & ((norm(c.f_rep) > 0) | (norm(c.f_esc) > 0))
        u = limit_escape(p, c.field, pos, rad, vmax, u, f_att, avoiding)  # the escape respects walls
    if c.crowd:
        u = keep_right(p, c.field, pos, rad, vmax, u, f_att, active, c.ii, c.jj, c.opos, c.ovel, c.orad,
                       c.owner >= 0)
    return u


def evasion(c: Tick) -> None:
    """Predictive mode: time-to-collision evasion with a committed passing side (`planning.evasion.evade`)."""
    c.threat = np.zeros(c.n, bool)
    c.evade_key = c.state.evade_key.copy()
    c.evade_side = c.state.evade_side.copy()
    if c.any_pred and len(c.ii):
        ei, ej, erel = c.ii, c.jj, c.rel
        if c.crowd and EVADE_TRACKS_ONLY:  # robot pairs are the safety layer's (reciprocal)
            tk = c.owner[c.jj] < 0
            ei, ej, erel = c.ii[tk], c.jj[tk], c.rel[tk]
        c.u, c.threat, c.evade_key, c.evade_side = evade(
            c.p, c.robots, c.u, c.f_att, c.active & c.pred_r, ei, ej, erel, c.opos, c.ovel, c.orad, c.okey,
            c.field, c.evade_key, c.evade_side, is_track=c.owner < 0)


def safety_layer(c: Tick) -> None:
    """The safety layer: the closest velocity that stays safe (`planning.safety.safe_commands`)."""
    c.safety_changed, c.v_cap = np.zeros(c.n, bool), None
    if c.p.safety and c.n:
        # every robot is served: a parked or idle one (command 0) steps aside from what would hit it; an
        # obstacle-only row is not (its command is dropped), its neighbours still take it reciprocally
        served = np.ones(c.n, bool) if c.sv is None else ~c.robots.obstacle_only
        # a track heading at a wall is also guarded against its return after turning round (the layer only)
        tracks, turn_src = c.tracks, None
        if c.p.safety_track_turns:
            tracks, turn_src = turn_images(tracks, c.field, c.p.safety_tau_obstacles)
        c.u, c.v_cap, c.safety_changed = safety.safe_commands(c.p, c.robots, c.v_ref, c.u, served, tracks,
                                                              c.field, c.dt, c.cull, turn_src)


def actuation(c: Tick) -> None:
    """Acceleration limit (``max_accel``) and, for differential-drive robots, the heading command."""
    p = c.p
    # served rows only: an obstacle-only row's command is dropped (zero), it was not served by the layer
    vel, vmax, u, active = own(c, c.v_ref), own(c, c.vmax), own(c, c.u), own(c, c.active)
    safety_changed, v_cap = own(c, c.safety_changed), c.v_cap
    lim = p.max_accel * c.dt
    # the limited command within max_speed, one compiled loop (`planning.control.fused.actuation_kernel`)
    cmd_xy = actuation_kernel(_f64(vel), _f64(u), _f64(vmax), _b(active), _b(safety_changed), float(lim))
    cmd_vw, safety_changed = heading(c, vel, vmax, u, active, safety_changed, v_cap, lim)
    c.cmd_xy = every(c, cmd_xy)
    c.cmd_vw = every(c, cmd_vw)
    c.safety_changed = every(c, safety_changed)


def heading(c: Tick, vel: np.ndarray, vmax: np.ndarray, u: np.ndarray, active: np.ndarray,
            safety_changed: np.ndarray, v_cap: np.ndarray | None,
            lim: float) -> tuple[np.ndarray, np.ndarray]:
    """The served rows' differential-drive commands (N, 2) ``[v, w]`` [m/s, rad/s] (zero for holonomic
    robots) for their commands ``u``, within ``lim`` [m/s] of their forward speed now, capped by the layer's
    safe speed ``v_cap`` (all rows, or None); returns them and ``safety_changed`` with the cap's changes."""
    p, robots = c.p, c.robots
    cmd_vw = np.zeros((len(u), 2))
    dd = own(c, robots.diff_drive)
    if np.count_nonzero(dd):
        yaw = own(c, robots.yaw)
        cmd_vw = heading_command(u, yaw, k_heading=p.k_heading, max_yaw_rate=p.max_yaw_rate)
        v_now = vel[:, 0] * np.cos(yaw) + vel[:, 1] * np.sin(yaw)
        cmd_vw[:, 0] = np.clip(cmd_vw[:, 0], v_now - lim, v_now + lim)
        if v_cap is not None:  # the safe forward speed along the heading; brake at most max_accel
            capped = np.maximum(np.minimum(cmd_vw[:, 0], own(c, v_cap)), v_now - lim)
            safety_changed = safety_changed | (dd & (cmd_vw[:, 0] - capped > safety.CHANGED_EPS))
            cmd_vw[:, 0] = capped
        cmd_vw[~active & ~safety_changed] = 0.0
        cmd_vw[:, 0] = np.clip(cmd_vw[:, 0], -vmax, vmax)
    return cmd_vw, safety_changed


def progress(c: Tick) -> None:
    """Progress checker (``stuck_distance`` within ``stuck_time``), parked-robot deadlocks, state codes."""
    p, st, t, robots = c.p, c.state, c.t, c.robots
    # served rows only; an obstacle-only row's state passes through unchanged (`every`'s base)
    pos = own(c, c.pos)
    # with the layer on, every mode with anchors replans when stuck (the kernel's ``replans``: predictive, or
    # crowd and not goal-only, and ``p.replan``), and sooner beside a parked robot
    parked = bool(c.crowd and p.parked_time < p.stuck_time)
    # `planning.parked.blocked_by_parked`'s compiled loop, called directly (`fused.parked_kernel`)
    blocked = own(c, parked_kernel(_f64(c.pos), _f64(c.rad), _b(c.active), _i64(c.ii), _i64(c.jj),
                                   _i64(c.owner), float(p.parked_gap))) if parked else _NO_ROWS
    # one compiled loop (`planning.control.fused.progress_kernel`)
    ref_pos, ref_t, stuck, want, code = progress_kernel(
        _f64(pos), _b(own(c, c.active)), _f64(own(c, st.ref_pos)), _f64(own(c, st.ref_t)),
        _b(own(c, st.stuck)), _b(own(c, c.pred_r)), _b(own(c, c.goal_only)), bool(c.crowd), bool(p.replan),
        _b(blocked), _b(own(c, c.has_path)), _b(own(c, c.reached)), _b(own(c, robots.failed)),
        float(t), float(p.stuck_distance), float(p.stuck_time), float(p.parked_time), parked)
    c.want_replan = every(c, want)
    new_state(c, code, ref_pos, ref_t, stuck)


def new_state(c: Tick, code: np.ndarray, ref_pos: np.ndarray, ref_t: np.ndarray, stuck: np.ndarray) -> None:
    """The progress stage's end: the state codes (N,) ``c.code`` and the carried state ``c.new_state`` from
    the served rows' codes, reference poses [m] and times [s] and stuck flags (an obstacle-only row: idle,
    its state passed through), with the command each robot is told to drive."""
    st, robots, t = c.state, c.robots, c.t
    c.code = code if c.rows is None else every(c, code, np.full(c.n, IDLE, np.int64))  # theirs: idle
    # what the robot is told to drive: the world velocity (diff-drive: v along the current heading)
    sent = own(c, c.cmd_xy).copy()
    dd = own(c, robots.diff_drive)
    if np.count_nonzero(dd):
        yaw = own(c, robots.yaw)[dd]
        sent[dd] = own(c, c.cmd_vw)[dd, 0:1] * np.column_stack([np.cos(yaw), np.sin(yaw)])
    cmd_t = np.full(len(code), float(t))
    c.new_state = ControllerState(c.anchor_idx, c.reached, every(c, ref_pos, st.ref_pos),
                                  every(c, ref_t, st.ref_t), every(c, stuck, st.stuck), c.evade_key,
                                  c.evade_side, every(c, sent, st.cmd), every(c, cmd_t, st.cmd_t))


def velocity_reference(p: ControllerParams, robots: RobotBatch, state: ControllerState, vel: np.ndarray,
                       t: float, dt: float) -> np.ndarray:
    """The velocity [m/s, world] each robot drives now, from which this tick's command may change by
    ``max_accel * dt`` (the actuation stage) and which the safety layer takes as its current velocity.

    A robot's measured velocity lags what it was told: the pose it reported left before the last command
    (or the last two, when the command of a long tick arrives after the robot's next control cycle)
    reached it. Anchoring the acceleration limit on that lagging measurement repeats the old step instead
    of adding a new one: with two ticks of lag a robot braking for a wall slows at half ``max_accel``
    (the command alternates between two values), below the ``WALL_BRAKE * max_accel`` the wall
    half-planes count on, and a disc reaches the wall (`bench failover --routes cross`, docs/sharding.md).
    So, as the open-loop feedback of ROS 2 Nav2's velocity smoother does, the reference is the robot's
    last command while it is fresh (at most `CMD_FRESH_TICKS` ticks old) and consistent with the
    measurement (within `CMD_LAG_TICKS` ticks of acceleration: the robot follows it, only late); else
    (no command yet, a robot that stopped on its own or was pushed, a robot without a path: another
    worker's robot, whose commands are not ours) the measurement. In the simulator, where a robot drives
    exactly its command, both are the same.
    """
    prev = state.cmd
    if len(prev) == 0:
        return vel
    served = robots.n_waypoints > 0
    if robots.obstacle_only is not None:  # an obstacle-only row: its commands are not this step's
        served &= ~robots.obstacle_only
    # one compiled loop (`planning.control.fused.reference_kernel`)
    fresh_s, lag = CMD_FRESH_TICKS * dt + 1e-9, CMD_LAG_TICKS * p.max_accel * dt + 1e-9
    ref, taken = reference_kernel(_f64(prev), _f64(state.cmd_t), _f64(vel), _f64(robots.max_speed),
                                  _b(served), float(t), fresh_s, lag)
    return ref if taken else vel


#: The stages of `step`, in order (name, function of the `Tick`).
STAGES: tuple[tuple[str, Callable[[Tick], None]], ...] = (
    ("anchors", anchors),
    ("sightline", sightline),
    ("obstacles", obstacles),
    ("forces", forces),
    ("arrival", arrival),
    ("command", command),
    ("evasion", evasion),
    ("give_way", give_way),
    ("safety", safety_layer),
    ("actuation", actuation),
    ("progress", progress),
)


def step(
    params: ControllerParams,
    robots: RobotBatch,
    state: ControllerState,
    tracks: Tracks,
    *,
    t: float,
    dt: float,
    field: StaticField | None = None,
    cull: bool | None = None,
) -> StepResult:
    """One control step for N robots among M tracks: a pure function of its arguments.

    Parameters
    ----------
    params : ControllerParams
        Gains, ranges, limits and the mode.
    robots : RobotBatch
        The robots' measured states and paths (world frame, m, m/s, rad).
    state : ControllerState
        Carried from the previous step (`ControllerState.initial` the first time).
    tracks : Tracks
        Moving obstacles (M). The robots themselves are added as further
        obstacles to each other, with their measured velocities.
    t : float
        Time of this step [s] (any clock, monotonic).
    dt : float
        Time until the next step [s]; scales the acceleration limit.
    field : StaticField, optional
        The static map's distance field (`static_field`); None: no walls.
    cull : bool, optional
        Find robot-obstacle pairs in range with a uniform-grid spatial hash (True) or test all
        N x (M + N) pairs densely (False, the benchmark's peer). Default: dense
        up to 4096 pairs, culled above. The result is the same either way.

    Returns
    -------
    StepResult
        Commands, states, anchors, the next state and the force terms.

    Notes
    -----
    Runs `STAGES` in order on one `Tick`. Per robot at q with anchor q_a (the goal in ``apf`` mode):
    F = F_att (eq. 1-2, capped) + sum of F_rep over obstacles in range
    (eq. 3-4, rho = centre distance minus both radii; rho0 = b, or the elliptic
    range of eq. 5-7) + perpendicular escape (section 5.4, elliptic and
    predictive) + the static map's repulsion (eq. 3-4 on the distance field,
    normal = its gradient). The command is
    ``max_speed * F / max(|F|, xi * min(d_star, L))`` (L the distance to go),
    capped by the braking speed sqrt(2 * max_accel * L) and L / dt, then
    acceleration-limited. Far robot-obstacle pairs are culled with a uniform-grid
    spatial hash (compiled with numba), so the cost grows with the pairs in
    range, not N * M.

    The predictive mode then checks each pair's closest approach under the
    command (time-to-collision). A robot with a threat within ``horizon``
    scores candidate velocities (``n_directions`` headings at full and half
    speed, and standing still) against every obstacle in range and the static
    map, commits to a passing side for its most urgent threat (the side it is
    already on; the right when exactly head-on) and keeps it. If no candidate
    escapes, the least bad one wins, which slows it down or backs it off
    (yielding).
    """
    n = len(robots.pos)
    vmax = robots.max_speed
    vel = within_kernel(_f64(robots.vel), _f64(vmax))  # a reported speed beyond the limit is not trusted
    obs = robots.obstacle_only
    sv = np.flatnonzero(~obs) if obs is not None and np.count_nonzero(obs) else None
    if sv is not None and (not len(sv) or sv[-1] == len(sv) - 1):
        sv = len(sv)
    c = Tick(params, robots, state, tracks, t, dt, field, cull, n=n, rows=served_rows(robots), sv=sv,
             pos=robots.pos, vel=vel,
             v_ref=velocity_reference(params, robots, state, vel, t, dt),
             rad=robots.radius, vmax=vmax, zeros2=np.zeros((n, 2)))
    for _name, stage in STAGES:
        stage(c)
    return StepResult(c.cmd_xy, c.cmd_vw, c.code, c.anchor, c.new_state, c.f_att, c.f_rep, c.f_esc,
                      c.f_static, c.threat, c.want_replan, c.safety_changed)
