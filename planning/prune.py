"""Line-of-sight test and the seed paper's greedy waypoint pruning (section 3.2).

A segment between two cell centres is *in line of sight* when it touches no
blocked cell of the (inflated) grid: no blocked cell's closed square, so a
segment that passes exactly through the corner shared by a blocked cell and
three free ones is blocked too. The test walks every cell the segment enters
(a supercover traversal in integer arithmetic, exact for cell centres) and, at
each exact corner crossing, also checks the two side cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numba
import numpy as np

from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid

__all__ = ["PRUNE_METHODS", "invalid_waypoints", "line_of_sight", "prune", "prune_arrays"]

PruneMethod = Literal["greedy", "farthest", "shortest"]

#: Pruning variants, in increasing cost and quality (see `prune`).
PRUNE_METHODS: tuple[str, ...] = ("greedy", "farthest", "shortest")


@numba.njit(cache=True, nogil=True)
def _los(blocked, i0, j0, i1, j1):  # pragma: no cover - compiled
    """True if the segment between the centres of cells (i0, j0) and (i1, j1) touches no blocked cell.

    With the segment's centre-to-centre steps dx, dy, the next vertical cell
    border is crossed before the next horizontal one exactly when
    ``err = (1 + 2 ky) dx - (1 + 2 kx) dy > 0`` (kx, ky: borders crossed so far);
    ``err == 0`` is an exact corner crossing, where both side cells are touched.
    Both end cells must lie on the grid; the cells in between then do too.
    """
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
            if blocked[y, x + sx] or blocked[y + sy, x]:
                return False
            x += sx
            y += sy
            err += dx2 - dy2
        if blocked[y, x]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _prune_greedy(blocked, ii, jj):  # pragma: no cover - compiled
    # The paper's walk: from waypoint k, advance while the next waypoint is still
    # visible; the last visible one becomes the next kept waypoint.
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


@numba.njit(cache=True, nogil=True)
def _prune_farthest(blocked, ii, jj):  # pragma: no cover - compiled
    # From waypoint k, the farthest later waypoint in sight, even past hidden ones:
    # scan back from the goal and stop at the first visible one.
    n = ii.shape[0]
    keep = np.empty(n, np.int64)
    keep[0] = 0
    m = 1
    k = 0
    while k < n - 1:
        nxt = k + 1
        for c in range(n - 1, k + 1, -1):
            if _los(blocked, ii[k], jj[k], ii[c], jj[c]):
                nxt = c
                break
        keep[m] = nxt
        m += 1
        k = nxt
    return keep[:m]


@numba.njit(cache=True, nogil=True)
def _prune_shortest(blocked, ii, jj):  # pragma: no cover - compiled
    # Shortest polyline through a sub-sequence of the waypoints: dynamic programme
    # over the DAG "waypoint a sees later waypoint b". Ties keep fewer waypoints.
    n = ii.shape[0]
    best = np.full(n, np.inf)
    hops = np.zeros(n, np.int64)
    parent = np.full(n, -1, np.int64)
    best[0] = 0.0
    for b in range(1, n):
        # the path's own step is always allowed, so a broken input stays a path
        a = b - 1
        best[b] = best[a] + np.hypot(ii[b] - ii[a], jj[b] - jj[a])
        hops[b] = hops[a] + 1
        parent[b] = a
        for a in range(b - 2, -1, -1):
            d = best[a] + np.hypot(ii[b] - ii[a], jj[b] - jj[a])
            better = d < best[b] - 1e-9 or (d <= best[b] + 1e-9 and hops[a] + 1 < hops[b])
            if better and _los(blocked, ii[a], jj[a], ii[b], jj[b]):
                best[b] = d
                hops[b] = hops[a] + 1
                parent[b] = a
    m = hops[n - 1] + 1
    keep = np.empty(m, np.int64)
    c = n - 1
    for k in range(m - 1, -1, -1):
        keep[k] = c
        c = parent[c]
    return keep


def _cells(grid: OccupancyGrid, points, what: str) -> np.ndarray:
    """(K, 2) int64 array of on-grid cells (i, j), or `InvalidRequest` naming the bad one."""
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidRequest(f"{what} must be a sequence of (i, j) cells: {exc}") from exc
    if arr.size == 0:
        return np.empty((0, 2), np.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidRequest(f"{what} must be a sequence of (i, j) cells, got shape {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1) | (arr != np.round(arr)).any(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise InvalidRequest(f"{what}[{k}] = {tuple(arr[k].tolist())} is not an integer cell (i, j)")
    cells = arr.astype(np.int64)
    out = (cells[:, 0] < 0) | (cells[:, 1] < 0) | (cells[:, 0] >= grid.width) | (cells[:, 1] >= grid.height)
    if out.any():
        k = int(np.argmax(out))
        raise InvalidRequest(f"{what}[{k}] = {tuple(cells[k].tolist())} is outside the "
                             f"{grid.width} x {grid.height} map")
    return cells


def line_of_sight(grid: OccupancyGrid, a, b, *, robot_radius: float = 0.0,
                  allow_unknown: bool = False) -> bool:
    """True if the segment between the centres of cells ``a`` and ``b`` is clear.

    Parameters
    ----------
    grid : OccupancyGrid
        The map.
    a, b : tuple of int
        Cells (i, j). A cell off the grid is never in sight.
    robot_radius : float
        Robot radius [m]: the test runs on the grid inflated by it.
    allow_unknown : bool
        Treat unknown cells as free.

    Returns
    -------
    bool
        True when the segment touches no blocked cell of the inflated grid,
        its corners included (both end cells must be free).

    Examples
    --------
    A segment through the corner of a blocked cell is not clear:

    >>> occ = np.zeros((3, 3), bool); occ[1, 1] = True
    >>> g = OccupancyGrid(occ)
    >>> line_of_sight(g, (0, 0), (2, 0)), line_of_sight(g, (0, 0), (2, 2)), line_of_sight(g, (1, 0), (2, 2))
    (True, False, False)
    """
    blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
    (i0, j0), (i1, j1) = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
    if not (grid.in_bounds(i0, j0) and grid.in_bounds(i1, j1)):
        return False
    return bool(_los(blocked, i0, j0, i1, j1))


_KERNELS = {"greedy": _prune_greedy, "farthest": _prune_farthest, "shortest": _prune_shortest}


def prune(grid: OccupancyGrid, path: Sequence[tuple[int, int]], robot_radius: float = 0.0, *,
          allow_unknown: bool = False, method: PruneMethod = "greedy") -> list[tuple[int, int]]:
    """Drop redundant waypoints of a cell path by line of sight (seed paper section 3.2).

    Parameters
    ----------
    grid : OccupancyGrid
        The map; the line-of-sight test runs on it inflated by ``robot_radius``.
    path : sequence of (int, int)
        Cells (i, j), start to goal, as `plan` returns them.
    robot_radius : float
        Robot radius [m].
    allow_unknown : bool
        Treat unknown cells as free.
    method : {"greedy", "farthest", "shortest"}
        ``"greedy"`` (default) is the paper's walk: from the current waypoint,
        go forward along the path while the next waypoint is still in line of
        sight, keep the last one that is, repeat from it until the goal; it
        stops at the first hidden waypoint. ``"farthest"`` jumps instead to the
        farthest later waypoint in sight, even past hidden ones. ``"shortest"``
        keeps the sub-sequence of waypoints whose polyline is shortest (every
        pair in sight; a dynamic programme, quadratic in the path length).

    Returns
    -------
    list of (int, int)
        The kept cells: a sub-sequence of ``path`` that keeps its start and
        goal. If every step of ``path`` is in line of sight (true of A* paths),
        so is every segment of the result, and the result is never longer.
        A step of ``path`` that is not in sight is kept as it is.

    Raises
    ------
    InvalidRequest
        A waypoint is not an integer cell on the grid, or ``method`` is unknown.

    Notes
    -----
    "Greedy" reproduces the paper's Tables 1 and 2 measure; "shortest" is the
    best any of these can do with the path's own cells as vertices.
    ``lodestar bench prune`` compares all three with the any-angle optimum.

    References
    ----------
    The seed paper, section 3.2 (line-of-sight pruning of A* waypoints).

    Examples
    --------
    >>> g = OccupancyGrid(np.zeros((3, 5), bool))
    >>> prune(g, [(0, 0), (1, 1), (2, 1), (3, 1), (4, 2)])
    [(0, 0), (4, 2)]
    >>> occ = np.zeros((3, 3), bool); occ[1, 1] = True
    >>> prune(OccupancyGrid(occ), [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)])
    [(0, 0), (2, 0), (2, 2)]
    """
    if method not in _KERNELS:
        raise InvalidRequest(f"prune method must be one of {', '.join(PRUNE_METHODS)}, got {method!r}")
    cells = _cells(grid, path, "path")
    out = list(map(tuple, cells.tolist()))  # python ints; 7x faster than a loop over numpy rows
    if len(out) <= 2:
        return out
    blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
    keep = _KERNELS[method](blocked, np.ascontiguousarray(cells[:, 0]), np.ascontiguousarray(cells[:, 1]))
    return [out[k] for k in keep]


def prune_arrays(blocked: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> list[tuple[int, int]]:
    """`prune` (``"greedy"``) of a cell path given as two int64 arrays (K,) of on-grid cells (i, j), on the
    inflated grid ``blocked`` (H, W) bool: the same kept cells, without the checks and conversions of a
    sequence of tuples (for a caller whose cells come from a search on that grid,
    `planning.traffic.routing`)."""
    il, jl = ii.tolist(), jj.tolist()
    if len(il) <= 2:
        return list(zip(il, jl, strict=True))
    keep = _prune_greedy(blocked, np.ascontiguousarray(ii, np.int64), np.ascontiguousarray(jj, np.int64))
    return [(il[k], jl[k]) for k in keep.tolist()]


@numba.njit(cache=True, nogil=True)
def _mark_hidden_steps(blocked, ii, jj, bad):  # pragma: no cover - compiled
    # in path order: a step k-1 -> k out of sight from a still-valid waypoint k-1 marks waypoint k
    for k in range(1, ii.shape[0]):
        if not bad[k] and not bad[k - 1] and not _los(blocked, ii[k - 1], jj[k - 1], ii[k], jj[k]):
            bad[k] = True


def invalid_waypoints(grid: OccupancyGrid, path, robot_radius: float = 0.0, *,
                      allow_unknown: bool = False) -> list[int]:
    """Indices of the waypoints that make a cell path undrivable, in increasing order.

    Waypoint k is invalid when it lies off the grid, when its cell is blocked
    on the grid inflated by ``robot_radius`` [m], or when the segment from
    waypoint k-1 to it is not in line of sight while waypoint k-1 is valid
    (decided in path order, so only the first of consecutive hidden steps is
    reported). An empty list means the whole path is drivable.

    Parameters
    ----------
    grid : OccupancyGrid
        The map.
    path : sequence of (int, int)
        Cells (i, j); they may lie off the grid.

    >>> occ = np.zeros((3, 3), bool); occ[1, 1] = True
    >>> invalid_waypoints(OccupancyGrid(occ), [(0, 0), (2, 0), (2, 2), (0, 0), (5, 0)])
    [3, 4]
    """
    cells = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    ii, jj = np.ascontiguousarray(cells[:, 0]), np.ascontiguousarray(cells[:, 1])
    inside = (ii >= 0) & (ii < grid.width) & (jj >= 0) & (jj < grid.height)
    blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
    bad = ~inside
    bad[inside] = blocked[jj[inside], ii[inside]]
    _mark_hidden_steps(blocked, ii, jj, bad)
    return np.flatnonzero(bad).tolist()
