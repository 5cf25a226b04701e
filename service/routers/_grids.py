"""Resolving the map of a request and converting paths between frames (used by every planning route)."""

from __future__ import annotations

import numpy as np

from planning import grid_from_json
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from service.models import PathRequest, _MapRef
from service.settings import Settings
from service.store import MapStore


def grid_of(req: _MapRef, store: MapStore, settings: Settings) -> tuple[OccupancyGrid, str | None]:
    """The grid a request names (stored ``map_id`` or inline ``map``) and its id (None if inline)."""
    if req.map_id is not None:
        return store.get(req.map_id), req.map_id
    grid = grid_from_json(req.map.as_dict(), source="map", max_cells=settings.max_cells)
    return grid, None


def to_frame(grid: OccupancyGrid, cells, frame: str) -> list[list[float]]:
    """Cells (i, j) as a JSON list in ``frame``: the cells themselves, or their centres [m]."""
    if len(cells) == 0:
        return []
    arr = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if frame == "world":
        with np.errstate(over="ignore"):  # inf is caught when the answer is encoded (INVALID_MAP)
            return grid.cells_to_world(arr).tolist()
    return arr.tolist()


def cells_of(grid: OccupancyGrid, points, frame: str) -> np.ndarray:
    """(K, 2) int cells of request points in ``frame`` (world points snap to the cell containing them)."""
    arr = np.asarray(points, dtype=float).reshape(-1, 2)
    if frame == "world":
        # points too far off to index come out as cell -1: off the map, as they are
        with np.errstate(over="ignore", invalid="ignore"):
            return grid.world_to_cells(arr)
    if np.abs(arr).max(initial=0) > 2**62:
        raise InvalidRequest("path cells are far outside any map")
    return arr.astype(np.int64)


def path_cells(req: PathRequest, store: MapStore, settings: Settings) -> tuple[OccupancyGrid, np.ndarray]:
    """The grid of a path request and its path as (K, 2) int cells; refuses paths over the size limit."""
    if len(req.path) > settings.max_path_points:
        raise InvalidRequest(f"path has {len(req.path)} points, over the limit of {settings.max_path_points}")
    grid, _ = grid_of(req, store, settings)
    return grid, cells_of(grid, req.path, req.frame)
