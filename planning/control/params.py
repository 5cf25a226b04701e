"""The controller's parameters (`ControllerParams`): every gain, range and limit, with its default, unit
and reason.

Checked once when built (`InvalidRequest` names the bad key); the control law reads them and never
changes them. Modes are names in `planning.control.modes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from planning.control.modes import mode_code
from planning.errors import InvalidRequest
from planning.vocabulary import Mode

__all__ = ["ControllerParams"]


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
        One of `planning.control.modes.MODES` (`register_mode` adds more). Default "elliptic" (the
        seed paper's method).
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
    sightline : bool
        With the safety layer on and a static map: a robot whose straight line to its anchor is blocked
        (pushed back behind a rack end after its anchor had advanced round it) aims at the first point in
        sight back along its path instead (`planning.control.sightline`, docs/crowd.md). Default True:
        60 robots, 30 min on the bundled warehouse without coordination, see docs/crowd.md.
    sightline_clearance : float
        ... blocked: the line comes closer than this [m] to a blocked cell. Default 0.05 (the safety
        layer's wall gap): a line grazing a rack corner the disc can still slide round stays in sight.
    give_way : bool
        With the safety layer on: a robot that is pushing another robot backwards (the other moving away
        from it while its attraction points back, within ``give_way_gap``) turns the part of its command
        towards it to its right: it passes instead of pushing (`planning.control.giveway`, docs/crowd.md).
        Default False: without coordination it cut the 30 s stalls of seed 2 (6 -> 2 robots, 30 min, 60
        robots, bundled warehouse) but not seed 1's (1 -> 5); with coordination it added stalls (seed 1:
        4 -> 11 robots; narrow map 14 on main -> 23).
    give_way_gap : float
        ... within this gap [m] between the discs. Default 0.3: the layer's pushes run at gaps of 0.05-0.1 m.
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
    track_goal_tolerance : float
        With the safety layer on: a robot inside a moving obstacle's repulsive range (eq. 5-7) whose force
        no longer points towards its goal (held or pushed off it) has reached its goal within this
        distance [m] (`planning.control.arrival`, docs/obstacles.md). Default 0.25 (Nav2's xy goal
        tolerance): walkers' far-reaching ranges held robots 0.11-0.25 m off goals in or beside their
        lanes, then drove them off, for 30-67 s. At most ``goal_tolerance``: off.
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
    safety_track_turns : bool
        Safety layer: a track heading at a wall is also guarded against
        its return after turning round before the wall
        (`planning.track_turns`: an image track walking back along its
        line, paired with the robots it has passed). Default False: over the
        twelve walker runs it removed no contact of its own (main's have no
        lane-end scene), and cost 0.7 % of tasks/min and more robots with a
        30 s window with coordination (docs/obstacles.md, laneend2).
    safety_pair_responsibility : bool
        Safety layer: the robot-robot contact rule by role
        (`planning.safety_lines.contact_bound`, Responsibility-Sensitive Safety's responsibility and
        safe distance): of two robots driving the same way the one behind takes the whole closing and
        the one ahead may stop. Default False: it removed the narrow s3 walker run's chain contacts but
        cost the corridor and doors one-shots 13-14 % of their makespan and held a robot fleeing a
        walker behind another (docs/obstacles.md, chain).
    """

    mode: str = Mode.ELLIPTIC.value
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
    sightline: bool = True
    sightline_clearance: float = 0.05
    give_way: bool = False
    give_way_gap: float = 0.3
    rho_min: float = 0.02
    eta_static: float = 0.01
    rho0_static: float = 0.3
    path_clearance: float = 0.1
    switch_radius: float = 0.5
    goal_tolerance: float = 0.1
    track_goal_tolerance: float = 0.25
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
    safety_track_turns: bool = False
    safety_pair_responsibility: bool = False

    def __post_init__(self) -> None:
        mode_code(self.mode)  # InvalidRequest naming an unknown mode and the known ones
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("mode", "replan", "safety", "sightline", "give_way", "safety_track_turns",
                          "safety_pair_responsibility"):
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InvalidRequest(f"controller parameter {f.name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and f.name in _POSITIVE):
                op = ">" if f.name in _POSITIVE else ">="
                raise InvalidRequest(f"controller parameter {f.name} must be {op} 0, got {v!r}")
        for name in ("replan", "safety", "sightline", "give_way", "safety_track_turns",
                     "safety_pair_responsibility"):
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
