"""The occupancy grid: cells, frames, inflation and derived fields.

Conventions (docs/architecture.md section 2): ``occupied[j, i]`` is indexed (row, column);
cell ``(i, j)`` is (column, row) = (x, y); row ``j`` grows with world y; the
world frame is in metres with ``origin`` the lower-left corner of cell (0, 0).
World/cell conversion lives only here.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from planning.errors import InvalidMap, MapTooLarge

__all__ = ["DEFAULT_MAX_CELLS", "OccupancyGrid"]

#: Default largest map accepted, in cells (16 million: a 4000 x 4000 grid).
DEFAULT_MAX_CELLS = 16_000_000

_CACHE_ENTRIES = 8
_MAX_INDEX = 2.0**62


def _nbytes(value: Any, depth: int = 0) -> int:
    """Bytes of the numpy arrays in ``value`` (arrays, tuples, lists, dicts, objects' attributes, 3 deep)."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    if depth >= 3 or value is None or isinstance(value, int | float | str | bytes):
        return 0
    if isinstance(value, tuple | list):
        return sum(_nbytes(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return sum(_nbytes(v, depth + 1) for v in value.values())
    attrs = getattr(value, "__dict__", None)
    if attrs is None:
        attrs = {n: getattr(value, n, None) for n in getattr(type(value), "__slots__", ())}
    return sum(_nbytes(v, depth + 1) for v in attrs.values())


def _axis_cell(v: float, origin: float, resolution: float) -> int:
    c = (v - origin) / resolution if math.isfinite(v) else -1.0
    if not math.isfinite(c) or abs(c) > _MAX_INDEX:
        return -1
    return math.floor(c)


@dataclass(eq=False)
class OccupancyGrid:
    """A 2-D occupancy grid in the world frame.

    Parameters
    ----------
    occupied : ndarray of shape (height, width), dtype bool
        Indexed ``[j, i]``; True where the cell is blocked.
    resolution : float
        Cell size [m / cell], > 0.
    origin : tuple of float
        World (x, y) [m] of the lower-left corner of cell (0, 0).
    unknown : ndarray of shape (height, width), dtype bool, optional
        True where the cell is unknown (ROS maps, '?' in JSON maps). Unknown
        cells are blocked unless a request allows them.

    Examples
    --------
    >>> import numpy as np
    >>> g = OccupancyGrid(np.zeros((2, 3), bool), resolution=0.5, origin=(1.0, 2.0))
    >>> g.width, g.height
    (3, 2)
    >>> g.cell_to_world(0, 0)
    (1.25, 2.25)
    >>> g.world_to_cell(2.4, 2.9)
    (2, 1)
    """

    occupied: np.ndarray
    resolution: float = 1.0
    origin: tuple[float, float] = (0.0, 0.0)
    unknown: np.ndarray | None = None
    _cache: OrderedDict = field(default_factory=OrderedDict, init=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 2 or occ.shape[0] == 0 or occ.shape[1] == 0:
            raise InvalidMap(f"occupancy grid must be a non-empty 2-D array, got shape {occ.shape}")
        self.occupied = np.ascontiguousarray(occ, dtype=bool)
        res = float(self.resolution)
        if not np.isfinite(res) or res <= 0:
            raise InvalidMap(f"resolution must be a positive number [m/cell], got {self.resolution!r}")
        self.resolution = res
        try:
            ox, oy = (float(v) for v in self.origin)
        except (TypeError, ValueError) as exc:
            raise InvalidMap(f"origin must be two numbers (x, y), got {self.origin!r}") from exc
        if not (np.isfinite(ox) and np.isfinite(oy)):
            raise InvalidMap(f"origin must be finite, got {self.origin!r}")
        self.origin = (ox, oy)
        if self.unknown is not None:
            unk = np.ascontiguousarray(self.unknown, dtype=bool)
            if unk.shape != self.occupied.shape:
                raise InvalidMap(f"unknown mask shape {unk.shape} is not the grid's {self.occupied.shape}")
            self.unknown = unk if unk.any() else None

    # -- size and frames ---------------------------------------------------

    @property
    def height(self) -> int:
        """Number of rows (cells along world y)."""
        return int(self.occupied.shape[0])

    @property
    def width(self) -> int:
        """Number of columns (cells along world x)."""
        return int(self.occupied.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width), numpy order."""
        return (self.height, self.width)

    def check_size(self, max_cells: int = DEFAULT_MAX_CELLS) -> None:
        """Raise `MapTooLarge` if the grid has more than ``max_cells`` cells."""
        if self.width * self.height > max_cells:
            raise MapTooLarge(
                f"map of {self.width} x {self.height} = {self.width * self.height} cells "
                f"exceeds the limit of {max_cells} cells"
            )

    def in_bounds(self, i: int, j: int) -> bool:
        """True if cell (i, j) lies on the grid."""
        return 0 <= i < self.width and 0 <= j < self.height

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """Cell (i, j) containing world point (x, y) [m]; may lie outside the grid.

        A coordinate too large to index, or not finite, gives -1 on that axis
        (outside the grid) instead of overflowing.

        >>> OccupancyGrid(np.zeros((2, 2), bool)).world_to_cell(1e308, float("nan"))
        (-1, -1)
        """
        return _axis_cell(x, self.origin[0], self.resolution), _axis_cell(y, self.origin[1], self.resolution)

    def cell_to_world(self, i: float, j: float) -> tuple[float, float]:
        """World (x, y) [m] of the centre of cell (i, j)."""
        return (
            self.origin[0] + (i + 0.5) * self.resolution,
            self.origin[1] + (j + 0.5) * self.resolution,
        )

    def cells_to_world(self, cells: np.ndarray) -> np.ndarray:
        """Centres [m] of an (K, 2) array of (i, j) cells, as an (K, 2) float array."""
        c = np.asarray(cells, dtype=float).reshape(-1, 2)
        return np.asarray(self.origin) + (c + 0.5) * self.resolution

    def world_to_cells(self, points: np.ndarray) -> np.ndarray:
        """Cells (i, j) of an (K, 2) array of world points [m], as an (K, 2) int array."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        c = np.floor((p - np.asarray(self.origin)) / self.resolution)
        c[~np.isfinite(c) | (np.abs(c) > _MAX_INDEX)] = -1
        return c.astype(np.int64)

    # -- identity ------------------------------------------------------------

    def digest(self) -> str:
        """Content hash (hex sha256) of cells, unknown mask, resolution and origin.

        Two grids with the same digest plan identically; the service uses it as map id.
        """
        h = hashlib.sha256()
        h.update(f"lodestar-grid-v1:{self.width}x{self.height}:{self.resolution!r}:{self.origin!r}".encode())
        h.update(np.packbits(self.occupied).tobytes())
        if self.unknown is not None:
            h.update(b"unknown")
            h.update(np.packbits(self.unknown).tobytes())
        return h.hexdigest()

    # -- derived data, cached per grid -------------------------------------

    def cached(self, key: tuple, compute: Callable[[], Any]) -> Any:
        """Return ``compute()`` memoised under ``key`` in a small per-grid LRU cache.

        Used for inflation, distance fields, components and any per-map
        precomputation. Safe to call from several threads (at worst a value is
        computed twice).
        """
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        value = compute()
        with self._lock:
            self._cache[key] = value
            self._cache.move_to_end(key)
            while len(self._cache) > _CACHE_ENTRIES:
                self._cache.popitem(last=False)
        return value

    def memory_bytes(self) -> int:
        """Bytes this grid holds: its cell arrays and every derived array in `cached` [bytes].

        Counts numpy arrays only (what dominates), inside tuples, lists and
        objects of the cache; a view is counted as if it were a copy.

        >>> g = OccupancyGrid(np.zeros((10, 20), bool))
        >>> g.memory_bytes(), (g.distance_field(), g.memory_bytes())[1]
        (200, 1800)
        """
        with self._lock:
            derived = list(self._cache.values())
        cells = self.occupied.nbytes + (0 if self.unknown is None else self.unknown.nbytes)
        return cells + sum(_nbytes(v) for v in derived)

    def blocked(self, *, allow_unknown: bool = False) -> np.ndarray:
        """Boolean (height, width) array of cells a point robot may not enter."""
        if self.unknown is None or allow_unknown:
            return self.occupied
        return self.cached(("blocked",), lambda: self.occupied | self.unknown)

    def distance_field(self, *, allow_unknown: bool = False) -> np.ndarray:
        """Distance [m] from each cell centre to the nearest blocked cell centre.

        Blocked cells hold 0. A grid with no blocked cell holds +inf everywhere.
        Computed once per grid with `scipy.ndimage.distance_transform_edt`.
        """

        def compute() -> np.ndarray:
            blocked = self.blocked(allow_unknown=allow_unknown)
            if not blocked.any():
                return np.full(self.shape, np.inf)
            return ndimage.distance_transform_edt(~blocked) * self.resolution

        return self.cached(("distance", allow_unknown), compute)

    def inflated(self, robot_radius: float = 0.0, *, allow_unknown: bool = False) -> np.ndarray:
        """Cells a disc robot of ``robot_radius`` [m] may not have its centre in.

        A cell is free only if its centre is farther than ``robot_radius`` from
        every blocked cell centre (docs/architecture.md section 2). ``robot_radius`` = 0 gives
        the blocked cells themselves.
        """
        r = float(robot_radius)
        if not np.isfinite(r) or r < 0:
            raise ValueError(f"robot_radius must be a finite number >= 0, got {robot_radius!r}")
        if r == 0:
            return self.blocked(allow_unknown=allow_unknown)

        def compute() -> np.ndarray:
            return np.ascontiguousarray(self.distance_field(allow_unknown=allow_unknown) <= r)

        return self.cached(("inflated", r, allow_unknown), compute)

    def components(self, robot_radius: float = 0.0, *, allow_unknown: bool = False) -> np.ndarray:
        """Connected-component labels (int32, (height, width)) of the free cells.

        0 marks blocked cells. With no corner cutting, two cells joined by an
        8-connected move are also joined through an orthogonal neighbour, so the
        components are the 4-connected ones. Two cells can be linked by a plan
        exactly when they carry the same non-zero label.
        """
        r = float(robot_radius)

        def compute() -> np.ndarray:
            free = ~self.inflated(r, allow_unknown=allow_unknown)
            labels, _ = ndimage.label(free)
            return labels.astype(np.int32, copy=False)

        return self.cached(("components", r, allow_unknown), compute)
