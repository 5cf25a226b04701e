"""Grid A*: 8-connected, sqrt(2) diagonals, no corner cutting (DESIGN section 3).

The search loop is compiled with numba; `plan` is the public wrapper that
validates the request, answers unreachable goals from cached connected
components, and turns every failure into a status code.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np

from planning.errors import (
    GoalOccupied,
    GoalOutsideMap,
    NoValidPath,
    PlannerTimedOut,
    PlanningError,
    StartOccupied,
    StartOutsideMap,
)
from planning.grid import OccupancyGrid
from planning.paths import path_length

__all__ = ["PlanResult", "plan"]

Frame = Literal["cell", "world"]
SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one global plan.

    Attributes
    ----------
    path : list of (int, int)
        Cells (i, j) from start to goal inclusive; empty unless status is "OK".
    length : float
        Path length in the frame asked for: cells, or metres for frame="world".
    status : str
        "OK" or an error code of DESIGN section 4.
    expansions : int
        Nodes taken off the open list.
    time_ms : float
        Wall time spent planning [ms].
    frame : str
        "cell" or "world", as requested.
    detail : str
        Human-readable reason when status is not "OK".
    """

    path: list[tuple[int, int]]
    length: float
    status: str
    expansions: int = 0
    time_ms: float = 0.0
    frame: str = "cell"
    detail: str = ""
    resolution: float = field(default=1.0, repr=False)

    @property
    def ok(self) -> bool:
        return self.status == "OK"


@numba.njit(cache=True, nogil=True)
def _astar(blocked, si, sj, gi, gj, max_expansions):  # pragma: no cover - compiled
    H, W = blocked.shape
    n = H * W
    g = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.bool_)
    cap = 1024
    heap_f = np.empty(cap)
    heap_n = np.empty(cap, np.int64)
    size = 0
    s = sj * W + si
    t = gj * W + gi
    g[s] = 0.0
    heap_f[0] = math.hypot(gi - si, gj - sj)
    heap_n[0] = s
    size = 1
    expansions = 0
    di = np.array([1, -1, 0, 0, 1, 1, -1, -1])
    dj = np.array([0, 0, 1, -1, 1, -1, 1, -1])
    dc = np.array([1.0, 1.0, 1.0, 1.0, SQRT2, SQRT2, SQRT2, SQRT2])
    while size > 0:
        u = heap_n[0]
        size -= 1
        if size > 0:
            lf = heap_f[size]
            ln = heap_n[size]
            k = 0
            while True:
                c = 2 * k + 1
                if c >= size:
                    break
                if c + 1 < size and heap_f[c + 1] < heap_f[c]:
                    c += 1
                if heap_f[c] >= lf:
                    break
                heap_f[k] = heap_f[c]
                heap_n[k] = heap_n[c]
                k = c
            heap_f[k] = lf
            heap_n[k] = ln
        if closed[u]:
            continue
        closed[u] = True
        expansions += 1
        if u == t:
            return g[t], parent, expansions, 0
        if max_expansions > 0 and expansions >= max_expansions:
            return np.inf, parent, expansions, 1
        ui = u % W
        uj = u // W
        gu = g[u]
        for d in range(8):
            vi = ui + di[d]
            vj = uj + dj[d]
            if vi < 0 or vj < 0 or vi >= W or vj >= H or blocked[vj, vi]:
                continue
            if d >= 4 and (blocked[uj, vi] or blocked[vj, ui]):
                continue
            v = vj * W + vi
            if closed[v]:
                continue
            ng = gu + dc[d]
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                f = ng + math.hypot(gi - vi, gj - vj)
                if size == cap:
                    cap *= 2
                    nf = np.empty(cap)
                    nn = np.empty(cap, np.int64)
                    nf[:size] = heap_f[:size]
                    nn[:size] = heap_n[:size]
                    heap_f = nf
                    heap_n = nn
                k = size
                size += 1
                while k > 0:
                    p = (k - 1) // 2
                    if heap_f[p] <= f:
                        break
                    heap_f[k] = heap_f[p]
                    heap_n[k] = heap_n[p]
                    k = p
                heap_f[k] = f
                heap_n[k] = v
    return np.inf, parent, expansions, 2


