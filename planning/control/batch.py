"""The arrays one control step takes and gives: moving-obstacle `Tracks`, the `RobotBatch` of robots, the
`StepResult`.

World frame, metres, m/s, radians, seconds; N robots, M tracks, paths padded to K waypoints.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import chain

import numpy as np

from planning.control.state import ControllerState, slot

__all__ = ["RobotBatch", "StepResult", "Tracks", "rows_array"]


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
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), [])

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
    obstacle_only : ndarray (N,) bool, optional  rows that are only obstacles to the others (other workers'
        robots, a worker's resting ones: `planning.control.controller.Controller.set_obstacle_robots`): the
        step takes their position, velocity and radius into the other rows' obstacles and safety constraints
        (reciprocally, as a robot's) and no answer of their own: they look for no pairs and get no safety
        program; from `planning.control.pipeline.OWN_ROWS_MIN` of them on no anchors, forces, command,
        actuation or progress either (zero command, their carried state passes through) (None: none)
    pose_age : ndarray (N,), optional  how long before the command acts [s] the pose was taken: its age at
        the tick plus the command's expected delivery (the Zenoh node measures it; None: 0, the simulator).
        The safety layer's wall rule budgets it (`planning.safety.wall_speed`); measured each tick, not stored

    The fields declared with `planning.control.state.slot` are what `planning.control.slots.RobotSlots`
    stores per robot between ticks (its ``mode`` column holds -1 for "params.mode").
    """

    pos: np.ndarray
    vel: np.ndarray
    yaw: np.ndarray
    radius: np.ndarray = slot(0.2)
    max_speed: np.ndarray = slot(0.5)
    diff_drive: np.ndarray = slot(False, bool)
    waypoints: np.ndarray = slot(0.0, float, ("K", 2))
    n_waypoints: np.ndarray = slot(0, np.int64)
    remaining: np.ndarray = slot(0.0, float, ("K",))
    failed: np.ndarray = slot(False, bool)
    key: np.ndarray = slot(-1, np.int64)
    group: np.ndarray | None = slot(0, np.int64, default=None)
    mode: np.ndarray | None = slot(-1, np.int64, default=None)
    obstacle_only: np.ndarray | None = slot(False, bool, default=None)
    pose_age: np.ndarray | None = None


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


@functools.lru_cache(maxsize=16)
def _packer(count: int) -> struct.Struct:
    return struct.Struct(f"={count}d")


def rows_array(rows: Iterable[Sequence[float]], width: int) -> np.ndarray:
    """Rows of ``width`` numbers each (lists, tuples or 1-d arrays of one pose, one robot: any unit) as one
    float64 array (N, width): exactly ``np.asarray(list(rows), float).reshape(N, width)``.

    The Zenoh node's and the controller's per-tick conversion of N robots' rows: numpy converts a list of
    lists element by element (191 us for 506 rows of 5); packing the flattened numbers into the array's
    buffer in one C call takes about half of that (97 us; docs/sharding.md "Where a worker's time goes").
    Anything else (rows that are arrays, a row of another length, a number that is not a float) goes
    numpy's way, and raises as numpy does.
    """
    rows = rows if isinstance(rows, list) else list(rows)
    n = len(rows)
    if n and type(rows[0]) in (list, tuple) and set(map(len, rows)) == {width}:  # arrays: numpy's way
        out = np.empty((n, width), np.float64)
        try:
            _packer(n * width).pack_into(out, 0, *chain.from_iterable(rows))
            return out
        except (struct.error, TypeError):
            pass
    return np.asarray(rows, float).reshape(n, width)
