"""What a global planner answers: `WaypointPlan`, and how a cell path becomes world waypoints.

Every registered global planner (`planning.planners`) returns a `WaypointPlan`:
world waypoints [m] from the robot's exact start to its exact goal, each leg
clear on the grid inflated by the robot radius. `waypoints_from_cells` turns
a planner's cell-centre polyline into that form (the exact start and goal
replace the end cells' centres where the legs stay clear), so the A* and the
any-angle planner end their paths the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from planning.grid import OccupancyGrid

__all__ = ["WaypointPlan", "segment_clear", "waypoints_from_cells"]


@dataclass(frozen=True)
class WaypointPlan:
    """Outcome of a global planner (`planning.guidance.plan_waypoints`).

    Attributes
    ----------
    status : str
        "OK" or an error code of docs/architecture.md section 4 (START_OCCUPIED, NO_VALID_PATH, ...).
    detail : str
        Why, when status is not "OK".
    waypoints : ndarray of shape (K, 2)
        World frame [m], start .. goal; shape (0, 2) unless status is "OK".
    length : float
        Length of the waypoint polyline [m].
    expansions : int
        Search nodes the planner expanded (0 when it does not count them).
    time_ms : float
        Wall time spent in the planner's search [ms].
    """

    status: str
    detail: str = ""
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    length: float = 0.0
    expansions: int = 0
    time_ms: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the plan has waypoints."""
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
    if a.shape == b.shape == (2,) and np.isfinite(a).all() and np.isfinite(b).all():
        o, res = grid.origin, float(grid.resolution)   # compiled, the same samples and cells
        return bool(_segments_clear(np.ascontiguousarray(occ), float(o[0]), float(o[1]), res,
                                    float(a[0]), float(a[1]), b.reshape(1, 2))[0])
    return _segment_clear_numpy(grid, occ, a, b)


def _segment_clear_numpy(grid: OccupancyGrid, occ: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """`segment_clear` in numpy on the inflated grid ``occ``: the samples, cells and test `_segments_clear`
    compiles (the form for points that are not finite, and the reference of its tests)."""
    n = max(2, int(np.ceil(np.hypot(*(b - a)) / (0.25 * grid.resolution))) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    cells = grid.world_to_cells(pts)
    ii, jj = cells[:, 0], cells[:, 1]
    inside = (ii >= 0) & (ii < grid.width) & (jj >= 0) & (jj < grid.height)
    if not inside.all():
        return False
    return not bool(occ[jj, ii].any())


@numba.njit(cache=True, nogil=True)
def _segments_clear(occ, ox, oy, res, ax, ay, b):  # pragma: no cover - compiled
    """`segment_clear` of the segments from (``ax``, ``ay``) to each of ``b`` (S, 2) [m] on the inflated grid
    ``occ`` (origin (``ox``, ``oy``), cell ``res`` [m]), compiled: `_segment_clear_numpy`'s float operations
    per segment (the samples as `numpy.linspace` spaces them, the cells as `OccupancyGrid.world_to_cells`
    finds them), (S,) bool. Also the kernel of `planning.traffic.passages.segments_clear`."""
    h, w = occ.shape
    out = np.zeros(b.shape[0], np.bool_)
    for k in range(b.shape[0]):
        dx, dy = b[k, 0] - ax, b[k, 1] - ay
        n = max(2, int(math.ceil(math.hypot(dx, dy) / (0.25 * res))) + 1)
        step = 1.0 / (n - 1)
        ok = True
        for q in range(n):
            f = 1.0 if q == n - 1 else q * step + 0.0
            ci = math.floor(((ax + f * dx) - ox) / res)
            cj = math.floor(((ay + f * dy) - oy) / res)
            if not (math.isfinite(ci) and math.isfinite(cj)) or abs(ci) > 2.0**62 or abs(cj) > 2.0**62:
                ok = False
                break
            i, j = int(ci), int(cj)
            if i < 0 or i >= w or j < 0 or j >= h or occ[j, i]:
                ok = False
                break
        out[k] = ok
    return out


def waypoints_from_cells(grid: OccupancyGrid, cells, start_xy, goal_xy, *, robot_radius: float,
                         allow_unknown: bool = False, expansions: int = 0,
                         time_ms: float = 0.0) -> WaypointPlan:
    """World waypoints from the exact start to the exact goal along a cell-centre polyline.

    Parameters
    ----------
    grid : OccupancyGrid
        The map the polyline was planned on.
    cells : sequence of (int, int)
        Cells (i, j) of the polyline's vertices, start cell .. goal cell; every
        segment clear on the inflated grid (as `planning.prune` leaves them).
    start_xy, goal_xy : tuple of float
        World (x, y) [m] of the robot and its goal (inside the end cells).
    robot_radius : float
        Robot radius [m] the grid is inflated by.
    allow_unknown : bool
        Treat unknown cells as free.
    expansions, time_ms : int, float
        Passed through to the result.

    Returns
    -------
    WaypointPlan
        Status "OK". The start cell centre is dropped when the segment from the
        exact start to the second vertex is clear on the inflated grid (else it
        stays as a via point), likewise the goal cell centre against the exact
        goal. So every leg is collision-free on the inflated grid and the robot
        is never sent to a cell centre next to its goal.

    Examples
    --------
    >>> g = OccupancyGrid(np.zeros((2, 4), bool))
    >>> waypoints_from_cells(g, [(0, 0), (3, 1)], (0.2, 0.3), (3.9, 1.5), robot_radius=0.0).waypoints.tolist()
    [[0.2, 0.3], [3.9, 1.5]]
    """
    start = np.asarray(start_xy, float).reshape(2)
    goal = np.asarray(goal_xy, float).reshape(2)
    pts = grid.cells_to_world(np.asarray(cells, np.int64).reshape(-1, 2))
    occ = grid.inflated(robot_radius, allow_unknown=allow_unknown)

    def clear(a, b) -> bool:
        return segment_clear(grid, a, b, blocked=occ)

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
    return WaypointPlan("OK", "", arr, length, expansions, time_ms)
