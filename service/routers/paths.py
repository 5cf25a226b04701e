"""``POST /paths/validate``: is a path drivable on the inflated map?"""

from __future__ import annotations

from fastapi import APIRouter, Request

from planning.prune import invalid_waypoints
from service.dependencies import (
    BoundedJSONRoute,
    SettingsDep,
    StoreDep,
    json_bytes,
    json_response,
    run_blocking,
)
from service.errors import responses
from service.models import PathRequest, ValidateResponse
from service.routers._grids import path_cells
from service.settings import Settings
from service.store import MapStore

__all__ = ["router"]

#: The app adds the token check (`require_token`) when it runs with a token.
router = APIRouter(prefix="/paths", tags=["paths"], route_class=BoundedJSONRoute)


def _validate(req: PathRequest, store: MapStore, settings: Settings) -> dict:
    grid, cells = path_cells(req, store, settings)
    invalid = invalid_waypoints(grid, cells, req.robot_radius, allow_unknown=req.allow_unknown)
    return {"valid": not invalid, "invalid_indices": invalid}


@router.post(
    "/validate",
    summary="Check that every waypoint is free and every segment in line of sight",
    response_model=ValidateResponse,
    responses=responses(400, 401, 404, 413),
)
async def validate_route(req: PathRequest, request: Request, store: StoreDep,
                         settings: SettingsDep):
    """``valid`` is true when every waypoint lies on the map, is free after inflation by
    ``robot_radius`` [m], and each segment k-1 -> k crosses no blocked cell.
    ``invalid_indices`` lists the offending waypoints (k for a blocked segment k-1 -> k).
    """
    return json_response(await run_blocking(request, lambda: json_bytes(_validate(req, store, settings))))
