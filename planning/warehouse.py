"""Warehouse maps: rows of racks with two-way aisles and cross aisles, seeded.

`generate_warehouse` lays out a rectangular warehouse from a seed (pure: the
same seed and arguments give the same grid, byte for byte); `boxes_grid`
rasterises axis-aligned boxes the way the bundled map
(``service/data/make_warehouse.py``) always has. World frame in metres,
origin at the lower-left corner of the map, ``occupied[j, i]`` as docs/architecture.md section 2.

Layout of a generated warehouse (x along the racks):

- outer walls of ``wall`` m; a main aisle along the bottom and the top wall;
- rows of double-sided racks ``rack_depth`` m deep running along x, separated
  by two-way aisles exactly ``aisle_width`` m wide; what the rows leave of the
  height widens the two main aisles (each at least ``main_aisle`` m);
- an end aisle on the left, optionally a loading area on the right, and
  ``cross_aisles`` cross aisles of ``cross_aisle_width`` m cutting every row
  into blocks of random length (at least ``min_block`` m);
- a few square columns in the main aisles and pallets in the loading area.

`Warehouse.lanes` are the lines obstacles drive along in the benchmarks and the
demo: up and down every cross aisle and the end aisle, from main aisle to
main aisle, so each crosses every rack aisle.

>>> w = generate_warehouse(3)
>>> w.grid.shape, w.grid.resolution, len(w.aisle_y) >= 4, w.aisle_width
((250, 400), 0.1, True, 2.5)
>>> bool((generate_warehouse(3).grid.occupied == w.grid.occupied).all())
True
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid

__all__ = ["Warehouse", "boxes_grid", "generate_warehouse"]

Box = tuple[float, float, float, float]


def boxes_grid(width: float, height: float, resolution: float, boxes: Iterable[Box]) -> OccupancyGrid:
    """A ``width`` x ``height`` m grid (origin (0, 0)) with boxes ``(x0, y0, x1, y1)`` [m] blocked.

    A box blocks the cells with indices from round(x0 / resolution) to
    round(x1 / resolution) (exclusive), likewise in y: on a grid whose box edges
    fall on cell edges, exactly the cells whose centres lie inside.

    >>> boxes_grid(4, 2, 1.0, [(1, 0, 2, 1)]).occupied.astype(int).tolist()
    [[0, 1, 0, 0], [0, 0, 0, 0]]
    """
    occ = np.zeros((round(height / resolution), round(width / resolution)), bool)
    for x0, y0, x1, y1 in boxes:
        i0, i1 = round(x0 / resolution), round(x1 / resolution)
        j0, j1 = round(y0 / resolution), round(y1 / resolution)
        occ[max(j0, 0):max(j1, 0), max(i0, 0):max(i1, 0)] = True
    return OccupancyGrid(occ, resolution, (0.0, 0.0))


@dataclass(frozen=True)
class Warehouse:
    """A generated warehouse.

    Attributes
    ----------
    grid : OccupancyGrid
    boxes : tuple of (x0, y0, x1, y1)   every blocked box [m] (walls, racks, columns, pallets)
    aisle_y : tuple of float            centre lines [m] of the main and rack aisles, bottom to top
    cross_x : tuple of float            centre lines [m] of the cross aisles and the end aisle
    aisle_width : float                 width [m] of the two-way rack aisles
    lanes : tuple of ((x, y), (x, y))   obstacle lanes [m]: up or down each line of ``cross_x``
    seed : int
    """

    grid: OccupancyGrid
    boxes: tuple[Box, ...]
    aisle_y: tuple[float, ...]
    cross_x: tuple[float, ...]
    aisle_width: float
    lanes: tuple[tuple[tuple[float, float], tuple[float, float]], ...]
    seed: int


def generate_warehouse(seed: int, *, width: float = 40.0, height: float = 25.0, resolution: float = 0.1,
                       aisle_width: float = 2.5, rack_depth: float = 1.0, cross_aisles: int | None = None,
                       cross_aisle_width: float = 2.5, main_aisle: float = 2.5, wall: float = 0.3,
                       min_block: float = 4.0) -> Warehouse:
    """Lay out a warehouse from ``seed`` (see the module docstring).

    Parameters
    ----------
    seed : int
        Seed of `numpy.random.default_rng`: cross aisles' positions, loading
        area, columns and pallets.
    width, height : float
        Outer size [m].
    resolution : float
        [m / cell].
    aisle_width : float
        Width [m] of the two-way aisles between rack rows (exact, up to the cell grid).
    rack_depth : float
        Depth [m] of a double-sided rack row.
    cross_aisles : int, optional
        Number of cross aisles (default: drawn, 1 to 3, as many as fit).
    cross_aisle_width, main_aisle, wall, min_block : float
        Cross aisle width, least main aisle width, wall thickness, least rack
        block length [m].

    Raises
    ------
    InvalidRequest
        If the parameters leave no room for one row of racks or the cross aisles.
    """
    for name, v in (("width", width), ("height", height), ("resolution", resolution),
                    ("aisle_width", aisle_width), ("rack_depth", rack_depth),
                    ("cross_aisle_width", cross_aisle_width), ("main_aisle", main_aisle),
                    ("min_block", min_block)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InvalidRequest(f"{name}: must be a finite number > 0, got {v!r}")
    if not (math.isfinite(wall) and wall >= 0):
        raise InvalidRequest(f"wall: must be a finite number >= 0, got {wall!r}")
    rng = np.random.default_rng(seed)

    def snap(v: float) -> float:
        return round(v / resolution) * resolution

    # rows of racks between the two main aisles
    inner = height - 2 * wall - 2 * main_aisle
    rows = int(math.floor((inner + aisle_width) / (rack_depth + aisle_width) + 1e-9))
    if rows < 1:
        raise InvalidRequest(f"height: {height} m leaves no room for a rack row between two {main_aisle} m "
                             "main aisles")
    used = rows * rack_depth + (rows - 1) * aisle_width
    y0 = snap(wall + main_aisle + 0.5 * (inner - used))
    rack_y = [y0 + k * (rack_depth + aisle_width) for k in range(rows)]
    aisle_y = ([0.5 * (wall + rack_y[0])]
               + [y + rack_depth + 0.5 * aisle_width for y in rack_y[:-1]]
               + [0.5 * (rack_y[-1] + rack_depth + height - wall)])

    # along x: end aisle on the left, rack blocks with cross aisles, optional loading area on the right
    end_aisle = max(cross_aisle_width, 3.0)
    loading = float(rng.choice([0.0, 4.0, 6.0]))
    x_lo, x_hi = snap(wall + end_aisle), snap(width - wall - (loading or end_aisle))
    span = x_hi - x_lo
    fit = int((span - min_block) // (min_block + cross_aisle_width))
    if fit < 0 or (cross_aisles is not None and cross_aisles > fit):
        raise InvalidRequest(f"width: {width} m leaves no room for {cross_aisles or 0} cross aisles and "
                             f"{min_block} m rack blocks")
    k = int(rng.integers(1, min(3, fit) + 1)) if cross_aisles is None and fit >= 1 else (cross_aisles or 0)
    slack = span - k * cross_aisle_width - (k + 1) * min_block
    share = rng.dirichlet(np.ones(k + 1)) * slack
    blocks, x = [], x_lo
    for q in range(k + 1):
        x1 = snap(x + min_block + share[q]) if q < k else x_hi
        blocks.append((x, x1))
        x = snap(x1 + cross_aisle_width)
    cross_x = [0.5 * (wall + x_lo)] + [0.5 * (blocks[q][1] + blocks[q + 1][0]) for q in range(k)]

    boxes: list[Box] = [(0, 0, width, wall), (0, height - wall, width, height), (0, 0, wall, height),
                        (width - wall, 0, width, height)]
    for y in rack_y:
        boxes += [(bx0, y, bx1, y + rack_depth) for bx0, bx1 in blocks]
    # columns in the main aisles, at the ends of the rack blocks next to the cross aisles, 0.4 m square,
    # hugging the racks' line so the main aisles stay passable
    for bx0, _bx1 in blocks[1:]:
        for yc in (snap(rack_y[0] - 1.6), snap(rack_y[-1] + rack_depth + 1.2)):
            if rng.random() < 0.5:
                boxes.append((snap(bx0 - 0.4), yc, bx0, yc + 0.4))
    # pallets in the loading area, away from its walls
    if loading:
        for _ in range(int(rng.integers(1, 4))):
            px = snap(rng.uniform(x_hi + 1.0, width - wall - 2.2))
            py = snap(rng.uniform(rack_y[0], rack_y[-1]))
            boxes.append((px, py, px + 1.2, py + 1.2))
    grid = boxes_grid(width, height, resolution, boxes)
    y_lo, y_hi = aisle_y[0], aisle_y[-1]
    lanes = tuple(((x, y_lo), (x, y_hi)) if q % 2 == 0 else ((x, y_hi), (x, y_lo))
                  for q, x in enumerate(cross_x))
    return Warehouse(grid, tuple(boxes), tuple(aisle_y), tuple(cross_x), float(aisle_width), lanes, int(seed))
