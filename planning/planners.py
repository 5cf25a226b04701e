"""Global planners behind one seam: the `GlobalPlanner` protocol and the name -> factory registry.

In the manner of Nav2's ``nav2_core::GlobalPlanner``: a planner is anything
with a ``plan(grid, start, goal, *, robot_radius, allow_unknown)`` method that
answers a `planning.waypoints.WaypointPlan` (world waypoints [m] from the
exact start to the exact goal, every leg clear on the grid inflated by
``robot_radius``). Planners are created by name from a registry, which the
simulator, the controller node, the HTTP service and the CLI all use:

- ``"astar"``: `planning.plan` (8-connected A*/JPS, no corner cutting) then the
  paper's greedy line-of-sight pruning (`planning.prune`); the default.
- ``"anyangle"``: the exact shortest cell-centre polyline under the same
  line-of-sight rule (`planning.anyangle`); quadratic in the free cells of the
  start's component, refused (INVALID_REQUEST) beyond
  `planning.anyangle.DEFAULT_MAX_VERTICES` of them.
- anything a package installs under the entry point group
  ``lodestar.planners``: ``name = "module:factory"``, where ``factory()``
  returns a planner. Entry points are read once, at the first lookup.

A planner is called from several threads at once (the service's planning
pool): it must be thread safe. Failures the caller can act on are statuses of
the result (START_OCCUPIED, NO_VALID_PATH, ...); bad arguments raise
`planning.errors.InvalidRequest`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from importlib import metadata
from typing import Protocol, runtime_checkable

import numpy as np

from planning.entry_points import load, unread_entry_points
from planning.errors import (
    GoalOccupied,
    GoalOutsideMap,
    InvalidRequest,
    PlanningError,
    StartOccupied,
    StartOutsideMap,
)
from planning.grid import OccupancyGrid
from planning.waypoints import WaypointPlan, waypoints_from_cells

__all__ = [
    "DEFAULT_PLANNER",
    "ENTRY_POINT_GROUP",
    "AStarPlanner",
    "AnyAnglePlanner",
    "GlobalPlanner",
    "get_planner",
    "planner_names",
    "register_planner",
]

log = logging.getLogger(__name__)

#: The planner used when none is named.
DEFAULT_PLANNER = "astar"
#: Entry point group through which installed packages add planners.
ENTRY_POINT_GROUP = "lodestar.planners"


@runtime_checkable
class GlobalPlanner(Protocol):
    """A global planner: grid, start, goal, robot radius -> world waypoints."""

    def plan(self, grid: OccupancyGrid, start: tuple[float, float], goal: tuple[float, float], *,
             robot_radius: float, allow_unknown: bool = False) -> WaypointPlan:
        """Plan from world ``start`` to world ``goal`` (x, y) [m] for a robot of ``robot_radius`` [m].

        Returns a `WaypointPlan`: status "OK" with waypoints [m] starting at
        ``start`` and ending at ``goal``, or an error status (START_OUTSIDE_MAP,
        GOAL_OUTSIDE_MAP, START_OCCUPIED, GOAL_OCCUPIED, NO_VALID_PATH, TIMEOUT)
        with its detail.
        """
        ...


class AStarPlanner:
    """A* (Jump Point Search, exact) on the inflated grid, then greedy line-of-sight pruning.

    The seed paper's global stage: eq. (9)'s Euclidean heuristic, section
    3.2's pruning; `planning.plan` and `planning.prune` document both.
    """

    def plan(self, grid: OccupancyGrid, start, goal, *, robot_radius: float,
             allow_unknown: bool = False) -> WaypointPlan:
        from planning.astar import plan
        from planning.prune import prune

        s = tuple(np.asarray(start, float).reshape(2))
        g = tuple(np.asarray(goal, float).reshape(2))
        res = plan(grid, s, g, frame="world", robot_radius=robot_radius, allow_unknown=allow_unknown)
        if not res.ok:
            return WaypointPlan(res.status, res.detail, expansions=res.expansions, time_ms=res.time_ms)
        cells = prune(grid, res.path, robot_radius, allow_unknown=allow_unknown)
        return waypoints_from_cells(grid, cells, s, g, robot_radius=robot_radius, allow_unknown=allow_unknown,
                                    expansions=res.expansions, time_ms=res.time_ms)


class AnyAnglePlanner:
    """The shortest polyline through free cell centres whose every segment is in line of sight.

    `planning.anyangle.anyangle_path`: A* over the visibility graph of the
    start component's free cells, exact under `planning.prune`'s line-of-sight
    rule (so never longer than A* + pruning). Quadratic: components of more
    than ``max_vertices`` free cells raise `InvalidRequest`.

    Parameters
    ----------
    max_vertices : int, optional
        Largest component searched [free cells]; default
        `planning.anyangle.DEFAULT_MAX_VERTICES`.
    """

    def __init__(self, max_vertices: int | None = None) -> None:
        from planning.anyangle import DEFAULT_MAX_VERTICES

        self.max_vertices = DEFAULT_MAX_VERTICES if max_vertices is None else int(max_vertices)

    def plan(self, grid: OccupancyGrid, start, goal, *, robot_radius: float,
             allow_unknown: bool = False) -> WaypointPlan:
        from planning.anyangle import anyangle_path
        from planning.astar import _to_cell

        t0 = time.perf_counter()
        s = tuple(np.asarray(start, float).reshape(2))
        g = tuple(np.asarray(goal, float).reshape(2))
        try:
            si, sj = _to_cell(grid, s, "world", "start", StartOutsideMap)
            gi, gj = _to_cell(grid, g, "world", "goal", GoalOutsideMap)
            blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
            if blocked[sj, si]:
                raise StartOccupied(f"start cell {(si, sj)} is occupied (robot_radius {robot_radius} m)")
            if blocked[gj, gi]:
                raise GoalOccupied(f"goal cell {(gi, gj)} is occupied (robot_radius {robot_radius} m)")
        except PlanningError as exc:
            return WaypointPlan(exc.code, exc.detail, time_ms=(time.perf_counter() - t0) * 1e3)
        res = anyangle_path(grid, (si, sj), (gi, gj), robot_radius=robot_radius, allow_unknown=allow_unknown,
                            max_vertices=self.max_vertices)
        ms = (time.perf_counter() - t0) * 1e3
        if not res.path:
            return WaypointPlan("NO_VALID_PATH", f"goal cell {(gi, gj)} is not reachable from start cell "
                                f"{(si, sj)}", time_ms=ms)
        return waypoints_from_cells(grid, res.path, s, g, robot_radius=robot_radius,
                                    allow_unknown=allow_unknown, expansions=len(res.path), time_ms=ms)


# --------------------------------------------------------------------------- the registry

_LOCK = threading.RLock()  # a factory may itself look a planner up
_FACTORIES: dict[str, Callable[[], GlobalPlanner]] = {"astar": AStarPlanner, "anyangle": AnyAnglePlanner}
_INSTANCES: dict[str, GlobalPlanner] = {}


def register_planner(name: str, factory: Callable[[], GlobalPlanner], *, replace: bool = False) -> None:
    """Register ``factory`` (called with no arguments, once) as the planner ``name``.

    Raises
    ------
    ValueError
        ``name`` is already registered and ``replace`` is false.
    """
    with _LOCK:
        if name in _FACTORIES and not replace:
            raise ValueError(f"a planner named {name!r} is already registered")
        _FACTORIES[name] = factory
        _INSTANCES.pop(name, None)


def _read_entry_points() -> None:
    for ep in unread_entry_points(ENTRY_POINT_GROUP, "planner", _FACTORIES):
        _FACTORIES[ep.name] = _lazy(ep)


def _lazy(ep: metadata.EntryPoint) -> Callable[[], GlobalPlanner]:
    def factory() -> GlobalPlanner:
        return load(ep, "planner")()

    return factory


def planner_names() -> list[str]:
    """Names of every registered planner: the built-in ones first, then plugins', in registration order."""
    with _LOCK:
        _read_entry_points()
        return list(_FACTORIES)


