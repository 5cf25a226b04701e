"""``/maps``: upload (JSON or multipart), list, inspect, delete, and render stored maps."""

from __future__ import annotations

import re
from dataclasses import asdict

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException

from planning import grid_from_json, grid_to_json, load_map_bytes, plan, prune
from planning.errors import InvalidMap, InvalidRequest, shown
from planning.grid import OccupancyGrid
from planning.parsers import parse_json
from service.dependencies import BoundedJSONRoute, SettingsDep, StoreDep, run_blocking
from service.errors import error_response, format_errors, responses
from service.models import MapInfoResponse, MapJSON, MapList
from service.settings import Settings
from service.store import MapInfo

#: The app adds the token check (`require_token`) when it runs with a token.
router = APIRouter(prefix="/maps", tags=["maps"], route_class=BoundedJSONRoute)

_MULTIPART_SCHEMA = {
    "type": "object",
    "required": ["file"],
    "properties": {
        "file": {"type": "string", "format": "binary",
                 "description": "MovingAI .map, PNG/PGM, .npy or .json map; with `yaml`, the image it names"},
        "yaml": {"type": "string", "description": "ROS map_server YAML whose `image` is the uploaded file"},
        "resolution": {"type": "number", "exclusiveMinimum": 0,
                       "description": "cell size [m] (not with `yaml`; default 1)"},
        "origin": {"type": "string", "pattern": r"^\s*-?[0-9.eE+-]+\s*,\s*-?[0-9.eE+-]+\s*$",
                   "description": "world 'x,y' [m] of cell (0, 0)'s lower-left corner (not with `yaml`)"},
        "name": {"type": "string", "maxLength": 200, "description": "a name to list the map by"},
    },
}

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "A JSON map (docs/architecture.md section 2) or a multipart upload of a map file.",
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/MapJSON"}},
            "multipart/form-data": {"schema": _MULTIPART_SCHEMA},
        },
    }
}


def _info(info: MapInfo, grid: OccupancyGrid | None = None) -> dict:
    body = asdict(info)
    body["origin"] = list(info.origin)
    body["map"] = None if grid is None else grid_to_json(grid)
    return body


def _parse_json_map(body: bytes, settings: Settings) -> OccupancyGrid:
    obj = parse_json(body, source="request body", error=InvalidRequest)
    grid = grid_from_json(obj, source="map", max_cells=settings.max_cells)  # the loader's messages first
    try:  # then what the loader tolerates but the documented schema does not (e.g. a 3-element origin)
        MapJSON.model_validate(obj)
    except ValidationError as exc:
        raise InvalidMap("map: " + format_errors(exc.errors())) from exc
    return grid


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise InvalidRequest(f"{what} must be a number, got {text[:40]!r}") from exc
    if v != v or v in (float("inf"), float("-inf")):
        raise InvalidRequest(f"{what} must be finite, got {text[:40]!r}")
    return v


def _overrides(form, has_yaml: bool) -> dict:
    out: dict = {}
    for key in ("resolution", "origin"):
        value = form.get(key)
        if value is None:
            continue
        if not isinstance(value, str):
            raise InvalidRequest(f"form field '{key}' must be text, not a file")
        if has_yaml:
            raise InvalidRequest(f"form field '{key}' does not apply with 'yaml' (the YAML gives it)")
        if key == "resolution":
            res = _number(value, "resolution")
            if res <= 0:
                raise InvalidRequest(f"resolution must be > 0 m, got {res}")
            out["resolution"] = res
        else:
            parts = re.split(r"\s*,\s*", value.strip())
            if len(parts) != 2:
                raise InvalidRequest(f"origin must be 'x,y' in metres, got {value[:40]!r}")
            out["origin"] = tuple(_number(p, "origin") for p in parts)
    return out


async def _read_multipart(request: Request, settings: Settings) -> tuple[bytes, str, str | None, dict, str]:
    try:
        form = await request.form(max_files=2, max_fields=8, max_part_size=settings.max_body_bytes)
    except MultiPartException as exc:
        raise InvalidRequest(f"malformed multipart body: {exc.message}") from exc
    try:
        for key in {k for k, _ in form.multi_items()}:
            if len(form.getlist(key)) > 1:
                raise InvalidRequest(f"form field '{key}' given more than once")
        upload = form.get("file")
        if not isinstance(upload, UploadFile):
            raise InvalidRequest("multipart upload needs a 'file' field holding the map file")
        data = await upload.read()
        filename = upload.filename or "upload"
        yaml_field = form.get("yaml")
        if isinstance(yaml_field, UploadFile):
            yaml_text: str | None = (await yaml_field.read()).decode("utf-8", errors="replace")
        else:
            yaml_text = yaml_field
        name = form.get("name")
        if name is not None and not isinstance(name, str):
            raise InvalidRequest("form field 'name' must be text")
        overrides = _overrides(form, yaml_text is not None)
    finally:
        await form.close()
    return data, filename, yaml_text, overrides, (name or filename)[:200]


