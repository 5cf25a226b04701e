"""Generate the bundled warehouse map (``warehouse.yaml`` + ``warehouse.pgm``); deterministic.

Layout, in metres (world frame, origin at the lower-left corner of the map):

- 40 x 25 m at 0.1 m per cell (400 x 250 cells), 0.3 m outer walls;
- six rows of double-sided racks, 1.0 m deep, running along x, with 2.5 m
  aisles between them and about 3 m main aisles along the bottom and top walls;
- the racks are cut by two 2.5 m cross aisles and by a 3 m end aisle on the
  left, leaving three rack blocks per row; the right 6 m are a loading area;
- four 0.4 m columns in the main aisles, in line with the cross aisles, and
  two 1.2 m pallets in the loading area.

Run ``python -m service.data.make_warehouse`` to rewrite the files next to this one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planning.grid import OccupancyGrid
from planning.maps import grid_to_ros

RES = 0.1
WIDTH_M, HEIGHT_M = 40.0, 25.0


def _box(occ: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    """Mark the cells whose centres lie in [x0, x1) x [y0, y1) [m] occupied."""
    i0, i1 = round(x0 / RES), round(x1 / RES)
    j0, j1 = round(y0 / RES), round(y1 / RES)
    occ[j0:j1, i0:i1] = True


def warehouse() -> OccupancyGrid:
    """The warehouse grid (origin (0, 0), 0.1 m per cell)."""
    occ = np.zeros((round(HEIGHT_M / RES), round(WIDTH_M / RES)), bool)
    wall = 0.3
    _box(occ, 0, 0, WIDTH_M, wall)
    _box(occ, 0, HEIGHT_M - wall, WIDTH_M, HEIGHT_M)
    _box(occ, 0, 0, wall, HEIGHT_M)
    _box(occ, WIDTH_M - wall, 0, WIDTH_M, HEIGHT_M)
    # racks: x blocks between the left end aisle, two cross aisles and the loading area
    x_blocks = [(3.3, 12.0), (14.5, 22.5), (25.0, 33.7)]
    rack_depth, aisle = 1.0, 2.5
    y = 3.2
    for _ in range(6):
        for x0, x1 in x_blocks:
            _box(occ, x0, y, x1, y + rack_depth)
        y += rack_depth + aisle
    # columns between the rack blocks' ends at the main aisles (0.4 m square)
    for x in (12.8, 23.3):
        for yc in (1.6, 23.0):
            _box(occ, x, yc, x + 0.4, yc + 0.4)
    # pallets in the loading area
    _box(occ, 35.5, 5.0, 36.7, 6.2)
    _box(occ, 36.5, 17.5, 37.7, 18.7)
    return OccupancyGrid(occ, RES, (0.0, 0.0))


def main() -> None:
    here = Path(__file__).resolve().parent
    text, pgm = grid_to_ros(warehouse(), "warehouse.pgm")
    (here / "warehouse.yaml").write_text(text)
    (here / "warehouse.pgm").write_bytes(pgm)
    print(f"wrote {here / 'warehouse.yaml'} and warehouse.pgm ({len(pgm)} bytes)")


if __name__ == "__main__":
    main()