def get_planner(name: str | None = None) -> GlobalPlanner:
    """The planner registered as ``name`` (default `DEFAULT_PLANNER`), created at its first use.

    Raises
    ------
    InvalidRequest
        No planner of that name (the message names it and every known one),
        or its factory failed or made something without a ``plan`` method.

    Examples
    --------
    >>> get_planner("astar").plan(OccupancyGrid(np.zeros((2, 3), bool)), (0.5, 0.5), (2.5, 1.5),
    ...                           robot_radius=0.0).waypoints.tolist()
    [[0.5, 0.5], [2.5, 1.5]]
    >>> try:
    ...     get_planner("dijkstra")
    ... except InvalidRequest as exc:
    ...     print(exc.detail.split(")")[0])
    unknown planner 'dijkstra' (known: astar, anyangle
    """
    key = DEFAULT_PLANNER if name is None else name
    with _LOCK:
        inst = _INSTANCES.get(key)
        if inst is not None:
            return inst
        _read_entry_points()
        factory = _FACTORIES.get(key)
        if factory is None:
            raise InvalidRequest(f"unknown planner {str(key)[:80]!r} (known: {', '.join(_FACTORIES)})")
        inst = factory()
        if not callable(getattr(inst, "plan", None)):
            raise InvalidRequest(f"planner {key!r}: its factory returned {type(inst).__name__}, "
                                 "which has no plan() method")
        _INSTANCES[key] = inst
        return inst
