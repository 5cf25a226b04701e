"""Request and response bodies of the HTTP API (docs/architecture.md section 4), with examples for /docs.

Frames: ``"cell"`` points are (i, j) = (column, row) integer cells;
``"world"`` points are (x, y) in metres. Paths answered in the world frame are
cell centres. Lengths are in cells or metres accordingly.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from planning.planners import DEFAULT_PLANNER, planner_names

__all__ = [
    "HealthResponse",
    "MapInfoResponse",
    "MapJSON",
    "MapList",
    "PathRequest",
    "PlanRequest",
    "PlanResponse",
    "PruneResponse",
    "ValidateResponse",
]

Frame = Literal["cell", "world"]
#: Two numbers. A list of length 2 rather than a tuple: its JSON schema ("items" + min/maxItems) reads the
#: same in every OpenAPI tool, where tuples' "prefixItems" do not.
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
Point = Annotated[list[float], Field(min_length=2, max_length=2,
                                     description="(i, j) cell or (x, y) [m], per `frame`")]
MAP_ID = Field(min_length=1, max_length=64, pattern=r"^[0-9a-f]+$",
               description="content-addressed map id (24 hex digits of the map's sha256)",
               examples=["3f2a9c4e1b7d0a5c6e8f9a1b"])

#: Request bodies: no unknown keys, no NaN/inf, and strict types (no ``true`` for a number, no ``"61"``
#: for a coordinate, no ``"yes"`` for a flag). JSON integers are still accepted where a number is asked.
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)

_EXAMPLE_MAP = {"resolution": 0.5, "origin": [0.0, 0.0], "rows": ["....", ".@@.", "...."]}


class MapJSON(BaseModel):
    """A JSON map (docs/architecture.md section 2): rows[j] is row j, the first string the lowest y.

    Characters: '.', 'G', 'S' free; '@', 'O', 'T', 'W' blocked; '?' unknown.
    """

    model_config = ConfigDict(**_STRICT, json_schema_extra={"examples": [_EXAMPLE_MAP]})

    resolution: float = Field(1.0, gt=0, description="cell size [m]")
    origin: Pair = Field([0.0, 0.0],
                                        description="world (x, y) [m] of cell (0, 0)'s lower-left corner")
    # The characters are checked once, by the map parser (`planning.grid_from_json`, which names the row
    # and column of a bad one); the pattern is documented here, not run a second time per row.
    rows: list[Annotated[str, Field(min_length=1, json_schema_extra={"pattern": r"^[.GS@OTW?]+$"})]] = Field(
        min_length=1)

    def as_dict(self) -> dict:
        return {"resolution": self.resolution, "origin": list(self.origin), "rows": self.rows}


class _MapRef(BaseModel):
    """Exactly one of ``map_id`` (a stored map) or ``map`` (an inline JSON map)."""

    model_config = _STRICT

    map_id: Annotated[str, MAP_ID] | None = None
    map: MapJSON | None = Field(None, description="inline map, instead of map_id (not stored)")

    @model_validator(mode="after")
    def _one_map(self):
        if (self.map_id is None) == (self.map is None):
            raise ValueError("give exactly one of 'map_id' or 'map'")
        return self


def _planner_choices(schema: dict) -> None:
    # read when the OpenAPI document is built, so planners installed as plugins are listed too
    schema["enum"] = planner_names()


def _check_cells(frame: str, **points: Pair) -> None:
    if frame == "cell":
        for name, p in points.items():
            if any(v != math.floor(v) for v in p):
                raise ValueError(f"{name} {tuple(p)} must be integer cells (i, j) in frame 'cell'")


class PlanRequest(_MapRef):
    """A plan from ``start`` to ``goal`` on a stored or inline map."""

    model_config = ConfigDict(**_STRICT, json_schema_extra={"examples": [
        {"map_id": "3f2a9c4e1b7d0a5c6e8f9a1b", "start": [0, 0], "goal": [3, 2], "frame": "cell"},
        {"map": _EXAMPLE_MAP, "start": [0.25, 0.25], "goal": [1.75, 1.25], "frame": "world",
         "robot_radius": 0.0, "prune": True},
    ]})

    start: Point
    goal: Point
    frame: Frame = Field("cell", description="frame of start, goal, the answered paths and lengths")
    robot_radius: float = Field(0.0, ge=0, le=1e6, description="robot radius [m]; the map is inflated by it")
    prune: bool = Field(True, description="also answer the line-of-sight pruned path")
    allow_unknown: bool = Field(False, description="treat unknown ('?') cells as free")
    timeout_ms: float | None = Field(None, gt=0, le=1e9,
                                     description="planning budget [ms] (capped by the server's limit; "
                                                 "only the astar planner keeps it)")
    planner: str = Field(DEFAULT_PLANNER, min_length=1, max_length=64, json_schema_extra=_planner_choices,
                         description="global planner: 'astar' (A* then line-of-sight pruning), 'anyangle' "
                                     "(the exact shortest line-of-sight polyline through cell centres; "
                                     "small maps only) or an installed plugin's name")

    @field_validator("planner")
    @classmethod
    def _known_planner(cls, v: str) -> str:
        if v != DEFAULT_PLANNER and v not in planner_names():
            raise ValueError(f"unknown planner {v!r} (known: {', '.join(planner_names())})")
        return v

    @model_validator(mode="after")
    def _cells(self):
        _check_cells(self.frame, start=self.start, goal=self.goal)
        return self


class PathRequest(_MapRef):
    """A path to prune or validate: points in ``frame`` (world points snap to their cells)."""

    model_config = ConfigDict(**_STRICT, json_schema_extra={"examples": [
        {"map_id": "3f2a9c4e1b7d0a5c6e8f9a1b", "path": [[0, 0], [1, 0], [2, 0], [3, 1]], "frame": "cell"},
    ]})

    path: list[Point] = Field(min_length=1, description="waypoints, start to goal")
    frame: Frame = "cell"
    robot_radius: float = Field(0.0, ge=0, le=1e6, description="robot radius [m]")
    allow_unknown: bool = False

    @model_validator(mode="after")
    def _cells(self):
        if self.frame == "cell":
            for k, p in enumerate(self.path):
                _check_cells("cell", **{f"path[{k}]": p})
        return self


class PlanResponse(BaseModel):
    """A successful plan (failures are error responses)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "status": "OK", "map_id": "3f2a9c4e1b7d0a5c6e8f9a1b", "frame": "cell",
        "path": [[0, 0], [1, 0], [2, 1], [3, 2]], "pruned_path": [[0, 0], [1, 0], [3, 2]],
        "length": 3.828, "pruned_length": 3.236, "turns": 2, "pruned_turns": 1,
        "expansions": 4, "planning_time_ms": 0.05, "planner": "astar"}]})

    status: Literal["OK"] = "OK"
    map_id: str | None = Field(None, description="the stored map planned on (null for an inline map)")
    frame: Frame
    path: list[Pair] = Field(description="A* path, start to goal, in `frame`")
    pruned_path: list[Pair] | None = Field(description="null when prune is false")
    length: float = Field(description="length of `path` in `frame` units (cells or m)")
    pruned_length: float | None
    turns: int
    pruned_turns: int | None
    expansions: int = Field(description="nodes the planner expanded (A*: jump points; anyangle: vertices of "
                                        "the path)")
    planning_time_ms: float = Field(description="time spent in the planner [ms]")
    planner: str = Field(DEFAULT_PLANNER, description="the global planner that answered")


