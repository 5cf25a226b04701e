"""Global guidance for the local controller: a named global planner's path as world waypoints.

The simulator, the Zenoh controller node, the HTTP service and the
controller's own replanning (predictive mode) all get their anchors here, so
a simulated robot and a live one follow the same waypoints. The planner is
looked up by name in `planning.planners` ("astar" by default: A* with the
paper's line-of-sight pruning). `plan_with_clearance` is the one rule by
which a robot's path is planned: with the controller's path clearance added
to its radius, else (no path that wide) with the bare radius.
"""

from __future__ import annotations

import numpy as np

from planning.grid import OccupancyGrid
from planning.planners import DEFAULT_PLANNER, get_planner
from planning.waypoints import WaypointPlan, segment_clear

__all__ = ["WaypointPlan", "plan_waypoints", "plan_with_clearance", "segment_clear"]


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
    planner: str | None = None,
) -> WaypointPlan:
    """Plan with the global planner ``planner`` and return world waypoints.

    Parameters
    ----------
    grid : OccupancyGrid
        The static map.
    start_xy, goal_xy : tuple of float
        World (x, y) [m] of the robot and its goal.
    robot_radius : float
        Robot radius [m]; the grid is inflated by it (docs/architecture.md section 2).
    allow_unknown : bool
        Treat unknown cells as free.
    blocked_extra : ndarray of shape (B, 3), optional
        Extra temporary obstacles as discs (x [m], y [m], radius [m]): every
        cell whose square meets a disc is blocked for this plan only (the
        predictive controller's replanning around a blocked stretch).
    planner : str, optional
        A registered planner's name (`planning.planners.planner_names`);
        default "astar".

    Returns
    -------
    WaypointPlan
        Waypoints from the exact start to the exact goal.

    Raises
    ------
    InvalidRequest
        ``planner`` is not registered (the message names the known ones).

    Notes
    -----
    With "astar" the A* cell path is pruned by line of sight (docs/architecture.md section 3)
    and its cell centres are converted with ``grid.cells_to_world``; the exact
    start and goal replace the end cells' centres where the legs stay clear
    (`planning.waypoints.waypoints_from_cells`).

    Examples
    --------
    >>> g = OccupancyGrid(np.zeros((5, 10), bool), resolution=0.5)
    >>> wp = plan_waypoints(g, (0.3, 0.3), (4.6, 2.2), robot_radius=0.0)
    >>> wp.status, wp.waypoints.tolist()
    ('OK', [[0.3, 0.3], [4.6, 2.2]])
    """
    impl = get_planner(planner or DEFAULT_PLANNER)
    g = _with_extra(grid, blocked_extra)
    start = np.asarray(start_xy, float).reshape(2)
    goal = np.asarray(goal_xy, float).reshape(2)
    return impl.plan(g, (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1])),
                     robot_radius=robot_radius, allow_unknown=allow_unknown)


def plan_with_clearance(
    grid: OccupancyGrid,
    start_xy,
    goal_xy,
    *,
    radius: float,
    clearance: float,
    planner: str | None = None,
    allow_unknown: bool = False,
    blocked_extra: np.ndarray | None = None,
) -> WaypointPlan:
    """A robot's path: planned with ``clearance`` [m] added to ``radius`` [m], else with the bare radius.

    The controller keeps ``ControllerParams.path_clearance`` between the path
    and the walls so that the wall repulsion does not fight the path; where no
    path is that wide (a narrow door) the robot still gets one at its bare
    radius. The simulator, the live runner, the controller node and the
    controller's replanning all plan through this function.

    Parameters
    ----------
    grid : OccupancyGrid
        The static map.
    start_xy, goal_xy : tuple of float
        World (x, y) [m].
    radius : float
        Robot radius [m].
    clearance : float
        Extra margin [m] tried first (>= 0; 0 plans once).
    planner : str, optional
        A registered planner's name; default "astar".
    allow_unknown : bool
        Treat unknown cells as free.
    blocked_extra : ndarray of shape (B, 3), optional
        Temporary obstacle discs, as for `plan_waypoints`.

    Returns
    -------
    WaypointPlan
        The wide plan when it succeeds, else the bare-radius one (its status
        says why it failed when both do).

    Examples
    --------
    A one-cell door (cells of 1 m): no path for a 0.6 m robot with 0.5 m of
    clearance, one at its bare radius:

    >>> occ = np.zeros((3, 5), bool); occ[[0, 2], 2] = True
    >>> g = OccupancyGrid(occ)
    >>> plan_waypoints(g, (0.5, 1.5), (4.5, 1.5), robot_radius=1.1).status
    'NO_VALID_PATH'
    >>> plan_with_clearance(g, (0.5, 1.5), (4.5, 1.5), radius=0.6, clearance=0.5).status
    'OK'
    """
    kw = dict(planner=planner, allow_unknown=allow_unknown, blocked_extra=blocked_extra)
    wp = plan_waypoints(grid, start_xy, goal_xy, robot_radius=radius + clearance, **kw)
    if not wp.ok and clearance > 0:
        wp = plan_waypoints(grid, start_xy, goal_xy, robot_radius=radius, **kw)
    return wp
