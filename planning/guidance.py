"""Global guidance for the local controller: a pruned A* path as world waypoints.

The simulator, the Zenoh controller node and the controller's own replanning
(predictive mode) all get their anchors here, so a simulated robot and a live
one follow the same waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.astar import plan
from planning.grid import OccupancyGrid
from planning.prune import prune

__all__ = ["WaypointPlan", "plan_waypoints", "segment_clear"]


@dataclass(frozen=True)
class WaypointPlan:
    """Outcome of `plan_waypoints`.

    Attributes
    ----------
    status : str
        "OK" or an error code of DESIGN section 4 (START_OCCUPIED, NO_VALID_PATH, ...).
    detail : str
        Why, when status is not "OK".
    waypoints : ndarray of shape (K, 2)
        World frame [m], start .. goal; shape (0, 2) unless status is "OK".
    length : float
        Length of the waypoint polyline [m].
    """

    status: str
    detail: str = ""
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    length: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "OK"


def segment_clear(grid: OccupancyGrid, a, b, *, robot_radius: float = 0.0, allow_unknown: bool = False,
                  blocked: np.ndarray | None = None) -> bool:
    """True if the world segment a-b [m] stays on free cells of the inflated grid.

    Sampled every quarter cell, both ends included; points off the grid count
    as blocked.

    >>> g = OccupancyGrid(np.zeros((3, 3), bool))
    >>> segment_clear(g, (0.5, 0.5), (2.5, 2.5)), segment_clear(g, (0.5, 0.5), (3.5, 0.5))
    (True, False)
    """
    occ = blocked if blocked is not None else grid.inflated(robot_radius, allow_unknown=allow_unknown)
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    n = max(2, int(np.ceil(np.hypot(*(b - a)) / (0.25 * grid.resolution))) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    cells = grid.world_to_cells(pts)
    ii, jj = cells[:, 0], cells[:, 1]
    inside = (ii >= 0) & (ii < grid.width) & (jj >= 0) & (jj < grid.height)
    if not inside.all():
        return False
    return not bool(occ[jj, ii].any())


def _with_extra(grid: OccupancyGrid, blocked_extra: np.ndarray | None) -> OccupancyGrid:
    if blocked_extra is None or len(blocked_extra) == 0:
        return grid
    discs = np.asarray(blocked_extra, float).reshape(-1, 3)
    occ = grid.occupied.copy()
    jj, ii = np.mgrid[0:grid.height, 0:grid.width]
    cx = grid.origin[0] + (ii + 0.5) * grid.resolution
    cy = grid.origin[1] + (jj + 0.5) * grid.resolution
    half = grid.resolution * 0.5
    for x, y, r in discs:
        # Only the disc's bounding box of cells is touched (a few cells per obstacle).
        i0, j0 = grid.world_to_cell(x - r - half, y - r - half)
        i1, j1 = grid.world_to_cell(x + r + half, y + r + half)
        i0, j0 = max(i0, 0), max(j0, 0)
        i1, j1 = min(i1, grid.width - 1), min(j1, grid.height - 1)
        if i0 > i1 or j0 > j1:
            continue
        sl = (slice(j0, j1 + 1), slice(i0, i1 + 1))
        # A cell is blocked when its square meets the disc.
        dx = np.maximum(np.abs(cx[sl] - x) - half, 0.0)
        dy = np.maximum(np.abs(cy[sl] - y) - half, 0.0)
        occ[sl] |= dx * dx + dy * dy <= r * r
    return OccupancyGrid(occ, resolution=grid.resolution, origin=grid.origin, unknown=grid.unknown)


def plan_waypoints(
    grid: OccupancyGrid,
    start_xy,
    goal_xy,
    *,
    robot_radius: float,
    allow_unknown: bool = False,
    blocked_extra: np.ndarray | None = None,
) -> WaypointPlan:
    """Plan with A* (`planning.plan`, frame="world"), prune, and return world waypoints.

    Parameters
    ----------
    grid : OccupancyGrid
        The static map.
    start_xy, goal_xy : tuple of float
        World (x, y) [m] of the robot and its goal.
    robot_radius : float
        Robot radius [m]; the grid is inflated by it (DESIGN section 2).
    allow_unknown : bool
        Treat unknown cells as free.
    blocked_extra : ndarray of shape (B, 3), optional
        Extra temporary obstacles as discs (x [m], y [m], radius [m]): every
        cell whose square meets a disc is blocked for this plan only (the
        predictive controller's replanning around a blocked stretch).

    Returns
    -------
    WaypointPlan
        Waypoints from the exact start to the exact goal.

    Notes
    -----
    The A* cell path is pruned by line of sight (DESIGN section 3) and its cell
    centres are converted with ``grid.cells_to_world``. The exact start and goal
    are always the first and last waypoints: the start cell centre is dropped
    when the segment from the exact start to the second waypoint is clear on
    the inflated grid (else it stays as a via point), likewise the goal cell
    centre against the exact goal. So every leg is collision-free on the
    inflated grid and the robot is never sent to a cell centre next to its goal.

    Examples
    --------
    >>> g = OccupancyGrid(np.zeros((5, 10), bool), resolution=0.5)
    >>> wp = plan_waypoints(g, (0.3, 0.3), (4.6, 2.2), robot_radius=0.0)
    >>> wp.status, wp.waypoints.tolist()
    ('OK', [[0.3, 0.3], [4.6, 2.2]])
    """
    g = _with_extra(grid, blocked_extra)
    start = np.asarray(start_xy, float).reshape(2)
    goal = np.asarray(goal_xy, float).reshape(2)
    res = plan(g, tuple(start), tuple(goal), frame="world", robot_radius=robot_radius,
               allow_unknown=allow_unknown)
    if not res.ok:
        return WaypointPlan(res.status, res.detail)
    cells = prune(g, res.path, robot_radius, allow_unknown=allow_unknown)
    pts = g.cells_to_world(np.asarray(cells))
    occ = g.inflated(robot_radius, allow_unknown=allow_unknown)

    def clear(a, b) -> bool:
        return segment_clear(g, a, b, blocked=occ)

    if len(pts) == 1:
        wps = [start, goal] if not np.allclose(start, goal) else [start]
        if len(wps) == 2 and not clear(start, goal):
            wps = [start, pts[0], goal]
    else:
        body = list(pts)
        if clear(start, body[1]):
            body[0] = start
        else:
            body.insert(0, start)
        if clear(body[-2], goal):
            body[-1] = goal
        else:
            body.append(goal)
        wps = body
    arr = np.asarray(wps, float).reshape(-1, 2)
    length = float(np.hypot(*np.diff(arr, axis=0).T).sum()) if len(arr) > 1 else 0.0
    return WaypointPlan("OK", "", arr, length)
