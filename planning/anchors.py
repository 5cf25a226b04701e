"""Which pruned waypoint a robot is heading for: the rule that advances the attraction anchor.

The seed paper's guided method uses the pruned A* waypoints as successive
attraction anchors (section 3.2, eq. 1-2 with q_a the current anchor): a robot
aims at one waypoint until it comes within the switch radius of it, then at the
next. This module holds that one rule, over N robots at once, so that the
controller's step and anything that shows the anchor (the live view) agree.

Frames and units: world frame, metres (docs/architecture.md section 2).
"""

from __future__ import annotations

import numpy as np

__all__ = ["advance_anchors", "first_anchor"]


def first_anchor(n_waypoints: int) -> int:
    """Index of the first anchor of a new path of ``n_waypoints`` points.

    The first waypoint is where the robot stood when the path was planned, so
    the robot aims at the second one (or at the only one).

    >>> first_anchor(5), first_anchor(1), first_anchor(0)
    (1, 0, 0)
    """
    return min(1, max(int(n_waypoints) - 1, 0))


def advance_anchors(waypoints: np.ndarray, n_waypoints: np.ndarray, pos: np.ndarray, index: np.ndarray, *,
                    switch_radius: float, follow: np.ndarray | bool = True) -> np.ndarray:
    """Advance each robot's anchor past every waypoint it is already within ``switch_radius`` of.

    Parameters
    ----------
    waypoints : ndarray of shape (N, K, 2)
        Each robot's pruned path [m], padded beyond its length (any values).
    n_waypoints : ndarray of shape (N,) and dtype int
        Length of each path; 0 for a robot without a path.
    pos : ndarray of shape (N, 2)
        Robot positions [m].
    index : ndarray of shape (N,) and dtype int
        Current anchor indices (clipped to the path here).
    switch_radius : float
        The anchor advances while the robot is closer than this to it [m]
        (`planning.controller.ControllerParams.switch_radius`).
    follow : bool or ndarray of shape (N,) of bool
        Robots that follow the waypoints; the others (mode ``apf``) aim at the
        last waypoint, their goal.

    Returns
    -------
    ndarray of shape (N,) and dtype int64
        The new anchor indices, never beyond the last waypoint; an index only
        moves forward, several waypoints in one call when they are all within
        the radius.

    Examples
    --------
    >>> wp = np.array([[[0.0, 0.0], [1.0, 0.0], [1.2, 0.0], [5.0, 0.0]]])
    >>> advance_anchors(wp, np.array([4]), np.array([[0.9, 0.0]]), np.array([1]), switch_radius=0.5).tolist()
    [3]
    >>> advance_anchors(wp, np.array([4]), np.array([[0.0, 0.0]]), np.array([1]), switch_radius=0.5,
    ...                 follow=False).tolist()
    [3]
    """
    n = len(pos)
    nwp = np.asarray(n_waypoints, np.int64).reshape(n)
    last = np.maximum(nwp - 1, 0)
    idx = np.minimum(np.asarray(index, np.int64).reshape(n).copy(), last)
    goal_only = ~np.broadcast_to(np.asarray(follow, bool), (n,))
    if n == 0:
        return idx
    has_path = nwp > 0
    rows = np.arange(n)
    if not goal_only.all():
        for _ in range(waypoints.shape[1]):
            d = waypoints[rows, idx] - pos
            adv = has_path & (idx < last) & (np.hypot(d[:, 0], d[:, 1]) < switch_radius) & ~goal_only
            if not adv.any():
                break
            idx = idx + adv
    return np.where(goal_only, last, idx)
