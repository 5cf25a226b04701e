"""Reference any-angle shortest paths on a grid, for judging pruned paths.

The geometry is exactly the one pruned paths live in: a path is a polyline
whose vertices are free cell centres and whose every segment passes the
line-of-sight test of `planning.prune` (no blocked cell of the inflated grid
touched, corners included). `anyangle_path` returns the shortest such path: an
A* search over the visibility graph of *all* free cell centres of the start's
component, each edge's line of sight tested when it could improve a distance.
No vertex set is assumed (such as obstacle-corner cells only), so the result
is exact, and the cost is quadratic in the number of free cells: meant for
small maps (a few thousand free cells), in tests and ``lodestar bench prune``.

A continuous visibility graph over the blocked squares' corners (as
extremitypathfinder builds) solves a different problem: its paths may touch
obstacle corners and bend anywhere, so its optimum is a lower bound that no
cell-centre path reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from planning.prune import _cells, _los

__all__ = ["AnyAngleResult", "anyangle_path"]

#: Largest component searched by default, in free cells.
DEFAULT_MAX_VERTICES = 20_000


@dataclass(frozen=True)
class AnyAngleResult:
    """The shortest cell-centre polyline between two cells.

    Attributes
    ----------
    path : list of (int, int)
        Cells (i, j) of its vertices, start to goal; empty when unreachable.
    length : float
        Its length [cells]; ``inf`` when unreachable.
    """

    path: list[tuple[int, int]]
    length: float


@numba.njit(cache=True, nogil=True)
def _visibility_astar(blocked, ci, cj, s, t):  # pragma: no cover - compiled
    n = ci.shape[0]
    g = np.full(n, np.inf)
    h = np.hypot(ci - ci[t], cj - cj[t]).astype(np.float64)
    parent = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.bool_)
    g[s] = 0.0
    while True:
        u = -1
        fu = np.inf
        for v in range(n):
            if not closed[v] and g[v] + h[v] < fu:
                fu = g[v] + h[v]
                u = v
        if u < 0 or u == t:
            break
        closed[u] = True
        for v in range(n):
            if closed[v]:
                continue
            d = g[u] + np.hypot(ci[v] - ci[u], cj[v] - cj[u])
            if d < g[v] - 1e-12 and _los(blocked, ci[u], cj[u], ci[v], cj[v]):
                g[v] = d
                parent[v] = u
    return g[t], parent


def anyangle_path(grid: OccupancyGrid, start, goal, *, robot_radius: float = 0.0, allow_unknown: bool = False,
                  max_vertices: int = DEFAULT_MAX_VERTICES) -> AnyAngleResult:
    """Shortest polyline from ``start`` to ``goal`` with free cell centres as vertices.

    Parameters
    ----------
    grid : OccupancyGrid
        The map, inflated by ``robot_radius`` [m].
    start, goal : tuple of int
        Cells (i, j).
    robot_radius : float
        Robot radius [m].
    allow_unknown : bool
        Treat unknown cells as free.
    max_vertices : int
        Refuse components with more free cells than this (the search is quadratic).

    Returns
    -------
    AnyAngleResult
        Every segment of ``path`` passes `planning.prune.line_of_sight`; no
        such polyline is shorter. Unreachable goals (or blocked end cells)
        give an empty path and an infinite length.

    Raises
    ------
    InvalidRequest
        ``start`` or ``goal`` off the grid, or the component is larger than
        ``max_vertices``.

    Examples
    --------
    A wall in column 2, rows 0 and 1, to go around (2 + 2 sqrt(5) cells; there
    is more than one shortest path, this returns one of them):

    >>> occ = np.zeros((3, 5), bool); occ[0:2, 2] = True
    >>> r = anyangle_path(OccupancyGrid(occ), (0, 0), (4, 0))
    >>> r.path[0], r.path[-1], round(r.length, 4)
    ((0, 0), (4, 0), 6.4721)
    """
    (si, sj), (gi, gj) = (tuple(int(v) for v in c) for c in _cells(grid, [start, goal], "endpoints"))
    blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
    labels = grid.components(robot_radius, allow_unknown=allow_unknown)
    lab = labels[sj, si]
    if lab == 0 or labels[gj, gi] != lab:
        return AnyAngleResult([], float("inf"))
    if (si, sj) == (gi, gj):
        return AnyAngleResult([(si, sj)], 0.0)
    jj, ii = np.nonzero(labels == lab)
    if len(ii) > max_vertices:
        raise InvalidRequest(f"component of {len(ii)} free cells exceeds max_vertices={max_vertices}")
    index = np.full(grid.shape, -1, np.int64)
    index[jj, ii] = np.arange(len(ii))
    ci, cj = ii.astype(np.int64), jj.astype(np.int64)
    length, parent = _visibility_astar(blocked, ci, cj, index[sj, si], index[gj, gi])
    path = []
    v = index[gj, gi]
    while v >= 0:
        path.append((int(ci[v]), int(cj[v])))
        v = parent[v]
    return AnyAngleResult(path[::-1], float(length))
