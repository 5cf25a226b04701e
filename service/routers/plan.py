"""``POST /plan`` and ``POST /prune``: A* with line-of-sight pruning, in the frame asked for."""

from __future__ import annotations

from time import thread_time

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response

from planning import path_length, path_turns, plan, prune
from planning.astar import PlanResult
from planning.errors import (
    GoalOccupied,
    GoalOutsideMap,
    InvalidRequest,
    LodestarError,
    NoValidPath,
    PlannerTimedOut,
    StartOccupied,
    StartOutsideMap,
)
from planning.grid import OccupancyGrid
from planning.planners import DEFAULT_PLANNER, get_planner
from service.dependencies import (
    BoundedJSONRoute,
    SettingsDep,
    StoreDep,
    json_bytes,
    json_response,
    run_blocking,
)
from service.errors import responses
from service.metrics import EXPANSIONS, PLANNING_TIME, PLANS
from service.models import PathRequest, PlanRequest, PlanResponse, PruneResponse
from service.routers._grids import cell_array, finite, grid_of, path_cells, to_frame
from service.settings import Settings
from service.store import MapStore

__all__ = ["raise_for_status", "router"]

#: The app adds the token check (`require_token`) when it runs with a token.
router = APIRouter(tags=["plan"], route_class=BoundedJSONRoute)

_BY_CODE: dict[str, type[LodestarError]] = {
    cls.code: cls
    for cls in (StartOutsideMap, GoalOutsideMap, StartOccupied, GoalOccupied, NoValidPath, PlannerTimedOut)
}


def raise_for_status(res: PlanResult) -> None:
    """Raise the `LodestarError` matching a failed plan's status (its code becomes the HTTP error)."""
    if not res.ok:
        raise _BY_CODE.get(res.status, NoValidPath)(res.detail or res.status)


def _answer(req: PlanRequest, store: MapStore, settings: Settings) -> tuple[bytes, float]:
    """The encoded answer of a plan and the planner's CPU time [ms] in it (run in the planning pool)."""
    cpu = [0.0]
    return json_bytes(_plan(req, store, settings, cpu)), cpu[0] * 1e3


def _plan(req: PlanRequest, store: MapStore, settings: Settings, cpu: list[float] | None = None) -> dict:
    """The answer of ``POST /plan`` as a dict (paths as numpy arrays); adds the planner's CPU [s] to cpu."""
    cpu = [0.0] if cpu is None else cpu
    grid, map_id = grid_of(req, store, settings)
    if req.planner != DEFAULT_PLANNER:
        return _plan_with(req, grid, map_id, cpu)
    # No deadline unless asked: a deadline makes the search run in chunks that retake the GIL between
    # them, which costs throughput when many plans run at once; every search ends with its map anyway.
    budget = None if req.timeout_ms is None else min(req.timeout_ms, settings.max_timeout_ms)
    t0 = thread_time()
    res = plan(grid, req.start, req.goal, req.frame, req.robot_radius,
               allow_unknown=req.allow_unknown, timeout_ms=budget)
    cpu[0] += thread_time() - t0
    PLANS.labels(res.status).inc()
    PLANNING_TIME.observe(res.time_ms / 1e3)
    if not res.ok:
        raise_for_status(res)
    EXPANSIONS.observe(res.expansions)
    cells = cell_array(res.path)  # converted once; turns and the answer take the array as is
    scale = grid.resolution if req.frame == "world" else 1.0
    body = {
        "status": "OK", "map_id": map_id, "frame": req.frame,
        "path": to_frame(grid, cells, req.frame), "pruned_path": None,
        "length": finite(res.length), "pruned_length": None,
        "turns": _move_turns(cells), "pruned_turns": None,
        "expansions": res.expansions, "planning_time_ms": res.time_ms, "planner": DEFAULT_PLANNER,
    }
    if req.prune:
        t0 = thread_time()
        kept = cell_array(prune(grid, res.path, req.robot_radius, allow_unknown=req.allow_unknown))
        cpu[0] += thread_time() - t0
        body.update(pruned_path=to_frame(grid, kept, req.frame),
                    pruned_length=finite(path_length(kept, scale)), pruned_turns=path_turns(kept))
    return body


def _move_turns(cells: np.ndarray) -> int:
    """`planning.path_turns` of an A* path, whose steps are single 8-connected moves.

    Two unit moves differ in direction exactly when they differ as vectors, so
    the turns are counted without angles (the same count, a tenth of the work
    on paths of a thousand cells).
    """
    if len(cells) < 3:
        return 0
    d = np.diff(cells, axis=0)
    return int(np.count_nonzero((d[1:] != d[:-1]).any(axis=1)))


