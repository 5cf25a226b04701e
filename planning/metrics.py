"""Scenario metrics (docs/architecture.md section 7): the simulation log and what is measured on it.

`SimLog` holds what a run recorded (robot and obstacle positions, velocities, commands, states, the
attraction direction), in the world frame [m, m/s] at every control step; `compute_metrics` is a pure
function of a scenario and a log, so the simulator (`planning.simulate`) and a live run over Zenoh
(`clients.live`) that record the same arrays get the same metrics. `max_miss_distance` is the evasion
bound that tells a row no controller can clear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from planning.control.state import REACHED
from planning.scenario import Scenario

__all__ = ["RESPONSE_DEG", "RobotMetrics", "SimLog", "compute_metrics", "max_miss_distance",
           "obstacle_contacts", "polyline_length"]

#: Response: the command turns more than this away from the attraction alone [deg]
#: (docs/architecture.md section 7).
RESPONSE_DEG = 5.0


@dataclass
class SimLog:
    """What a run must record for `compute_metrics` (T samples, N robots, M obstacles).

    Attributes
    ----------
    t : ndarray (T,)                 sample times [s], increasing
    robot_ids : list of str          N robots, in the scenario's order
    robot_radius : ndarray (N,)      [m]
    goal : ndarray (N, 2)            goals [m]
    pos : ndarray (T, N, 2)          robot positions [m] at each sample
    cmd : ndarray (T, N, 2)          world velocity command [m/s] computed at the sample (NaN where no
                                     control step ran at that sample)
    att : ndarray (T, N, 2)          the attraction alone at that control step (any positive scale:
                                     only its direction is used; ``StepOutput.f_att``); NaN like ``cmd``
    track_ids : list of str          M scripted obstacles
    track_radius : ndarray (M,)      [m]
    track_pos : ndarray (T, M, 2)    obstacle positions [m]; NaN while absent
    track_start : ndarray (M,)       time [s] each obstacle started moving (its trigger); NaN if never
    state : ndarray (T, N) int       controller state codes (index into `SIM_STATES`, which starts with
                                     `planning.controller.STATES`)
    paths : list of ndarray (K, 2)   each robot's last waypoint path [m] (for drawing)
    safety_changed : ndarray (T, N) bool or None
                                     the safety layer changed the command at that control step
                                     (``StepOutput.safety_changed``); None: not recorded (counts 0)
    planned_length : ndarray (N,) or None
                                     length [m] of each robot's first planned waypoint path (the path
                                     ratio's denominator); None: taken from ``paths``
    """

    t: np.ndarray
    robot_ids: list[str]
    robot_radius: np.ndarray
    goal: np.ndarray
    pos: np.ndarray
    cmd: np.ndarray
    att: np.ndarray
    track_ids: list[str]
    track_radius: np.ndarray
    track_pos: np.ndarray
    track_start: np.ndarray
    state: np.ndarray
    paths: list[np.ndarray] = field(default_factory=list)
    safety_changed: np.ndarray | None = None
    planned_length: np.ndarray | None = None


@dataclass(frozen=True)
class RobotMetrics:
    """docs/architecture.md section 7's per-robot metrics (distances [m], times [s]; None when not defined).

    Besides section 7's keys (``id`` .. ``avoidance_distance``):

    Attributes
    ----------
    wall_collisions, robot_collisions, obstacle_collisions : int
        Contacts by kind: each time the robot's disc starts to overlap a blocked
        cell or the map's outside (wall), another robot's disc (robot) or a
        scripted obstacle's disc (obstacle). A contact that lasts several
        samples counts once; touching two robots counts two.
    left_map : bool
        The robot's disc reached beyond the map's edge (counted as a wall contact).
    planned_length : float or None
        Length [m] of the robot's first planned waypoint path (None: no path).
    path_ratio : float or None
        Driven length to the goal over ``planned_length`` (None unless reached).
    safety_steps : int
        Control steps in which the safety layer changed the command.
    """

    id: str
    reached: bool
    collided: bool
    time_to_goal: float | None
    path_length: float
    min_separation: float | None
    min_clearance: float | None
    response_time: float | None
    avoidance_distance: float | None
    wall_collisions: int = 0
    robot_collisions: int = 0
    obstacle_collisions: int = 0
    left_map: bool = False
    planned_length: float | None = None
    path_ratio: float | None = None
    safety_steps: int = 0

    def to_json(self) -> dict[str, Any]:
        """Section 7's keys, then ``collisions`` {wall, robot, obstacle}, ``left_map``,
        ``planned_length``, ``path_ratio`` and ``safety_steps``."""
        def r(x: float | None) -> float | None:
            return None if x is None else round(float(x), 4)

        return {"id": self.id, "reached": self.reached, "collided": self.collided,
                "time_to_goal": r(self.time_to_goal), "path_length": r(self.path_length),
                "min_separation": r(self.min_separation), "min_clearance": r(self.min_clearance),
                "response_time": r(self.response_time), "avoidance_distance": r(self.avoidance_distance),
                "collisions": {"wall": self.wall_collisions, "robot": self.robot_collisions,
                               "obstacle": self.obstacle_collisions},
                "left_map": self.left_map, "planned_length": r(self.planned_length),
                "path_ratio": r(self.path_ratio), "safety_steps": self.safety_steps}


def polyline_length(wp: np.ndarray) -> float:
    """Length [m] of a (K, 2) polyline; NaN for an empty one (no path)."""
    if len(wp) == 0:
        return math.nan
    d = np.diff(np.asarray(wp, float), axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum())


# --------------------------------------------------------------------------- metrics


def _segment_min_dist(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Least |d0 + s (d1 - d0)| over s in [0, 1], elementwise over (..., 2); NaN propagates."""
    e = d1 - d0
    ee = np.einsum("...k,...k->...", e, e)
    s = np.clip(-np.einsum("...k,...k->...", d0, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    c = d0 + e * s[..., None]
    return np.hypot(c[..., 0], c[..., 1])


def _clearance(grid, pts: np.ndarray) -> np.ndarray:
    """Distance [m] from world points (P, 2) to the nearest blocked cell (its square); inf if none."""
    blocked = grid.blocked()
    if not blocked.any():
        return np.full(len(pts), np.inf)

    def compute():
        _, idx = ndimage.distance_transform_edt(~blocked, return_indices=True)
        return idx

    idx = grid.cached(("sim-nearest-blocked",), compute)
    cells = grid.world_to_cells(pts)
    H, W = blocked.shape
    best = np.full(len(pts), np.inf)
    half = 0.5 * grid.resolution
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            ii = np.clip(cells[:, 0] + di, 0, W - 1)
            jj = np.clip(cells[:, 1] + dj, 0, H - 1)
            bj, bi = idx[0][jj, ii], idx[1][jj, ii]
            cx = grid.origin[0] + (bi + 0.5) * grid.resolution
            cy = grid.origin[1] + (bj + 0.5) * grid.resolution
            dx = np.maximum(np.abs(pts[:, 0] - cx) - half, 0.0)
            dy = np.maximum(np.abs(pts[:, 1] - cy) - half, 0.0)
            best = np.minimum(best, np.hypot(dx, dy))
    return best


def compute_metrics(scenario: Scenario, log: SimLog, *, goal_tolerance: float,
                    reached_tolerance: float | None = None) -> list[RobotMetrics]:
    """docs/architecture.md section 7's metrics of every robot, from a recorded `SimLog`.

    Parameters
    ----------
    scenario : Scenario
        Gives the map (clearance, collisions with blocked cells).
    log : SimLog
        The recorded run (simulated or live).
    goal_tolerance : float
        Distance [m] to the goal that counts as reached.
    reached_tolerance : float, optional
        A sample at which the controller reported "reached" (``log.state``) within this distance [m] of
        the goal also counts: the arrival beside a walker (`planning.control.arrival`, within
        ``ControllerParams.track_goal_tolerance``). None: ``goal_tolerance`` only.

    Returns
    -------
    list of RobotMetrics
        In the order of ``log.robot_ids``.

    Notes
    -----
    - reached / time_to_goal: the first sample within ``goal_tolerance``;
      path_length sums the displacements up to then (or to the end).
    - min_separation: against every obstacle and every other robot, over the
      straight segment between consecutive samples (so a fast obstacle cannot
      jump through a robot between samples), minus both radii.
    - min_clearance: least distance from the robot's disc to a blocked cell's
      square over the samples; None on a map without blocked cells.
    - collided: min_separation < 0 or min_clearance < 0, or the disc reached
      beyond the map's edge (``left_map``: the outside counts as a wall).
    - wall / robot / obstacle collisions: contact events by kind, each time an
      overlap starts (walls: at the samples; robots and obstacles: over the
      segments, as min_separation); every other robot counts, each one apart.
    - path_ratio: path_length over the first planned path's length, when reached.
    - safety_steps: control steps whose command the safety layer changed.
    - response_time: from the start of the first obstacle to start moving to
      the first control step at or after it (and before the goal) whose
      command turns more than 5 degrees away from the attraction alone;
      avoidance_distance: the centre distance to that obstacle then.
    """
    T, n = log.pos.shape[:2]
    out: list[RobotMetrics] = []
    pos = log.pos
    # moving things each robot can meet: the scripted obstacles and the other robots
    all_pos = np.concatenate([log.track_pos, pos], axis=1) if T else np.zeros((0, 0, 2))
    all_rad = np.concatenate([log.track_radius, log.robot_radius])
    m = len(log.track_ids)
    starts = log.track_start
    first = int(np.nanargmin(starts)) if m and np.isfinite(starts).any() else None
    for q, rid in enumerate(log.robot_ids):
        p = pos[:, q]
        dg = np.hypot(*(p - log.goal[q]).T)
        ok = dg <= goal_tolerance + 1e-9
        if reached_tolerance is not None and reached_tolerance > goal_tolerance and log.state is not None:
            ok |= (log.state[:, q] == REACHED) & (dg <= reached_tolerance + 1e-9)
        hit = np.flatnonzero(ok)
        reached = len(hit) > 0
        k_end = int(hit[0]) if reached else T - 1
        ttg = float(log.t[k_end]) if reached else None
        steps = np.diff(p[: k_end + 1], axis=0)
        length = float(np.hypot(steps[:, 0], steps[:, 1]).sum()) if len(steps) else 0.0

        others = np.asarray([j for j in range(all_pos.shape[1]) if j != m + q], np.int64)
        min_sep = None
        n_robot = n_obst = 0
        if len(others) and T:
            rel = p[:, None, :] - all_pos[:, others]
            if T >= 2:
                dmin = _segment_min_dist(rel[:-1], rel[1:])
                dmin = np.where(np.isnan(dmin), np.hypot(rel[:-1, :, 0], rel[:-1, :, 1]), dmin)
            else:
                dmin = np.hypot(rel[..., 0], rel[..., 1])
            sep = dmin - all_rad[others][None, :] - log.robot_radius[q]
            if np.isfinite(sep).any():
                min_sep = float(np.nanmin(sep))
                starts_ = _onsets(sep < 0)
                n_obst = int(starts_[others < m].sum())
                n_robot = int(starts_[others >= m].sum())
        clear = _clearance(scenario.grid, p) - log.robot_radius[q]
        min_clear = float(clear.min()) if np.isfinite(clear).any() else None
        edge = _edge_clearance(scenario.grid, p) - log.robot_radius[q]
        left_map = bool((edge < 0).any())
        n_wall = int(_onsets(((clear < 0) | (edge < 0))[:, None])[0]) if T else 0
        collided = ((min_sep is not None and min_sep < 0) or (min_clear is not None and min_clear < 0)
                    or left_map)
        planned = (float(log.planned_length[q]) if log.planned_length is not None
                   else polyline_length(log.paths[q]) if q < len(log.paths) else math.nan)
        planned_out = planned if math.isfinite(planned) else None
        ratio = length / planned if reached and planned_out and planned > 1e-9 else None
        safety = int(np.count_nonzero(log.safety_changed[:, q])) if log.safety_changed is not None else 0

        resp = avoid = None
        if first is not None:
            t0 = starts[first]
            c, a = log.cmd[:, q], log.att[:, q]
            cn, an = np.hypot(c[:, 0], c[:, 1]), np.hypot(a[:, 0], a[:, 1])
            ok = (log.t >= t0 - 1e-9) & (cn > 1e-9) & (an > 1e-9) & np.isfinite(cn) & np.isfinite(an)
            ok &= np.arange(T) <= k_end
            cosang = np.einsum("tk,tk->t", np.nan_to_num(c), np.nan_to_num(a)) / np.where(ok, cn * an, 1.0)
            dev = ok & (cosang < math.cos(math.radians(RESPONSE_DEG)))
            kk = np.flatnonzero(dev)
            if len(kk):
                k0 = int(kk[0])
                resp = float(log.t[k0] - t0)
                avoid = float(np.hypot(*(p[k0] - log.track_pos[k0, first])))
                if not math.isfinite(avoid):
                    avoid = None
        out.append(RobotMetrics(rid, reached, bool(collided), ttg, length, min_sep, min_clear, resp, avoid,
                                n_wall, n_robot, n_obst, left_map, planned_out, ratio, safety))
    return out


def obstacle_contacts(log: SimLog) -> list[tuple[int, int, int]]:
    """Every contact of a robot with a scripted obstacle, as (robot index, obstacle index, k): the
    overlap starts on the segment from sample k to k + 1 (as `compute_metrics` counts them)."""
    T, m = len(log.t), len(log.track_ids)
    out: list[tuple[int, int, int]] = []
    if T < 2 or m == 0:
        return out
    for q in range(log.pos.shape[1]):
        rel = log.pos[:, q, None, :] - log.track_pos
        with np.errstate(invalid="ignore"):
            sep = _segment_min_dist(rel[:-1], rel[1:]) - log.track_radius[None, :] - log.robot_radius[q]
            over = sep < 0
        rise = over.copy()
        rise[1:] &= ~over[:-1]
        out += [(q, int(j), int(k)) for k, j in zip(*np.nonzero(rise), strict=True)]
    return sorted(out)


def _onsets(flag: np.ndarray) -> np.ndarray:
    """Per column of a (T, J) bool array, how many runs of True it holds (contacts that start)."""
    if not len(flag):
        return np.zeros(flag.shape[1:], np.int64)
    rise = flag.copy()
    rise[1:] &= ~flag[:-1]
    return rise.sum(axis=0)


def _edge_clearance(grid, pts: np.ndarray) -> np.ndarray:
    """Distance [m] from world points (P, 2) to the map's edge; negative outside the map."""
    x0, y0 = grid.origin
    x1, y1 = x0 + grid.width * grid.resolution, y0 + grid.height * grid.resolution
    with np.errstate(invalid="ignore"):
        d = np.minimum(np.minimum(pts[:, 0] - x0, x1 - pts[:, 0]), np.minimum(pts[:, 1] - y0, y1 - pts[:, 1]))
    return np.where(np.isnan(d), np.inf, d)


def max_miss_distance(rel0, obstacle_velocity, robot_speed: float, *, headings: int = 3600) -> float:
    """Best closest-approach distance [m] a robot can force against a constant-velocity obstacle.

    The kinematic evasion bound of the predictive mode: starting at ``rel0``
    (robot minus obstacle centre [m]) and reacting at once with any constant
    velocity of at most ``robot_speed`` [m/s], the largest
    min over t >= 0 of |rel0 + (u - v) t|. Evasion without contact is possible
    only if this exceeds the sum of both radii. For an obstacle faster than
    the robot (|v| > s) met head-on at distance D it is D * s / |v|: the
    relative velocities form a circle of radius s around -v, whose widest
    angle from the line of approach has sine s / |v| (the robot's best
    heading backs off along v while stepping aside).

    >>> round(max_miss_distance([-3.0, 0.0], [-2.0, 0.0], 0.1), 3)
    0.15
    """
    rel0 = np.asarray(rel0, float).reshape(2)
    v = np.asarray(obstacle_velocity, float).reshape(2)
    ang = np.linspace(0.0, 2 * np.pi, headings, endpoint=False)
    w = robot_speed * np.stack([np.cos(ang), np.sin(ang)], 1) - v
    ww = np.einsum("kc,kc->k", w, w)
    t = np.maximum(-(w @ rel0) / np.where(ww > 0, ww, 1.0), 0.0)
    c = rel0 + w * t[:, None]
    return float(np.hypot(c[:, 0], c[:, 1]).max())