@router.post(
    "",
    summary="Upload a map (idempotent: the id is the map's content hash)",
    status_code=201,
    response_model=MapInfoResponse,
    response_model_exclude_none=False,
    responses={200: {"model": MapInfoResponse, "description": "The same map was already stored"},
               **responses(400, 401, 413, 415)},
    openapi_extra=_UPLOAD_BODY,
)
async def upload_map(request: Request, store: StoreDep,
                     settings: SettingsDep,
                     name: str | None = Query(None, max_length=200, description="a name for a JSON upload")):
    """Store a map: a JSON body (docs/architecture.md section 2), or ``multipart/form-data`` with a ``file``.

    Answers 201 with the new map's info, or 200 when the same content was
    already stored (same cells, unknown mask, resolution and origin).
    """
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "application/json":
        body = await request.body()
        grid = await run_blocking(request, _parse_json_map, body, settings)
    elif ctype == "multipart/form-data":
        data, filename, yaml_text, overrides, name = await _read_multipart(request, settings)

        def load() -> OccupancyGrid:
            return load_map_bytes(data, filename, yaml_text=yaml_text, max_cells=settings.max_cells,
                                  **overrides)

        grid = await run_blocking(request, load)
    else:
        return error_response("INVALID_REQUEST", f"Content-Type must be application/json or "
                              f"multipart/form-data, got {shown(ctype) if ctype else 'none'}", 415)
    grid.check_size(settings.max_cells)
    info, created = await run_blocking(request, lambda: store.put(grid, name=name))
    return JSONResponse(_info(info), status_code=201 if created else 200)


@router.get("", summary="List stored maps", response_model=MapList, responses=responses(401, 503))
async def list_maps(request: Request, store: StoreDep):
    infos = await run_blocking(request, store.list)
    return JSONResponse({"maps": [_info(i) for i in infos]})


@router.get("/{map_id}", summary="One stored map", response_model=MapInfoResponse,
            responses=responses(400, 401, 404))
async def get_map(request: Request, map_id: str, store: StoreDep,
                  include_grid: bool = Query(False, description="also answer the grid as a JSON map")):
    def work() -> dict:
        info = store.info(map_id)
        return _info(info, store.get(map_id) if include_grid else None)

    return JSONResponse(await run_blocking(request, work))


@router.delete("/{map_id}", summary="Delete a stored map", status_code=204, response_class=Response,
               responses=responses(401, 404))
async def delete_map(request: Request, map_id: str, store: StoreDep):
    await run_blocking(request, store.delete, map_id)
    return Response(status_code=204)


_POINT = r"^\s*-?[0-9.eE+-]+\s*,\s*-?[0-9.eE+-]+\s*$"


def _point(text: str, what: str) -> tuple[float, float]:
    parts = text.split(",")
    return (_number(parts[0], what), _number(parts[1], what))


@router.get(
    "/{map_id}/render.png",
    summary="A picture of the map, with the plan from start to goal when both are given",
    response_class=Response,
    responses={200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
                     "description": "PNG image, the map's aspect ratio (north up)"},
               **responses(400, 401, 404, 422)},
)
async def render_png(
    request: Request, map_id: str, store: StoreDep,
    start: str | None = Query(None, pattern=_POINT, description="'x,y' in `frame`", examples=["0,0"]),
    goal: str | None = Query(None, pattern=_POINT, description="'x,y' in `frame`", examples=["3,2"]),
    frame: str = Query("cell", pattern="^(cell|world)$"),
    robot_radius: float = Query(0.0, ge=0, le=1e6, allow_inf_nan=False),
    allow_unknown: bool = Query(False),
    max_side: int = Query(1024, ge=16, le=4096, description="longest side of the picture [px]"),
):
    """Render the stored map as PNG; with ``start`` and ``goal``, plan and draw raw and pruned paths."""
    if (start is None) != (goal is None):
        raise InvalidRequest("give both start and goal, or neither")
    s = None if start is None else _point(start, "start")
    g = None if goal is None else _point(goal, "goal")

    def work() -> bytes:
        from service.render import render_map

        grid = store.get(map_id)
        paths: list = []
        points = []
        if s is not None:
            if frame == "cell" and any(v != int(v) for v in (*s, *g)):
                raise InvalidRequest("start and goal must be integer cells in frame 'cell'")
            res = plan(grid, s, g, frame, robot_radius, allow_unknown=allow_unknown)
            if not res.ok:
                from service.routers.plan import raise_for_status

                raise_for_status(res)
            paths = [res.path, prune(grid, res.path, robot_radius, allow_unknown=allow_unknown)]
            points = [res.path[0], res.path[-1]]
        return render_map(grid, paths=paths, points=points, frame="cell", max_side=max_side,
                          inflate=robot_radius, allow_unknown=allow_unknown)

    png = await run_blocking(request, work)
    return Response(png, media_type="image/png")

