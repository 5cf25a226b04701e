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

from planning.grid import OccupancyGrid
from planning.maps import grid_to_ros
from planning.warehouse import boxes_grid

RES = 0.1
WIDTH_M, HEIGHT_M = 40.0, 25.0


def warehouse() -> OccupancyGrid:
    """The warehouse grid (origin (0, 0), 0.1 m per cell); `planning.warehouse.generate_warehouse`
    lays out others like it from a seed."""
    wall = 0.3
    boxes = [(0, 0, WIDTH_M, wall), (0, HEIGHT_M - wall, WIDTH_M, HEIGHT_M), (0, 0, wall, HEIGHT_M),
             (WIDTH_M - wall, 0, WIDTH_M, HEIGHT_M)]
    # racks: x blocks between the left end aisle, two cross aisles and the loading area
    x_blocks = [(3.3, 12.0), (14.5, 22.5), (25.0, 33.7)]
    rack_depth, aisle = 1.0, 2.5
    y = 3.2
    for _ in range(6):
        boxes += [(x0, y, x1, y + rack_depth) for x0, x1 in x_blocks]
        y += rack_depth + aisle
    # columns between the rack blocks' ends at the main aisles (0.4 m square)
    for x in (12.8, 23.3):
        for yc in (1.6, 23.0):
            boxes.append((x, yc, x + 0.4, yc + 0.4))
    # pallets in the loading area
    boxes += [(35.5, 5.0, 36.7, 6.2), (36.5, 17.5, 37.7, 18.7)]
    return boxes_grid(WIDTH_M, HEIGHT_M, RES, boxes)


def main() -> None:
    here = Path(__file__).resolve().parent
    text, pgm = grid_to_ros(warehouse(), "warehouse.pgm")
    (here / "warehouse.yaml").write_text(text)
    (here / "warehouse.pgm").write_bytes(pgm)
    print(f"wrote {here / 'warehouse.yaml'} and warehouse.pgm ({len(pgm)} bytes)")


if __name__ == "__main__":
    main()
