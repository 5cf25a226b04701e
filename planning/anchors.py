"""Which pruned waypoint a robot is heading for: the rule that advances the attraction anchor.

The seed paper's guided method uses the pruned A* waypoints as successive
attraction anchors (section 3.2, eq. 1-2 with q_a the current anchor): a robot
aims at one waypoint until it comes within the switch radius of it, then at the
next. This module holds that one rule, compiled (`anchor_after`, one robot), so
that the controller's step (`planning.control.fused.anchors_kernel`) and
anything that shows the anchor (the live view, `advance_anchors` over N robots)
agree bit for bit.

Frames and units: world frame, metres (docs/architecture.md section 2).

`anchor_after` is compiled into `planning.control.fused.anchors_kernel`, and numba's on-disk cache
(``cache=True``) keys that kernel on fused.py's own source stamp only. After editing this rule, touch
``planning/control/fused.py`` (or delete its ``__pycache__/fused.*.nb[ic]``), or a cached kernel keeps
running the old rule.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["advance_anchors", "anchor_after", "first_anchor"]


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
    return _advance_kernel(np.ascontiguousarray(waypoints, np.float64),
                           np.ascontiguousarray(np.asarray(n_waypoints).reshape(n), np.int64),
                           np.ascontiguousarray(pos, np.float64).reshape(n, 2),
                           np.ascontiguousarray(np.asarray(index).reshape(n), np.int64),
                           np.ascontiguousarray(np.broadcast_to(np.asarray(follow, bool), (n,))),
                           float(switch_radius))


@numba.njit(cache=True, nogil=True, inline="always")
def anchor_after(wp, nwp, pos, index, follow, switch_radius, i):  # pragma: no cover - compiled
    """Robot ``i``'s anchor index after the advance: ``index[i]`` clipped to its last waypoint, then past
    every waypoint of ``wp[i]`` (N, K, 2) [m] it is closer than ``switch_radius`` [m] to (``pos[i]`` [m]),
    never beyond the last (``nwp[i] - 1``; 0 without a path); the last when not ``follow[i]``. The one
    anchor rule (`advance_anchors`, `planning.control.fused.anchors_kernel`)."""
    last = max(nwp[i] - 1, 0)
    idx = min(index[i], last)
    if not follow[i]:
        return last
    while nwp[i] > 0 and idx < last and np.hypot(wp[i, idx, 0] - pos[i, 0], wp[i, idx, 1] - pos[i, 1]) \
            < switch_radius:
        idx += 1
    return idx


@numba.njit(cache=True, nogil=True)
def _advance_kernel(wp, nwp, pos, index, follow, switch_radius):  # pragma: no cover - compiled
    """`anchor_after` of every robot: the (N,) int64 anchor indices."""
    n = pos.shape[0]
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = anchor_after(wp, nwp, pos, index, follow, switch_radius, i)
    return out
