"""Robots blocked by a parked robot: when to replan around it (issue 9's last deadlock).

A robot that has reached its goal stands still there (its command is 0; the safety layer moves it only
when its zero command is unsafe). The A* paths of the others hug the racks at ``path_clearance`` while
goals lie 0.35 m off them, so a parked robot often sits across another robot's path with too little room
between it and the rack to pass on that side. The passer's attraction then points through the parked
robot; the safety layer (ORCA, `planning.safety`) takes away the component towards it, and what is
left, along the parked robot's disc, is balanced by the wall's half-plane on one side and points back
away from the anchor on the other: a local minimum at a 1 cm gap, which no mode command leaves.

The way out is the planner's: a robot that has made no progress for ``ControllerParams.parked_time``
while touching (within ``parked_gap``) a robot that is not navigating (reached, idle or failed) asks
for a new path with the slow robots near it as blocked discs (`planning.controller.Controller._replan`,
the predictive mode's replanning, now in every mode with anchors while the safety layer is on).
"""

from __future__ import annotations

import numpy as np

from planning.control.fused import parked_kernel


def blocked_by_parked(pos: np.ndarray, rad: np.ndarray, active: np.ndarray, ii: np.ndarray, jj: np.ndarray,
                      owner: np.ndarray, gap: float) -> np.ndarray:
    """Which robots touch a parked robot.

    Parameters
    ----------
    pos : ndarray (N, 2)
        Robot positions [m] (world frame).
    rad : ndarray (N,)
        Radii [m].
    active : ndarray (N,) bool
        Navigating robots (a path, goal not reached, not failed); the others are parked.
    ii, jj : ndarray (K,) int
        Candidate pairs: robot ii[k] and obstacle jj[k] (the step's spatial-hash pairs).
    owner : ndarray (M + N,) int
        The robot each obstacle is (-1 for tracks).
    gap : float
        Largest gap [m] between the discs that counts as touching.

    Returns
    -------
    ndarray (N,) bool
        Active robots whose disc lies within ``gap`` of a parked robot's disc.

    >>> pos = np.array([[0.0, 0.0], [0.45, 0.0], [3.0, 0.0]])
    >>> blocked_by_parked(pos, np.full(3, 0.2), np.array([True, False, True]), np.array([0, 2]),
    ...                   np.array([1, 0]), np.array([0, 1, 2]), 0.1).tolist()
    [True, False, False]
    """
    # one compiled loop (`planning.control.fused.parked_kernel`), which the step's progress stage calls
    f64, i64 = np.float64, np.int64
    return parked_kernel(np.ascontiguousarray(pos, f64), np.ascontiguousarray(rad, f64),
                         np.ascontiguousarray(active, np.bool_), np.ascontiguousarray(ii, i64),
                         np.ascontiguousarray(jj, i64), np.ascontiguousarray(owner, i64), float(gap))