class PruneResponse(BaseModel):
    """A pruned path and the metrics of both paths."""

    frame: Frame
    path: list[Pair] = Field(description="the input path as cells or cell centres")
    pruned_path: list[Pair]
    length: float
    pruned_length: float
    turns: int
    pruned_turns: int


class ValidateResponse(BaseModel):
    """Whether a path is drivable on the (inflated) map."""

    valid: bool
    invalid_indices: list[int] = Field(
        description="waypoints outside the map or blocked, and k for every segment k-1 -> k that is not "
                    "in line of sight")


class MapInfoResponse(BaseModel):
    """A stored map."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "map_id": "3f2a9c4e1b7d0a5c6e8f9a1b", "width": 4, "height": 3, "resolution": 0.5,
        "origin": [0.0, 0.0], "has_unknown": False, "name": "warehouse.map", "created_at": 1.7e9}]})

    map_id: str
    width: int = Field(description="cells along x")
    height: int = Field(description="cells along y")
    resolution: float = Field(description="cell size [m]")
    origin: Pair = Field(description="world (x, y) [m] of cell (0, 0)'s lower-left corner")
    has_unknown: bool
    name: str | None = Field(None, description="uploaded file name, if any")
    created_at: float = Field(description="seconds since the epoch")
    map: MapJSON | None = Field(None, description="the grid itself (GET /maps/{id}?include_grid=true)")


class MapList(BaseModel):
    maps: list[MapInfoResponse]


class ControllerHealth(BaseModel):
    healthy: bool
    reason: str | None = Field(None, description="why it is unhealthy (None while healthy)")
    node_id: str
    tick_age_s: float | None = Field(description="seconds since a tick last started or ended")
    stall_limit_s: float = Field(description="no tick for this long makes the node unhealthy [s]")
    ticks: int
    tick_errors: int
    robots: int = Field(description="robots served (with a goal and a pose)")
    waiting_for_pose: int = Field(description="robots with a goal and no pose yet")
    max_robots: int
    plans_pending: int = Field(description="plans waiting for the planner thread")
    goals_pending: int = Field(description="goals waiting for a tick to take them")
    stalls: int = Field(description="stalls seen since the node started")


class HealthResponse(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    uptime_s: float
    controller: bool = Field(description="the Zenoh controller node runs in this process")
    controller_health: ControllerHealth | None = Field(
        None, description="the embedded controller node's health (absent without a node)")
