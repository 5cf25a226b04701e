"""The APF local controller: parameters, state, one pure vectorised step, and a stateful wrapper.

One control law, used by the scenario simulator (sim time) and the Zenoh
controller node (real time): `step` is a pure function over arrays (N robots,
M tracks); `Controller` keeps per-robot paths and state between ticks and calls
it. Modes (DESIGN section 6) are selected per run by `ControllerParams.mode`:

==========  ==================================================================
apf         classic APF: attraction to the final goal only, fixed rho0 = b
guided      pruned A* waypoints as successive anchors, fixed rho0 = b
elliptic    anchors + elliptic rho0 (eq. 5-7) + perpendicular escape (5.4)
predictive  elliptic + time-to-collision evasion with a committed side, speed
            modulation (yielding) when no lateral escape exists, and stuck
            detection with replanning around the blocked stretch
==========  ==================================================================

Frames and units: world frame (DESIGN section 2); metres, m/s, radians, seconds.
Forces are in "attraction units" (see `planning.apf`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numba
import numpy as np

from planning import apf, safety
from planning.errors import InvalidRequest
from planning.evasion import evade, horizons, keep_right, limit_escape
from planning.grid import OccupancyGrid
from planning.kinematics import heading_command
from planning.parked import blocked_by_parked

__all__ = [
    "MODES",
    "MODE_REGISTRY",
    "STATES",
    "Controller",
    "ControllerParams",
    "ControllerState",
    "ModeSpec",
    "RobotBatch",
    "StaticField",
    "StepOutput",
    "StepResult",
    "Tracks",
    "static_field",
    "step",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ModeSpec:
    """What a controller mode switches on (DESIGN section 6).

    Attributes
    ----------
    anchors : bool      follow the pruned A* waypoints as successive anchors (else the goal only)
    elliptic : bool     elliptic range of eq. 5-7 and the perpendicular escape of section 5.4
                        (else the fixed rho0 = b of the classic method)
    predictive : bool   time-to-collision evasion with a committed side, and replanning when stuck
    summary : str
    """

    anchors: bool
    elliptic: bool
    predictive: bool
    summary: str


#: The mode registry: name -> what it switches on, in order of sophistication.
MODE_REGISTRY: dict[str, ModeSpec] = {
    "apf": ModeSpec(False, False, False, "classic APF: attraction to the final goal only, fixed rho0"),
    "guided": ModeSpec(True, False, False, "A* anchors + classic fixed rho0"),
    "elliptic": ModeSpec(True, True, False, "A* anchors + elliptic rho0 + perpendicular escape (the paper)"),
    "predictive": ModeSpec(True, True, True, "elliptic + time-to-collision evasion + replanning when stuck"),
}
#: Controller mode names (DESIGN section 6).
MODES = tuple(MODE_REGISTRY)
_ANCHORS = np.array([m.anchors for m in MODE_REGISTRY.values()])
_ELLIPTIC = np.array([m.elliptic for m in MODE_REGISTRY.values()])
_PREDICTIVE = np.array([m.predictive for m in MODE_REGISTRY.values()])
#: Per-robot states reported by the controller (the node adds "stale", DESIGN section 5).
STATES = ("idle", "navigating", "reached", "stuck", "failed")

_IDLE, _NAV, _REACHED, _STUCK, _FAILED = range(5)
_EPS = 1e-12
_Z2 = np.zeros((0, 2))
_Z1 = np.zeros(0)
#: Above this many robot-obstacle pairs the step culls far pairs with a uniform grid (spatial hash).
_DENSE_PAIRS = 4096
#: With the safety layer on, the predictive evasion scores candidates against tracks only: the layer
#: takes robot pairs reciprocally. Scoring robots too, the intersection's mean time to goal rose from
#: 17.8 s to 19.4 s and random tasks' from 23.3 s to 24.7 s (docs/crowd-behaviour.md).
_EVADE_TRACKS_ONLY = True


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class ControllerParams:
    """Every parameter of the controller, with its default, unit and reason.

    Defaults were chosen by measurement on the shipped scenarios (README,
    "Local controller"): one-at-a-time sweeps over eta, k2, k1 and
    escape_gain on the four Table 3 pairs and the two fastest dynamic traps,
    keeping the smallest gains for which ``elliptic`` clears every pair.

    Attributes
    ----------
    mode : str
        One of `MODES`. Default "elliptic" (the seed paper's method).
    xi : float
        Attraction gain [1/s] (eq. 1-2). Default 1.0: the force scale; only
        ratios to eta matter because commands are normalised by xi * d_star.
    d_star : float
        Distance [m] beyond which the attraction is conic (capped). Default
        1.0: an anchor farther than 1 m pulls with constant force, so far
        goals do not swamp the repulsion (the classic Khatib/Choset cap).
    eta : float
        Repulsion gain [m^3/s, attraction units] (eq. 3-4). Default 10: eq.
        3-4 decays like 1/rho^3, so only a large gain makes the long elliptic
        range matter; swept 0.5, 2, 5, 10: below 10 the 0.1:0.8 dynamic trap
        collides in ``elliptic``.
    k2 : float
        b = k2 * eta [m per unit of eta] (eq. 5): the range of a still
        obstacle, and the fixed rho0 of the classic modes. Default 0.3
        (b = 3 m): 0.3 and 0.4 performed alike; the shorter range keeps robots
        in crowds from repelling each other from afar.
    k1 : float
        c = k1 * |v| [s] (eq. 5): how far the range stretches along an
        obstacle's velocity. Default 5.0: the range reaches a(1 + e) ~ 2 k1 |v|
        ahead; 3 s left the 0.125:1.25 trap colliding, 5 s clears it.
    escape_gain : float
        Perpendicular escape as a multiple of the repulsion [-] (section 5.4).
        Default 3.0: 1 and 2 left the fastest traps colliding.
    robot_repulsion : float
        Gain [-] on eq. 3-7 and the escape for pairs of Lodestar robots while
        the safety layer is on (it then takes robot pairs reciprocally, ORCA);
        with the layer off robots repel each other at the paper's full gain,
        whatever this says. Default 0.0: on the five crowd scenarios
        (docs/crowd-behaviour.md) 84/84 robots arrive at 0, 52/84 at 0.05,
        37/84 at 0.2, 25/84 at 1 (repulsion and layer fight: robots stall off
        goals beside parked robots and zigzag, path ratios up to 2.5).
    keep_right : float
        Sideways speed [fraction of max_speed] towards the right while another
        robot comes towards this one (`planning.evasion.keep_right`), with the
        safety layer on. Default 0.3: robots meeting in the aisle swap pass
        0.40 m apart instead of at the layer's gap (0.06 m at 0), and the
        diff-drive swap is faster (22.3 s against 23.8 s); 0.15 slowed the
        circle swap (20.0 s against 17.8 s), 0.5 lengthened its paths (path
        ratio 1.14 against 1.04).
    keep_right_distance : float
        Oncoming robots farther ahead than this [m] are ignored. Default 6.0:
        at 3 m two robots of the circle swap came within 0.02 m and the
        diff-drive swap took 22.8 s (22.3 s); 10 m did as 6.
    keep_right_gap : float
        Wanted gap [m] between the discs of two robots passing each other, and
        kept from the wall on the right. Default 0.5: at 0.3 and 0.15 random
        tasks took 24.7 s (23.3 s) and aisle passes were closer (0.33, 0.19 m);
        0.7 leaves no room in a 2.2 m aisle (passes back at 0.06 m).
    rho_min : float
        Clearance [m] below which the repulsion stops growing. Default 0.02:
        avoids infinities on contact without weakening the field before it.
    eta_static : float
        Repulsion gain of the static map [attraction units x m^3].
        Default 0.01: keeps robots off walls (``apf`` stalls about 0.1 m off a
        wall) yet lets a 0.2 m robot through the 1 m gap of the narrow-passage
        scenario, where 0.02 with a 0.5 m range stalled at the gap's mouth.
    rho0_static : float
        Range [m] of the static map's repulsion. Default 0.3: walls farther
        than that are ignored; the A* waypoints keep the robot away from them.
    path_clearance : float
        Extra inflation [m] added to the robot radius when a path is planned
        (falls back to the bare radius if that finds no path). Default 0.1:
        pruned paths otherwise graze corners where the static repulsion is
        strongest.
    switch_radius : float
        The anchor advances when the robot is closer than this [m]. Default
        0.5: about one robot diameter plus the distance covered in a second
        at 0.3 m/s, so corners are cut smoothly but never through walls.
    goal_tolerance : float
        The goal is reached within this distance [m] (Nav2's xy tolerance is
        0.25 m; we use 0.1 m for the 0.2 m radius robots of the paper).
    max_accel : float
        Limit on the change of the commanded velocity [m/s^2]. Default 1.0:
        typical of small indoor robots; brakes from 1 m/s in 1 s.
    k_heading : float
        Heading gain of differential-drive robots [1/s]. Default 2.0: settles
        a 90 degree error in about a second without overshoot at 20 Hz.
    max_yaw_rate : float
        Yaw rate limit of differential-drive robots [rad/s]. Default 1.5.
    stuck_distance : float
        Progress checker: a robot that moves less than this [m] ... Default 0.5
        (Nav2's SimpleProgressChecker required_movement_radius).
    stuck_time : float
        ... within this many seconds is stuck. Default 10.0 (Nav2's
        movement_time_allowance).
    horizon : float
        Predictive mode: longest look-ahead [s] of the time-to-collision
        check (robots fast enough to step aside sooner look less far ahead,
        see `planning.evasion.horizons`). Default 12.0: the 0.05:1.0 dynamic trap needs the evasion to start
        about 10 m (9.5 s) before contact (`planning.simulate.max_miss_distance`);
        6 s collided there.
    safety_margin : float
        Predictive mode: wanted gap [m] between discs at the closest approach.
        Default 0.1.
    n_directions : int
        Predictive mode: candidate headings sampled around the robot [-].
        Default 24 (15 degree steps).
    replan : bool
        Replan around a blocked stretch when stuck: in the predictive mode, and
        with the safety layer on in every mode with anchors (`planning.parked`).
        Default True.
    parked_time : float
        With the safety layer on: a robot that has made no progress (see
        ``stuck_distance``) for this long [s] while its disc is within
        ``parked_gap`` of a robot that is not navigating (parked at its goal,
        idle, failed) is stuck and replans around it, without waiting for
        ``stuck_time`` (`planning.parked`). Default 3.0: at 100 robots
        (`lodestar bench crowd` tasks, seed 1, 3 maps) 2 s: 100/99/100
        arrived; 3 s: 100/100/100; 5 s: 100/100/100 but the slowest robot
        192 s (136 s at 3); 10 s (= stuck_time): 100/100/100, mean time to
        goal +0.4 s. Before any replanning in elliptic: 97/99/98.
    parked_gap : float
        ... within this gap [m] between the discs. Default 0.1: such
        deadlocks settle at the layer's gap (0.01-0.06 m measured).
    replan_radius : float
        Predictive mode: obstacles within this distance [m] of a stuck robot
        and slower than ``replan_speed`` are added as temporary blocked discs.
        Default 3.0.
    replan_speed : float
        [m/s] Default 0.3: faster obstacles will move away by themselves.
    safety : bool
        The safety layer (`planning.safety`, every mode): the command is
        replaced by the closest velocity that stays safe against walls, the
        other robots and the tracks over a short horizon (docs/safety.md).
        Default True (issue 9: on in every mode); the paper's modes as
        published are ``safety=False``. Measured: 12 robots swapping ends of
        a 2.5 m aisle, 7 collisions off, 0 on; 20 robots in four crossing
        streams, 14 off, 0 on.
    safety_tau_robots : float
        Safety layer: ORCA horizon [s] against the other robots (each takes
        half). Default 2.0: 40 robots with 6 tracks on the warehouse (two
        seeds) had 0 collisions at 2 s; 3 s collided more and fewer robots
        arrived (the crowd jams), 1 s reacts too late for 0.5 m/s robots.
    safety_tau_obstacles : float
        Safety layer: velocity-obstacle horizon [s] against tracks (constant
        velocity, full responsibility). Default 2.0: in the same runs 4 s
        pinned more robots between a track and a wall and collided more.
    safety_gap_robots : float
        Safety layer: gap [m] kept between discs of robots and tracks; the
        layer counts a fifth of it as contact already. Default 0.05: with it
        the closest approaches in 60-robot runs were 0.01-0.05 m and no
        contact; least-violating answers eat into the gap, never through it.
    safety_gap_walls : float
        Safety layer: gap [m] kept between the disc and blocked cells (the
        braking distance comes on top). Default 0.05: robots driven at a
        wall settle at it; the least wall clearance over every crowd run
        was 0.050 m.
    """

    mode: str = "elliptic"
    xi: float = 1.0
    d_star: float = 1.0
    eta: float = 10.0
    k2: float = 0.3
    k1: float = 5.0
    escape_gain: float = 3.0
    robot_repulsion: float = 0.0
    keep_right: float = 0.3
    keep_right_distance: float = 6.0
    keep_right_gap: float = 0.5
    rho_min: float = 0.02
    eta_static: float = 0.01
    rho0_static: float = 0.3
    path_clearance: float = 0.1
    switch_radius: float = 0.5
    goal_tolerance: float = 0.1
    max_accel: float = 1.0
    k_heading: float = 2.0
    max_yaw_rate: float = 1.5
    stuck_distance: float = 0.5
    stuck_time: float = 10.0
    horizon: float = 12.0
    safety_margin: float = 0.1
    n_directions: int = 24
    replan: bool = True
    parked_time: float = 3.0
    parked_gap: float = 0.1
    replan_radius: float = 3.0
    replan_speed: float = 0.3
    safety: bool = True
    safety_tau_robots: float = 2.0
    safety_tau_obstacles: float = 2.0
    safety_gap_robots: float = 0.05
    safety_gap_walls: float = 0.05

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidRequest(f"controller mode {self.mode!r} is not one of {', '.join(MODES)}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("mode", "replan", "safety"):
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InvalidRequest(f"controller parameter {f.name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and f.name in _POSITIVE):
                op = ">" if f.name in _POSITIVE else ">="
                raise InvalidRequest(f"controller parameter {f.name} must be {op} 0, got {v!r}")
        for name in ("replan", "safety"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidRequest(
                    f"controller parameter {name} must be true or false, got {getattr(self, name)!r}")
        if int(self.n_directions) != self.n_directions or self.n_directions < 4:
            raise InvalidRequest(
                f"controller parameter n_directions must be an integer >= 4, got {self.n_directions!r}")

    @property
    def b(self) -> float:
        """Range of a still obstacle, b = k2 * eta [m] (eq. 5); the classic modes' fixed rho0."""
        return self.k2 * self.eta

    @classmethod
    def from_dict(cls, mode: str | None = None, **params: Any) -> ControllerParams:
        """Build parameters from a mode and keyword values (scenario files, requests).

        Raises
        ------
        InvalidRequest
            Naming an unknown key, a bad value or an unknown mode.

        >>> ControllerParams.from_dict(mode="guided", eta=4.0, k2=0.5).b
        2.0
        >>> ControllerParams.from_dict(etta=1)
        Traceback (most recent call last):
        ...
        planning.errors.InvalidRequest: etta: unknown controller parameter
        """
        known = {f.name for f in fields(cls)}
        for k in params:
            if k not in known or k == "mode":
                raise InvalidRequest(f"{k}: unknown controller parameter")
        if mode is not None:
            params["mode"] = mode
        return cls(**params)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_POSITIVE = {"xi", "d_star", "k2", "switch_radius", "goal_tolerance", "max_accel", "k_heading",
             "max_yaw_rate", "stuck_distance", "stuck_time", "horizon", "rho_min", "safety_tau_robots",
             "safety_tau_obstacles"}


# --------------------------------------------------------------------------- data


@dataclass
class Tracks:
    """Moving-obstacle tracks at one instant.

    Attributes
    ----------
    pos : ndarray of shape (M, 2)
        World position [m].
    vel : ndarray of shape (M, 2)
        World velocity [m/s].
    radius : ndarray of shape (M,)
        Disc radius [m].
    ids : list of str
        Track ids (stable over time; the predictive mode commits to a side per id).
    group : ndarray of shape (M,) of int, optional
        World of each track when independent worlds are simulated in one batch
        (see `RobotBatch.group`); None: group 0.
    """

    pos: np.ndarray
    vel: np.ndarray
    radius: np.ndarray
    ids: list[str] = field(default_factory=list)
    group: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.pos = np.asarray(self.pos, float).reshape(-1, 2)
        m = len(self.pos)
        self.vel = np.asarray(self.vel, float).reshape(m, 2)
        r = np.asarray(self.radius, float)
        self.radius = np.full(m, float(r)) if r.ndim == 0 else r.reshape(m)
        if not self.ids:
            self.ids = [f"track{k}" for k in range(m)]
        elif len(self.ids) != m:
            raise ValueError(f"Tracks: {len(self.ids)} ids for {m} tracks")
        if self.group is not None:
            self.group = np.asarray(self.group, np.int64).reshape(m)

    @classmethod
    def empty(cls) -> Tracks:
        """No tracks."""
        return cls(_Z2.copy(), _Z2.copy(), _Z1.copy(), [])

    def __len__(self) -> int:
        return len(self.pos)


@dataclass(frozen=True)
class RobotBatch:
    """The robots handed to one `step`, as arrays (N robots, paths padded to K waypoints).

    Attributes
    ----------
    pos : ndarray (N, 2)     world position [m]
    vel : ndarray (N, 2)     world velocity [m/s] (measured)
    yaw : ndarray (N,)       heading [rad]
    radius : ndarray (N,)    disc radius [m]
    max_speed : ndarray (N,) speed limit [m/s]
    diff_drive : ndarray (N,) bool, True for differential-drive robots
    waypoints : ndarray (N, K, 2)  pruned path start..goal [m], padded by repeating the goal
    n_waypoints : ndarray (N,) int  valid waypoints per robot (0: no path)
    remaining : ndarray (N, K)  path length [m] from waypoint k to the goal
    failed : ndarray (N,) bool  planning failed for this robot (state "failed")
    key : ndarray (N,) int64   stable key of each robot as an obstacle to others
    group : ndarray (N,) int64, optional  independent worlds of a batch: robots and tracks of
        different groups never interact (None: all in group 0)
    mode : ndarray (N,) int64, optional  per-robot mode, an index into `MODES` (None: params.mode
        for all); lets one step serve worlds run in different modes
    """

    pos: np.ndarray
    vel: np.ndarray
    yaw: np.ndarray
    radius: np.ndarray
    max_speed: np.ndarray
    diff_drive: np.ndarray
    waypoints: np.ndarray
    n_waypoints: np.ndarray
    remaining: np.ndarray
    failed: np.ndarray
    key: np.ndarray
    group: np.ndarray | None = None
    mode: np.ndarray | None = None


@dataclass(frozen=True)
class ControllerState:
    """What `step` carries from one tick to the next, per robot.

    Attributes
    ----------
    anchor_index : ndarray (N,) int   current anchor (index into the waypoints)
    reached : ndarray (N,) bool       goal reached (latched until a new path)
    ref_pos : ndarray (N, 2)          progress checker: position [m] at ``ref_t``
    ref_t : ndarray (N,)              progress checker: time [s] of the last progress
    stuck : ndarray (N,) bool
    evade_key : ndarray (N,) int64    predictive: key of the obstacle the side is committed against (-1 none)
    evade_side : ndarray (N,) int8    predictive: committed side, -1 pass right, +1 pass left
    """

    anchor_index: np.ndarray
    reached: np.ndarray
    ref_pos: np.ndarray
    ref_t: np.ndarray
    stuck: np.ndarray
    evade_key: np.ndarray
    evade_side: np.ndarray

    @classmethod
    def initial(cls, pos: np.ndarray, t: float) -> ControllerState:
        pos = np.asarray(pos, float).reshape(-1, 2)
        n = len(pos)
        return cls(np.zeros(n, np.int64), np.zeros(n, bool), pos.copy(), np.full(n, float(t)),
                   np.zeros(n, bool), np.full(n, -1, np.int64), np.zeros(n, np.int8))


@dataclass(frozen=True)
class StaticField:
    """The static map's distance field and its gradient, sampled by bilinear interpolation.

    Built once per grid by `static_field` (cached on the grid).

    Attributes
    ----------
    dist : ndarray (H, W)   distance [m] from each cell centre to the nearest blocked cell centre
    grad : ndarray (H, W, 2)  d dist / d(x, y) [-], world axes
    origin : tuple of float   world (x, y) [m] of the grid's lower-left corner
    resolution : float        [m / cell]
    """

    dist: np.ndarray
    grad: np.ndarray
    origin: tuple[float, float]
    resolution: float
    packed: np.ndarray = field(repr=False, default=None)  # (H, W, 3): dist, grad x, grad y

    def __post_init__(self) -> None:
        if self.packed is None:
            object.__setattr__(self, "packed", np.ascontiguousarray(
                np.concatenate([self.dist[..., None], self.grad], axis=-1)))

    def distance_at(self, pts: np.ndarray) -> np.ndarray:
        """Distance [m] (P,) at world points (P, 2) from the nearest cell centre (cheap look-ups)."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        H, W = self.dist.shape
        i = np.clip(((pts[:, 0] - self.origin[0]) / self.resolution).astype(np.int64), 0, W - 1)
        j = np.clip(((pts[:, 1] - self.origin[1]) / self.resolution).astype(np.int64), 0, H - 1)
        return self.dist[j, i]

    def sample(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] (P,) and gradient (P, 2) at world points (P, 2), bilinear; clamped at the edges."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        H, W = self.dist.shape
        u = (pts[:, 0] - self.origin[0]) / self.resolution - 0.5
        v = (pts[:, 1] - self.origin[1]) / self.resolution - 0.5
        i0 = np.clip(np.floor(u).astype(np.int64), 0, max(W - 2, 0))
        j0 = np.clip(np.floor(v).astype(np.int64), 0, max(H - 2, 0))
        i1 = np.minimum(i0 + 1, W - 1)
        j1 = np.minimum(j0 + 1, H - 1)
        fu = np.clip(u - i0, 0.0, 1.0)
        fv = np.clip(v - j0, 0.0, 1.0)
        w00 = (1 - fu) * (1 - fv)
        w10 = fu * (1 - fv)
        w01 = (1 - fu) * fv
        w11 = fu * fv
        F = self.packed
        v = (w00[:, None] * F[j0, i0] + w10[:, None] * F[j0, i1] + w01[:, None] * F[j1, i0]
             + w11[:, None] * F[j1, i1])
        d, g = v[:, 0], v[:, 1:]
        return d, g


def static_field(grid: OccupancyGrid, *, allow_unknown: bool = False) -> StaticField | None:
    """The grid's `StaticField`, computed once and cached on the grid; None if nothing is blocked.

    The distance field (`OccupancyGrid.distance_field`) is capped at 1e3 m and
    differentiated once with `numpy.gradient`; no per-cell loop ever runs.
    """

    def compute() -> StaticField | None:
        d = grid.distance_field(allow_unknown=allow_unknown)
        if not np.isfinite(d).any():
            return None
        d = np.minimum(d, 1e3)
        if min(d.shape) >= 2:
            gy, gx = np.gradient(d, grid.resolution)
        else:
            gy = gx = np.zeros_like(d)
        return StaticField(d, np.ascontiguousarray(np.stack([gx, gy], axis=-1)), grid.origin, grid.resolution)

    return grid.cached(("apf-static-field", allow_unknown), compute)


@dataclass(frozen=True)
class StepResult:
    """Output of the pure `step`, per robot (N rows, the order of the `RobotBatch`).

    Attributes
    ----------
    cmd_xy : ndarray (N, 2)  world velocity command [m/s] (after the acceleration limit)
    cmd_vw : ndarray (N, 2)  differential-drive command (v [m/s], w [rad/s]) for the same motion
    state_code : ndarray (N,) int  index into `STATES`
    anchor : ndarray (N, 2)  current anchor [m] (after switching)
    state : ControllerState   to hand to the next step
    f_att, f_rep, f_escape, f_static : ndarray (N, 2)  force terms [attraction units]
    threat : ndarray (N,) bool  predictive: a time-to-collision threat changed the command
    want_replan : ndarray (N,) bool  the robot just became stuck and replans (predictive; layer on: every
        mode with anchors, `planning.parked`)
    safety_changed : ndarray (N,) bool  the safety layer changed the command by more than
        `planning.safety.CHANGED_EPS` this step
    """

    cmd_xy: np.ndarray
    cmd_vw: np.ndarray
    state_code: np.ndarray
    anchor: np.ndarray
    state: ControllerState
    f_att: np.ndarray
    f_rep: np.ndarray
    f_escape: np.ndarray
    f_static: np.ndarray
    threat: np.ndarray
    want_replan: np.ndarray
    safety_changed: np.ndarray


# --------------------------------------------------------------------------- the pure step


def _pairs(pos: np.ndarray, centre: np.ndarray, reach: np.ndarray, owner: np.ndarray,
           cull: bool | None) -> tuple[np.ndarray, np.ndarray]:
    """Robot-obstacle pairs (i, j) with robot i within reach[j] [m] of centre[j]; self-pairs removed."""
    n, m = len(pos), len(centre)
    if n == 0 or m == 0:
        e = np.zeros(0, np.int64)
        return e, e
    if cull is False or (cull is None and n * m <= _DENSE_PAIRS):
        ii, jj = np.divmod(np.arange(n * m, dtype=np.int64), m)
        d = pos[ii] - centre[jj]
        keep = (np.einsum("pk,pk->p", d, d) <= reach[jj] ** 2) & (owner[jj] != ii)
        return ii[keep], jj[keep]
    return _grid_pairs(np.ascontiguousarray(pos), np.ascontiguousarray(centre), np.ascontiguousarray(reach),
                       np.ascontiguousarray(owner))


def _grid_pairs(pos, centre, reach, owner):
    """Pairs via a uniform grid over the robots (cell = median reach), scanned by each obstacle's circle."""
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    h = max(float(np.median(reach)), 0.25)
    # at most ~4 cells per robot, so sparse fleets on huge maps do not allocate huge grids
    span = np.maximum(hi - lo, 1e-9)
    h = max(h, float(np.sqrt(span[0] * span[1] / (4.0 * len(pos)))))
    nx = int(span[0] // h) + 1
    ny = int(span[1] // h) + 1
    x0, y0 = float(lo[0]), float(lo[1])
    start, members = _bin(pos, x0, y0, h, nx, ny)
    cap = 16 * (len(centre) + len(pos))
    while True:
        ii = np.empty(cap, np.int64)
        jj = np.empty(cap, np.int64)
        k = _scan(pos, centre, reach, owner, x0, y0, h, nx, ny, start, members, ii, jj)
        if k <= cap:
            return ii[:k], jj[:k]
        cap = k  # the first pass counted them all: the second fits exactly


@numba.njit(cache=True, nogil=True)
def _bin(pos, x0, y0, h, nx, ny):  # pragma: no cover - compiled
    n = pos.shape[0]
    cell = np.empty(n, np.int64)
    for i in range(n):
        cx = min(max(int((pos[i, 0] - x0) // h), 0), nx - 1)
        cy = min(max(int((pos[i, 1] - y0) // h), 0), ny - 1)
        cell[i] = cy * nx + cx
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for i in range(n):
        members[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return start, members


@numba.njit(cache=True, nogil=True)
def _scan(pos, centre, reach, owner, x0, y0, h, nx, ny, start, members, out_i,
          out_j):  # pragma: no cover - compiled
    # Writes pairs while they fit and always counts them all; the caller retries if they did not fit.
    m = centre.shape[0]
    cap = out_i.shape[0]
    k = 0
    for j in range(m):
        r = reach[j]
        r2 = r * r
        cx0 = max(int((centre[j, 0] - r - x0) // h), 0)
        cx1 = min(int((centre[j, 0] + r - x0) // h), nx - 1)
        cy0 = max(int((centre[j, 1] - r - y0) // h), 0)
        cy1 = min(int((centre[j, 1] + r - y0) // h), ny - 1)
        for cy in range(cy0, cy1 + 1):
            for cx in range(cx0, cx1 + 1):
                c = cy * nx + cx
                for q in range(start[c], start[c + 1]):
                    i = members[q]
                    if i == owner[j]:
                        continue
                    dx = pos[i, 0] - centre[j, 0]
                    dy = pos[i, 1] - centre[j, 1]
                    if dx * dx + dy * dy <= r2:
                        if k < cap:
                            out_i[k] = i
                            out_j[k] = j
                        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _pair_forces(pos, rad, opos, ovel, orad, ii, jj, ell_r, b, k1, eta, rho_min, gain, ogain,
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


def _norm(v: np.ndarray) -> np.ndarray:
    return np.hypot(v[:, 0], v[:, 1])


def _within(v: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Velocities (N, 2) [m/s] scaled into |v| <= vmax (N,); non-finite rows become 0."""
    s = _norm(v)
    ok = np.isfinite(s)
    scale = vmax / np.maximum(np.where(ok, s, 1.0), np.maximum(vmax, 1e-12))
    return np.where(ok[:, None], v * scale[:, None], 0.0)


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
    Per robot at q with anchor q_a (the goal in ``apf`` mode):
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
    p = params
    n = len(robots.pos)
    rad, vmax = robots.radius, robots.max_speed
    pos, vel = robots.pos, _within(robots.vel, vmax)  # a reported speed beyond the limit is not trusted
    st = state
    zeros2 = np.zeros((n, 2))

    # -- anchors and goals ---------------------------------------------------------
    has_path = robots.n_waypoints > 0
    last = np.maximum(robots.n_waypoints - 1, 0)
    rows = np.arange(n)
    anchor_idx = np.minimum(st.anchor_index.copy(), last)
    reached = st.reached.copy()
    mcode = robots.mode if robots.mode is not None else np.full(n, MODES.index(p.mode), np.int64)
    goal_only = ~_ANCHORS[mcode]
    ell_r = _ELLIPTIC[mcode]
    pred_r = _PREDICTIVE[mcode]
    any_ell, any_pred = bool(ell_r.any()), bool(pred_r.any())
    if not goal_only.all():
        for _ in range(robots.waypoints.shape[1] if n else 0):
            a = robots.waypoints[rows, anchor_idx]
            d = _norm(a - pos)
            adv = has_path & (anchor_idx < last) & (d < p.switch_radius) & ~goal_only
            if not adv.any():
                break
            anchor_idx = anchor_idx + adv
    anchor_idx = np.where(goal_only, last, anchor_idx)
    anchor = robots.waypoints[rows, anchor_idx] if n else zeros2
    goal = robots.waypoints[rows, last] if n else zeros2
    remaining = robots.remaining[rows, anchor_idx] if n else np.zeros(0)
    to_goal = _norm(goal - pos)
    reached |= has_path & (to_goal <= p.goal_tolerance)
    active = has_path & ~reached & ~robots.failed

    f_att = apf.attraction(pos, anchor, xi=p.xi, d_star=p.d_star, remaining=remaining)
    f_att[~active] = 0.0
    dist_to_go = _norm(anchor - pos) + remaining

    # -- dynamic obstacles: tracks plus the other robots ---------------------------
    m = len(tracks)
    opos = np.concatenate([tracks.pos, pos]) if n else tracks.pos
    ovel = np.concatenate([tracks.vel, vel]) if n else tracks.vel
    orad = np.concatenate([tracks.radius, rad]) if n else tracks.radius
    owner = np.concatenate([np.full(m, -1, np.int64), np.arange(n, dtype=np.int64)])
    okey = None
    if any_pred:  # side commitments are per obstacle identity; other modes need no keys
        okey = np.concatenate([np.asarray([hash(s) for s in tracks.ids], np.int64).reshape(m), robots.key])
    elliptic = any_ell
    b = p.b
    ospeed = _norm(ovel) if len(ovel) else np.zeros(0)
    rmax = float(rad.max()) if n else 0.0
    if elliptic:
        # The range of eq. 7 is an ellipse with the obstacle at a focus: semi-major a, centre c
        # ahead along v. Its circumscribed circle culls 3-7x more pairs than a circle of a(1+e).
        c = p.k1 * ospeed
        reach = np.sqrt(b * b + c * c) + orad + rmax
        centre = opos + ovel * (p.k1 * (ospeed > 0))[:, None]
    else:
        reach = np.full(len(opos), b) + orad + rmax
        centre = opos
    if any_pred:
        # Each robot looks ahead for its own horizon H_i (`horizons`). Anything that can close the
        # gap within it lies within H_i * vmax_i of the obstacle's swept segment [q, q + v H_i]:
        # a circle around the midpoint of [q, q + v max(H)] encloses them all.
        hor = horizons(p, rad, vmax)
        hmax = float(hor.max()) if n else 0.0
        reach_r = float((hor * vmax).max()) if n else 0.0
        mid = opos + ovel * (0.5 * hmax)
        sweep = np.minimum(0.5 * hmax * ospeed + reach_r, 30.0) + orad + rmax
        reach = np.maximum(reach, _norm(mid - centre) + sweep)
    # With the safety layer on it takes robot pairs reciprocally (ORCA); the mode command keeps right.
    crowd = p.safety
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
            reach[mv] = np.maximum(reach[mv], _norm(c_kr - centre[mv]) + r_kr)
    ii, jj = _pairs(pos, centre, reach, owner, cull)
    if robots.group is not None or tracks.group is not None:
        rgroup = robots.group if robots.group is not None else np.zeros(n, np.int64)
        tgroup = tracks.group if tracks.group is not None else np.zeros(m, np.int64)
        same = rgroup[ii] == np.concatenate([tgroup, rgroup])[jj]
        ii, jj = ii[same], jj[same]

    f_rep = np.zeros((n, 2))
    f_esc = np.zeros((n, 2))
    ogain = np.ones(len(opos))
    if crowd:  # robot pairs' APF terms get robot_repulsion
        ogain[m:] = p.robot_repulsion
    _pair_forces(pos, rad, opos, ovel, orad, ii, jj, ell_r, b, p.k1, p.eta, p.rho_min,
                 p.escape_gain if elliptic else 0.0, ogain, f_rep, f_esc)
    rel = pos[ii] - opos[jj] if any_pred else None

    # -- the static map --------------------------------------------------------------
    f_static = zeros2.copy()
    if field is not None and n:
        dd, gg = field.sample(pos)
        rho_s = dd - 0.5 * field.resolution - rad
        gn = _norm(gg)
        ms = apf.repulsion_magnitude(rho_s, p.rho0_static, eta=p.eta_static, rho_min=p.rho_min)
        f_static = gg / np.maximum(gn, _EPS)[:, None] * (ms * (gn > 1e-6))[:, None]

    f_rep[~active] = 0.0
    f_esc[~active] = 0.0
    f_static[~active] = 0.0
    force = f_att + f_rep + f_esc + f_static
    fmag = _norm(force)
    f_sat = p.xi * np.maximum(np.minimum(p.d_star, dist_to_go), 1e-6)
    speed = vmax * np.minimum(1.0, fmag / f_sat)
    brake = np.sqrt(2.0 * p.max_accel * np.maximum(to_goal - 0.5 * p.goal_tolerance, 0.0))
    speed = np.minimum(speed, np.maximum(brake, np.minimum(vmax, 0.02)))
    speed = np.minimum(speed, to_goal / max(dt, 1e-6))
    u = force / np.maximum(fmag, _EPS)[:, None] * speed[:, None]
    u[~active] = 0.0
    if elliptic:
        avoiding = active & ell_r & ((_norm(f_rep) > 0) | (_norm(f_esc) > 0))
        u = limit_escape(p, field, pos, rad, vmax, u, f_att, avoiding)  # the escape respects walls
    if crowd:
        u = keep_right(p, field, pos, rad, vmax, u, f_att, active, ii, jj, opos, ovel, orad, owner >= 0)

    # -- predictive: time-to-collision evasion ----------------------------------------
    threat_robot = np.zeros(n, bool)
    evade_key = st.evade_key.copy()
    evade_side = st.evade_side.copy()
    if any_pred and len(ii):
        ei, ej, erel = ii, jj, rel
        if crowd and _EVADE_TRACKS_ONLY:  # robot pairs are the safety layer's (reciprocal)
            tk = owner[jj] < 0
            ei, ej, erel = ii[tk], jj[tk], rel[tk]
        u, threat_robot, evade_key, evade_side = evade(p, robots, u, f_att, active & pred_r, ei, ej, erel,
                                                         opos, ovel, orad, okey, field, evade_key, evade_side)

    # -- safety layer: the closest velocity that stays safe (planning.safety) ---------------------
    safety_changed, v_cap = np.zeros(n, bool), None
    if p.safety and n:
        # every robot is served: a parked or idle one (command 0) steps aside from what would hit it
        served = np.ones(n, bool)
        u, v_cap, safety_changed = safety.safe_commands(p, robots, vel, u, served, tracks, field, dt, cull)

    # -- acceleration limit, kinematics -------------------------------------------------
    du = u - vel
    dn = _norm(du)
    lim = p.max_accel * dt
    cmd_xy = vel + du * np.minimum(1.0, lim / np.maximum(dn, _EPS))[:, None]
    cmd_xy[~active & ~safety_changed & (_norm(vel) <= lim)] = 0.0
    cmd_vw = np.zeros((n, 2))
    if robots.diff_drive.any():
        cmd_vw = heading_command(u, robots.yaw, k_heading=p.k_heading, max_yaw_rate=p.max_yaw_rate)
        v_now = vel[:, 0] * np.cos(robots.yaw) + vel[:, 1] * np.sin(robots.yaw)
        cmd_vw[:, 0] = np.clip(cmd_vw[:, 0], v_now - lim, v_now + lim)
        if v_cap is not None:  # the safe forward speed along the heading; brake at most max_accel
            capped = np.maximum(np.minimum(cmd_vw[:, 0], v_cap), v_now - lim)
            safety_changed |= robots.diff_drive & (cmd_vw[:, 0] - capped > safety.CHANGED_EPS)
            cmd_vw[:, 0] = capped
        cmd_vw[~active & ~safety_changed] = 0.0
        cmd_vw[:, 0] = np.clip(cmd_vw[:, 0], -vmax, vmax)
    cmd_xy = _within(cmd_xy, vmax)

    # -- progress checker ---------------------------------------------------------------
    moved = _norm(pos - st.ref_pos) >= p.stuck_distance
    ref_pos = np.where((moved | ~active)[:, None], pos, st.ref_pos)
    ref_t = np.where(moved | ~active, t, st.ref_t)
    stuck = active & (t - ref_t >= p.stuck_time)
    # with the layer on, every mode with anchors replans when stuck, and sooner beside a parked robot
    replans = (pred_r | (crowd & ~goal_only)) & p.replan
    if crowd and p.parked_time < p.stuck_time:
        stuck |= replans & (t - ref_t >= p.parked_time) & blocked_by_parked(pos, rad, active, ii, jj, owner,
                                                                              p.parked_gap)
    want_replan = stuck & ~st.stuck & replans

    code = np.full(n, _NAV, np.int64)
    code[~has_path] = _IDLE
    code[stuck] = _STUCK
    code[reached] = _REACHED
    code[robots.failed] = _FAILED
    new_state = ControllerState(anchor_idx, reached, ref_pos, ref_t, stuck, evade_key, evade_side)
    return StepResult(cmd_xy, cmd_vw, code, anchor, new_state, f_att, f_rep, f_esc, f_static,
                      threat_robot, want_replan, safety_changed)


# --------------------------------------------------------------------------- the stateful wrapper


@dataclass(frozen=True)
class StepOutput:
    """What `Controller.step` returns for the robots it was given (in the order of ``ids``).

    Attributes
    ----------
    ids : list of str
    cmd_xy : ndarray (N, 2)   world velocity command [m/s] (holonomic robots)
    cmd_vw : ndarray (N, 2)   (v [m/s], w [rad/s]) (differential-drive robots)
    state : list of str       each in `STATES`
    anchor_index : ndarray (N,) int  current anchor, index into the robot's path (`Controller.path`)
    anchor : ndarray (N, 2)   current anchor [m]
    replan : list of str      robots whose path the controller replaced this step (stuck: predictive
        mode, or any mode with anchors with the safety layer on); their new path is
        `Controller.path`. The node republishes it.
    f_att, f_rep, f_escape, f_static : ndarray (N, 2)  force terms (diagnostics)
    threat : ndarray (N,) bool  predictive evasion active
    safety_changed : ndarray (N,) bool  the safety layer changed the command this step
    """

    ids: list[str]
    cmd_xy: np.ndarray
    cmd_vw: np.ndarray
    state: list[str]
    anchor_index: np.ndarray
    anchor: np.ndarray
    replan: list[str]
    f_att: np.ndarray
    f_rep: np.ndarray
    f_escape: np.ndarray
    f_static: np.ndarray
    threat: np.ndarray
    safety_changed: np.ndarray


class Controller:
    """Stateful wrapper around `step`: per-robot paths, anchors and progress between ticks.

    Used by the simulator and the Zenoh controller node alike. Robots live in
    slots of preallocated arrays, so a tick over thousands of robots costs a
    few gathers and scatters, not a Python loop per robot.

    Parameters
    ----------
    params : ControllerParams
    grid : OccupancyGrid, optional
        The static map: its distance field repels robots from walls, and the
        predictive mode (with the safety layer on: every mode with anchors,
        `planning.parked`) replans on it (via `planning.guidance`) when a robot
        is stuck. Without a grid there are no walls and no replanning.
    cull : bool, optional
        Passed to `step` (spatial-hash culling of far pairs; default automatic).
    max_replans : int, optional
        Most replans per `step` (None: no limit). A robot over the limit is not
        recorded as stuck, so it asks again at the next step: many robots stuck
        at once are replanned a few per tick, never all in one (the node's bound).

    Notes
    -----
    Replanning is done here, not by the caller: the wrapper has the grid and
    the goal (the last waypoint), adds the footprints of slow obstacles near
    the stuck robot as temporary blocked discs, and replaces the path; robots
    so replanned are listed in `StepOutput.replan` so the node can republish
    their path. If that plan fails, the old path is kept and the robot stays
    "stuck"; if even the bare map has no path, the robot is "failed".

    Examples
    --------
    >>> c = Controller(ControllerParams(mode="guided"))
    >>> c.set_robot("r1", radius=0.2, max_speed=0.5)
    >>> c.set_path("r1", np.array([[0.0, 0.0], [5.0, 0.0]]))
    >>> out = c.step(0.0, {"r1": np.array([0.0, 0.0, 0.0, 0.0, 0.0])}, Tracks.empty(), 0.05)
    >>> out.state, out.cmd_xy.round(3).tolist()
    (['navigating'], [[0.05, 0.0]])
    """

    def __init__(self, params: ControllerParams, grid: OccupancyGrid | None = None, *,
                 cull: bool | None = None, max_replans: int | None = None) -> None:
        self.params = params
        self.cull = cull
        self.max_replans = max_replans
        self._replan_last = -1
        self._default_mode = MODES.index(params.mode)
        self.grid = grid
        self.field = static_field(grid) if grid is not None else None
        self._slot: dict[str, int] = {}
        self._free: list[int] = []
        self._slots_version = 0
        self._last_ids: list[str] = []
        self._last_idx = np.zeros(0, np.int64)
        self._last_version = -1
        self._cap = 0
        self._k = 1
        self._alloc(8)

    def _alloc(self, cap: int) -> None:
        old = self._cap
        def grow(a: np.ndarray | None, fill, shape=(), dtype=float):
            new = np.full((cap, *shape), fill, dtype=dtype)
            if a is not None and old:
                new[:old] = a[:old]
            return new
        g = lambda name: getattr(self, name, None)  # noqa: E731
        self._radius = grow(g("_radius"), 0.2)
        self._vmax = grow(g("_vmax"), 0.5)
        self._diff = grow(g("_diff"), False, dtype=bool)
        self._key = grow(g("_key"), -1, dtype=np.int64)
        self._group = grow(g("_group"), 0, dtype=np.int64)
        self._mode = grow(g("_mode"), -1, dtype=np.int64)
        self._nwp = grow(g("_nwp"), 0, dtype=np.int64)
        self._failed = grow(g("_failed"), False, dtype=bool)
        self._anchor = grow(g("_anchor"), 0, dtype=np.int64)
        self._reached = grow(g("_reached"), False, dtype=bool)
        self._ref_pos = grow(g("_ref_pos"), np.nan, (2,))
        self._ref_t = grow(g("_ref_t"), 0.0)
        self._stuck = grow(g("_stuck"), False, dtype=bool)
        self._ekey = grow(g("_ekey"), -1, dtype=np.int64)
        self._eside = grow(g("_eside"), 0, dtype=np.int8)
        self._wp = grow(g("_wp"), 0.0, (self._k, 2))
        self._rem = grow(g("_rem"), 0.0, (self._k,))
        self._free.extend(range(cap - 1, old - 1, -1))
        self._cap = cap

    def _widen(self, k: int) -> None:
        wp = np.zeros((self._cap, k, 2))
        rem = np.zeros((self._cap, k))
        wp[:, : self._k] = self._wp
        wp[:, self._k:] = self._wp[:, -1:]
        rem[:, : self._k] = self._rem
        self._wp, self._rem, self._k = wp, rem, k

    # -- robots and paths ------------------------------------------------------------
    def set_robot(self, robot_id: str, *, radius: float, max_speed: float,
                  kinematics: str = "holonomic", group: int = 0, mode: str | None = None) -> None:
        """Add or update a robot: disc ``radius`` [m], ``max_speed`` [m/s], "holonomic" or "diff-drive".

        ``group`` separates independent worlds simulated in one batch: robots
        and tracks of different groups never interact (default 0 for all).
        ``mode`` overrides ``params.mode`` for this robot (default: none).
        """
        if mode is not None and mode not in MODES:
            raise InvalidRequest(f"controller mode {mode!r} is not one of {', '.join(MODES)}")
        if kinematics not in ("holonomic", "diff-drive"):
            raise InvalidRequest(f"kinematics {kinematics!r} is not 'holonomic' or 'diff-drive'")
        if not (radius > 0 and math.isfinite(radius)):
            raise InvalidRequest(f"radius must be > 0 m, got {radius!r}")
        if not (max_speed > 0 and math.isfinite(max_speed)):
            raise InvalidRequest(f"max_speed must be > 0 m/s, got {max_speed!r}")
        k = self._slot.get(robot_id)
        if k is None:
            if not self._free:
                self._alloc(2 * self._cap)
            k = self._free.pop()
            self._slot[robot_id] = k
            self._slots_version += 1
            self._key[k] = hash(("robot", robot_id))
            self._nwp[k] = 0
            self._failed[k] = False
            self._reset(k)
        self._radius[k], self._vmax[k] = float(radius), float(max_speed)
        self._diff[k] = kinematics == "diff-drive"
        self._group[k] = int(group)
        self._mode[k] = -1 if mode is None else MODES.index(mode)

    def remove_robot(self, robot_id: str) -> None:
        k = self._slot.pop(robot_id, None)
        if k is not None:
            self._free.append(k)
            self._slots_version += 1

    @property
    def robot_ids(self) -> list[str]:
        return list(self._slot)

    def _reset(self, k: int) -> None:
        self._anchor[k] = 0
        self._reached[k] = False
        self._ref_pos[k] = np.nan
        self._stuck[k] = False
        self._ekey[k] = -1
        self._eside[k] = 0

    def set_path(self, robot_id: str, waypoints: np.ndarray) -> None:
        """Give a robot its pruned path (K, 2) [m], start..goal; cheap (no planning here).

        The first waypoint is taken as where the robot stood when the path was
        planned, so the first anchor is the second waypoint. An empty (0, 2)
        path marks the robot "failed" (its goal could not be planned).
        """
        k = self._robot(robot_id)
        wp = np.asarray(waypoints, float).reshape(-1, 2)
        if not np.isfinite(wp).all():
            raise InvalidRequest(f"path of robot {robot_id!r} has non-finite waypoints")
        if len(wp) > self._k:
            self._widen(len(wp))
        self._nwp[k] = len(wp)
        self._failed[k] = len(wp) == 0
        self._reset(k)
        # The first waypoint is where the robot stood when it was planned: aim at the second.
        self._anchor[k] = min(1, max(len(wp) - 1, 0))
        if len(wp):
            self._wp[k, : len(wp)] = wp
            self._wp[k, len(wp):] = wp[-1]
            seg = np.hypot(*np.diff(wp, axis=0).T) if len(wp) > 1 else np.zeros(0)
            self._rem[k] = 0.0
            self._rem[k, : len(wp)] = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])

    def clear_path(self, robot_id: str) -> None:
        """Forget a robot's path: it idles with a zero command."""
        k = self._robot(robot_id)
        self._nwp[k] = 0
        self._failed[k] = False
        self._reset(k)

    def path(self, robot_id: str) -> np.ndarray:
        """The robot's current path (K, 2) [m] (after any replanning)."""
        k = self._robot(robot_id)
        return self._wp[k, : self._nwp[k]].copy()

    def _robot(self, robot_id: str) -> int:
        try:
            return self._slot[robot_id]
        except KeyError:
            raise InvalidRequest(f"unknown robot {robot_id!r}") from None

    # -- the tick ------------------------------------------------------------------------
    def step(self, t: float, poses: dict[str, np.ndarray], tracks: Tracks, dt: float) -> StepOutput:
        """Commands for the robots in ``poses`` (id -> [x, y, yaw, vx, vy], world m, rad, m/s).

        Robots without a pose this tick are skipped (and are no obstacle to the
        others); unknown ids raise `InvalidRequest`. ``dt`` [s] is the time to
        the next tick.
        """
        ids = list(poses)
        if ids == self._last_ids and self._slots_version == self._last_version:
            idx = self._last_idx  # the node sends the same robots in the same order tick after tick
        else:
            try:
                idx = np.fromiter((self._slot[k] for k in ids), np.int64, len(ids))
            except KeyError:
                bad = next(k for k in ids if k not in self._slot)
                raise InvalidRequest(f"pose for unknown robot {bad!r}") from None
            self._last_ids, self._last_idx, self._last_version = ids, idx, self._slots_version
        n = len(ids)
        P = np.asarray(list(poses.values()), float).reshape(n, 5) if n else np.zeros((0, 5))
        fresh = np.isnan(self._ref_pos[idx, 0])
        if fresh.any():
            self._ref_pos[idx[fresh]] = P[fresh, :2]
            self._ref_t[idx[fresh]] = t
        batch = RobotBatch(
            pos=P[:, :2], vel=P[:, 3:5], yaw=P[:, 2], radius=self._radius[idx], max_speed=self._vmax[idx],
            diff_drive=self._diff[idx], waypoints=self._wp[idx], n_waypoints=self._nwp[idx],
            remaining=self._rem[idx], failed=self._failed[idx], key=self._key[idx], group=self._group[idx],
            mode=np.where(self._mode[idx] < 0, self._default_mode, self._mode[idx]),
        )
        state = ControllerState(self._anchor[idx], self._reached[idx], self._ref_pos[idx], self._ref_t[idx],
                                self._stuck[idx], self._ekey[idx], self._eside[idx])
        res = step(self.params, batch, state, tracks, t=t, dt=dt, field=self.field, cull=self.cull)
        s = res.state
        self._anchor[idx] = s.anchor_index
        self._reached[idx] = s.reached
        self._ref_pos[idx] = s.ref_pos
        self._ref_t[idx] = s.ref_t
        self._stuck[idx] = s.stuck
        self._ekey[idx] = s.evade_key
        self._eside[idx] = s.evade_side
        replanned: list[str] = []
        codes = res.state_code
        anchor_index, anchor = s.anchor_index, res.anchor
        if res.want_replan.any():
            codes, anchor_index, anchor = codes.copy(), anchor_index.copy(), anchor.copy()
            asking = np.flatnonzero(res.want_replan)
            limit = self.max_replans
            if limit is not None and len(asking) > limit:  # round robin over slots: nobody starves
                slots = idx[asking]
                asking = asking[np.lexsort((slots, slots <= self._replan_last))]
                self._replan_last = int(idx[asking[limit - 1]])
            for n_asked, q in enumerate(asking):
                if limit is not None and n_asked >= limit:
                    self._stuck[idx[q]] = False  # not recorded as stuck: it asks again at the next step
                    continue
                if self._replan(ids[q], q, idx, P, tracks, t):
                    replanned.append(ids[q])
                    codes[q] = _NAV
                    anchor_index[q] = 0
                    anchor[q] = self._wp[idx[q], 0]
                elif self._failed[idx[q]]:
                    codes[q] = _FAILED
        return StepOutput(ids, res.cmd_xy, res.cmd_vw, [STATES[c] for c in codes], anchor_index, anchor,
                          replanned, res.f_att, res.f_rep, res.f_escape, res.f_static, res.threat,
                          res.safety_changed)

    def _replan(self, rid: str, q: int, idx: np.ndarray, P: np.ndarray, tracks: Tracks, t: float) -> bool:
        from planning.guidance import plan_waypoints

        if self.grid is None:
            return False
        k = idx[q]
        here = P[q, :2]
        goal = self._wp[k, self._nwp[k] - 1].copy()
        same = self._group[idx] == self._group[k]
        same[q] = False
        tg = tracks.group if tracks.group is not None else np.zeros(len(tracks), np.int64)
        tsel = tg == self._group[k]
        opos = np.concatenate([tracks.pos[tsel], P[same, :2]])
        ovel = np.concatenate([tracks.vel[tsel], P[same, 3:5]])
        orad = np.concatenate([tracks.radius[tsel], self._radius[idx[same]]])
        p = self.params
        near = (_norm(opos - here) < p.replan_radius) & (_norm(ovel) < p.replan_speed)
        discs = np.column_stack([opos[near], orad[near]]) if near.any() else None
        r = float(self._radius[k])
        wp = plan_waypoints(self.grid, here, goal, robot_radius=r + p.path_clearance, blocked_extra=discs)
        if not wp.ok:
            wp = plan_waypoints(self.grid, here, goal, robot_radius=r, blocked_extra=discs)
        if not wp.ok:
            bare = plan_waypoints(self.grid, here, goal, robot_radius=r)
            if not bare.ok and bare.status == "NO_VALID_PATH":
                self._failed[k] = True
            log.info("robot %s stuck: replanning around %d obstacles failed (%s)",
                     rid, int(near.sum()), wp.status)
            return False
        self.set_path(rid, wp.waypoints)
        self._ref_pos[k] = here
        self._ref_t[k] = t
        return True

    def reset(self) -> None:
        """Forget every robot's progress (paths are kept)."""
        for k in self._slot.values():
            self._reset(k)
