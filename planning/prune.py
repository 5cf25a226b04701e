"""Line-of-sight test and the seed paper's greedy waypoint pruning (section 3.2)."""

from __future__ import annotations

import numba
import numpy as np

from planning.grid import OccupancyGrid

__all__ = ["line_of_sight", "prune"]


@numba.njit(cache=True, nogil=True)
def _los(blocked, i0, j0, i1, j1):  # pragma: no cover - compiled
    """True if the segment between the centres of two cells touches no blocked cell.

    Supercover traversal: every cell the segment enters is checked, and where it
    passes exactly through a cell corner all four cells around that corner are.
    """
    H, W = blocked.shape
    dx = abs(i1 - i0)
    dy = abs(j1 - j0)
    sx = 1 if i1 > i0 else -1
    sy = 1 if j1 > j0 else -1
    x = i0
    y = j0
    if blocked[y, x]:
        return False
    err = dx - dy
    dx2 = 2 * dx
    dy2 = 2 * dy
    while x != i1 or y != j1:
        if err > 0:
            x += sx
            err -= dy2
        elif err < 0:
            y += sy
            err += dx2
        else:
            # through a corner: both side cells are touched too
            if blocked[y, x + sx] or blocked[y + sy, x]:
                return False
            x += sx
            y += sy
            err += dx2 - dy2
        if x < 0 or y < 0 or x >= W or y >= H or blocked[y, x]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _prune(blocked, ii, jj):  # pragma: no cover - compiled
    n = ii.shape[0]
    keep = np.empty(n, np.int64)
    keep[0] = 0
    m = 1
    k = 0
    while k < n - 1:
        nxt = k + 1
        while nxt + 1 < n and _los(blocked, ii[k], jj[k], ii[nxt + 1], jj[nxt + 1]):
            nxt += 1
        keep[m] = nxt
        m += 1
        k = nxt
    return keep[:m]


def line_of_sight(grid: OccupancyGrid, a, b, *, robot_radius: float = 0.0, allow_unknown: bool = False) -> bool:
    """True if the segment between the centres of cells ``a`` and ``b`` (i, j) is clear.

    A segment is clear when it crosses no blocked cell of the grid inflated by
    ``robot_radius`` [m], touching a blocked cell's corner included.

    >>> import numpy as np
    >>> occ = np.zeros((3, 3), bool); occ[1, 1] = True
    >>> g = OccupancyGrid(occ)
    >>> line_of_sight(g, (0, 0), (2, 0)), line_of_sight(g, (0, 0), (2, 2))
    (True, False)
    """
    blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
    (i0, j0), (i1, j1) = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
    if not (grid.in_bounds(i0, j0) and grid.in_bounds(i1, j1)):
        return False
    return bool(_los(blocked, i0, j0, i1, j1))


def prune(grid: OccupancyGrid, path, robot_radius: float = 0.0, *, allow_unknown: bool = False) -> list[tuple[int, int]]:
    """Greedy line-of-sight pruning of a cell path (seed paper section 3.2).

    From the current waypoint, walk forward along the path while the next
    waypoint is still in line of sight; jump to the last one that was, repeat
    until the goal. Start and goal are kept.

    Parameters
    ----------
    grid : OccupancyGrid
        The map, inflated by ``robot_radius`` [m] for the line-of-sight test.
    path : sequence of (int, int)
        Cells (i, j), start to goal, each consecutive pair in line of sight
        (as every A* path is).

    Returns
    -------
    list of (int, int)
        The kept cells, a sub-sequence of ``path``.

    >>> import numpy as np
    >>> g = OccupancyGrid(np.zeros((3, 5), bool))
    >>> prune(g, [(0, 0), (1, 1), (2, 1), (3, 1), (4, 2)])
    [(0, 0), (4, 2)]
    """
    cells = [(int(i), int(j)) for i, j in path]
    if len(cells) <= 2:
        return cells
    blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
    arr = np.asarray(cells, dtype=np.int64)
    keep = _prune(blocked, arr[:, 0].copy(), arr[:, 1].copy())
    return [cells[k] for k in keep]