def _plan_with(req: PlanRequest, grid: OccupancyGrid, map_id: str | None, cpu: list[float]) -> dict:
    """A plan by a registered planner other than A*: its waypoints are both ``path`` and ``pruned_path``.

    Start and goal in frame "cell" are their cells' centres. In frame "cell"
    the waypoints are answered as the cells that hold them and lengths in
    cells (the waypoint polyline's length [m] over the resolution).
    """
    impl = get_planner(req.planner)
    if req.frame == "cell":
        start, goal = grid.cells_to_world(np.asarray([req.start, req.goal], np.int64)).tolist()
    else:
        start, goal = req.start, req.goal
    t0 = thread_time()
    wp = impl.plan(grid, (start[0], start[1]), (goal[0], goal[1]), robot_radius=req.robot_radius,
                   allow_unknown=req.allow_unknown)
    cpu[0] += thread_time() - t0
    PLANS.labels(wp.status).inc()
    PLANNING_TIME.observe(wp.time_ms / 1e3)
    if not wp.ok:
        raise _BY_CODE.get(wp.status, NoValidPath)(wp.detail or wp.status)
    EXPANSIONS.observe(wp.expansions)
    if req.frame == "cell":
        path = grid.world_to_cells(wp.waypoints)
        length = finite(wp.length / grid.resolution)
    else:
        path, length = np.ascontiguousarray(wp.waypoints, np.float64), finite(wp.length)
    turns = path_turns(path)
    return {
        "status": "OK", "map_id": map_id, "frame": req.frame, "path": path,
        "pruned_path": path if req.prune else None, "length": length,
        "pruned_length": length if req.prune else None, "turns": turns,
        "pruned_turns": turns if req.prune else None, "expansions": wp.expansions,
        "planning_time_ms": wp.time_ms, "planner": req.planner,
    }


@router.post(
    "/plan",
    summary="Plan a path (A*, 8-connected, no corner cutting, then pruned; or another planner)",
    response_model=PlanResponse,
    responses=responses(400, 401, 404, 408, 413, 422),
)
async def plan_route(req: PlanRequest, request: Request):
    """Plan from ``start`` to ``goal`` on a stored (``map_id``) or inline (``map``) map.

    With ``planner`` "astar" (default) answers the A* path and, with ``prune``
    (default), the line-of-sight pruned path, both in ``frame`` (world paths
    are cell centres in metres), with their lengths (cells or metres), turns,
    A* expansions and planning time.
    Another ``planner`` ("anyangle", a plugin) answers its waypoints as both
    paths. The ``Server-Timing`` header gives ``planner-cpu`` (the planner's
    CPU time [ms]) and ``app`` (the service's wall time [ms]). Planner failures
    are errors: START_/GOAL_OUTSIDE_MAP and START_/GOAL_OCCUPIED (400),
    NO_VALID_PATH (422), TIMEOUT (408).
    """
    # the store and settings straight from app.state: two dependencies fewer for FastAPI to solve per request
    state = request.app.state
    store, settings = state.store, state.settings
    content, cpu_ms = await run_blocking(request, _answer, req, store, settings)
    # W3C Server-Timing: the planner's own CPU time [ms] (the middleware adds the whole request's app;dur)
    return Response(content, media_type="application/json",
                    headers={"server-timing": f"planner-cpu;dur={cpu_ms:.4f}"})


def _check_path(grid, cells, req: PathRequest) -> None:
    ii, jj = cells[:, 0], cells[:, 1]
    inside = (ii >= 0) & (ii < grid.width) & (jj >= 0) & (jj < grid.height)
    if not inside.all():
        k = int((~inside).argmax())
        raise InvalidRequest(f"path[{k}] {tuple(req.path[k])} is off the {grid.width} x {grid.height} map")
    blocked = grid.inflated(req.robot_radius, allow_unknown=req.allow_unknown)
    hit = blocked[cells[:, 1], cells[:, 0]]
    if hit.any():
        k = int(hit.argmax())
        raise InvalidRequest(f"path[{k}] (cell {tuple(cells[k].tolist())}) is occupied "
                             f"(robot_radius {req.robot_radius} m)")


def _prune(req: PathRequest, store: MapStore, settings: Settings) -> dict:
    grid, cells = path_cells(req, store, settings)
    _check_path(grid, cells, req)
    path = [(int(i), int(j)) for i, j in cells.tolist()]
    kept = prune(grid, path, req.robot_radius, allow_unknown=req.allow_unknown)
    scale = grid.resolution if req.frame == "world" else 1.0
    return {
        "frame": req.frame,
        "path": to_frame(grid, path, req.frame), "pruned_path": to_frame(grid, kept, req.frame),
        "length": finite(path_length(path, scale)), "pruned_length": finite(path_length(kept, scale)),
        "turns": path_turns(path), "pruned_turns": path_turns(kept),
    }


@router.post(
    "/prune",
    summary="Prune a path by line of sight (seed paper section 3.2)",
    response_model=PruneResponse,
    responses=responses(400, 401, 404, 413),
)
async def prune_route(req: PathRequest, request: Request, store: StoreDep,
                      settings: SettingsDep):
    """Keep the start, then repeatedly the farthest later waypoint in line of sight, up to the goal.

    Every waypoint must lie on the map and be free after inflation by
    ``robot_radius`` (INVALID_REQUEST names the first that is not). World
    points snap to the cell that contains them; paths are answered as cells or
    cell centres [m], lengths in cells or metres.
    """
    return json_response(await run_blocking(request, lambda: json_bytes(_prune(req, store, settings))))
