"""Resolving the map of a request and converting paths between frames (used by every planning route)."""

from __future__ import annotations

import math
from itertools import chain

import numpy as np

from planning import grid_from_json
from planning.errors import InvalidMap, InvalidRequest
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


def cell_array(path) -> np.ndarray:
    """(K, 2) int64 array of a planner's cell path (a list of (i, j) tuples), without a Python-level walk."""
    return np.fromiter(chain.from_iterable(path), np.int64, 2 * len(path)).reshape(-1, 2)


def to_frame(grid: OccupancyGrid, cells, frame: str) -> np.ndarray:
    """Cells (i, j) as a (K, 2) array in ``frame``: the cells themselves (int64), or their centres [m].

    The array goes to `service.dependencies.json_bytes` as it is (orjson
    encodes numpy arrays natively). World centres that overflow float (a map
    whose origin or resolution is near 1e308) raise `InvalidMap`.
    """
    arr = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 2)
    if frame != "world":
        return arr
    with np.errstate(over="ignore"):
        world = grid.cells_to_world(arr)
    if not np.isfinite(world).all():
        raise out_of_range()
    return world


def out_of_range() -> InvalidMap:
    """The error of an answer holding numbers beyond float range."""
    return InvalidMap("the answer holds numbers out of float range (map origin or resolution too large)")


def finite(value: float) -> float:
    """``value`` if it is a finite float, else `out_of_range` (JSON has no inf)."""
    if not math.isfinite(value):
        raise out_of_range()
    return value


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