def _to_cell(grid: OccupancyGrid, point, frame: Frame, what: str, outside) -> tuple[int, int]:
    try:
        x, y = (float(v) for v in point)
    except (TypeError, ValueError) as exc:
        raise outside(f"{what} must be two numbers, got {point!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise outside(f"{what} {point!r} is not finite")
    if frame == "world":
        i, j = grid.world_to_cell(x, y)
    else:
        if x != int(x) or y != int(y):
            raise outside(f"{what} {point!r} must be integer cell indices in frame 'cell'")
        i, j = int(x), int(y)
    if not grid.in_bounds(i, j):
        raise outside(f"{what} {tuple(point)} (cell {(i, j)}) is outside the {grid.width} x {grid.height} map")
    return i, j


def plan(
    grid: OccupancyGrid,
    start,
    goal,
    frame: Frame = "cell",
    robot_radius: float = 0.0,
    *,
    allow_unknown: bool = False,
    timeout_ms: float | None = None,
    max_expansions: int | None = None,
) -> PlanResult:
    """Plan a shortest grid path from ``start`` to ``goal``.

    Parameters
    ----------
    grid : OccupancyGrid
        The map; inflated by ``robot_radius`` before the search.
    start, goal : tuple of float
        Cell (i, j) when ``frame="cell"``; world (x, y) [m] when ``frame="world"``.
    frame : {"cell", "world"}
        Frame of ``start``, ``goal`` and of the returned ``length``.
    robot_radius : float
        Robot radius [m]; cells within it of a blocked cell centre are blocked.
    allow_unknown : bool
        Treat unknown cells as free.
    timeout_ms : float, optional
        Planning budget [ms]; exceeding it gives status "TIMEOUT".
    max_expansions : int, optional
        Budget in expanded nodes; exceeding it gives status "TIMEOUT".

    Returns
    -------
    PlanResult
        ``status`` "OK" with the path, or an error code with an empty path.

    Notes
    -----
    A* with the Euclidean heuristic of the seed paper (eq. 9), 8-connected
    moves costing 1 and sqrt(2), and no corner cutting: these rules reproduce
    the MovingAI benchmark optimal lengths exactly.

    Examples
    --------
    >>> import numpy as np
    >>> from planning.grid import OccupancyGrid
    >>> g = OccupancyGrid(np.zeros((3, 4), bool))
    >>> r = plan(g, (0, 0), (3, 2))
    >>> r.status, r.path[0], r.path[-1], round(r.length, 4)
    ('OK', (0, 0), (3, 2), 3.8284)
    """
    t0 = time.perf_counter()
    kw = dict(frame=frame, resolution=grid.resolution)
    try:
        if frame not in ("cell", "world"):
            raise ValueError(f"frame must be 'cell' or 'world', got {frame!r}")
        si, sj = _to_cell(grid, start, frame, "start", StartOutsideMap)
        gi, gj = _to_cell(grid, goal, frame, "goal", GoalOutsideMap)
        blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
        if blocked[sj, si]:
            raise StartOccupied(f"start cell {(si, sj)} is occupied (robot_radius {robot_radius} m)")
        if blocked[gj, gi]:
            raise GoalOccupied(f"goal cell {(gi, gj)} is occupied (robot_radius {robot_radius} m)")
        labels = grid.components(robot_radius, allow_unknown=allow_unknown)
        if labels[sj, si] != labels[gj, gi]:
            raise NoValidPath(f"goal cell {(gi, gj)} is not reachable from start cell {(si, sj)}")
        budget = int(max_expansions) if max_expansions else 0
        cost, parent, expansions, code = _astar(blocked, si, sj, gi, gj, budget)
        if code == 1:
            raise PlannerTimedOut(f"expansion budget of {budget} nodes exhausted")
        if code == 2:
            raise NoValidPath(f"goal cell {(gi, gj)} is not reachable from start cell {(si, sj)}")
        path = _walk_back(parent, grid.width, sj * grid.width + si, gj * grid.width + gi)
        elapsed = (time.perf_counter() - t0) * 1e3
        if timeout_ms is not None and elapsed > timeout_ms:
            raise PlannerTimedOut(f"planning took {elapsed:.1f} ms, over the {timeout_ms} ms budget")
        length = float(cost) * (grid.resolution if frame == "world" else 1.0)
        return PlanResult(path, length, "OK", int(expansions), elapsed, **kw)
    except PlanningError as exc:
        return PlanResult([], 0.0, exc.code, 0, (time.perf_counter() - t0) * 1e3, detail=exc.detail, **kw)


def _walk_back(parent: np.ndarray, width: int, s: int, t: int) -> list[tuple[int, int]]:
    nodes = [t]
    while nodes[-1] != s:
        nodes.append(int(parent[nodes[-1]]))
    nodes.reverse()
    return [(n % width, n // width) for n in nodes]

