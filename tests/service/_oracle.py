"""Independent references for the service tests: scipy's Dijkstra, numpy move checks, sampled sight lines.

Nothing here calls `planning`'s search, pruning or turn counting: the service's
answers are checked against these, never against the library's own output.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.sparse.csgraph import dijkstra

from bench._gridgraph import grid_graph


def inflated(blocked: np.ndarray, radius: float, resolution: float = 1.0) -> np.ndarray:
    """Architecture s. 2: a cell is blocked if its centre is within ``radius`` [m] of a blocked centre."""
    if radius <= 0:
        return blocked.copy()
    return blocked | (distance_transform_edt(~blocked) * resolution <= radius)


def shortest_length(blocked: np.ndarray, start, goal) -> float:
    """Shortest 8-connected path length [cells] without corner cutting (scipy Dijkstra), inf if none."""
    W = blocked.shape[1]
    return float(dijkstra(grid_graph(blocked), indices=start[1] * W + start[0])[goal[1] * W + goal[0]])


def assert_legal(blocked: np.ndarray, path) -> None:
    """Every cell free, every step one 8-connected move that cuts no blocked corner."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    assert not blocked[p[:, 1], p[:, 0]].any()
    d = np.diff(p, axis=0)
    assert (np.abs(d).max(axis=1) == 1).all()
    diag = (d[:, 0] != 0) & (d[:, 1] != 0)
    a, b = p[:-1][diag], p[1:][diag]
    assert not blocked[a[:, 1], b[:, 0]].any() and not blocked[b[:, 1], a[:, 0]].any()


def polyline_length(path) -> float:
    return float(sum(math.dist(a, b) for a, b in zip(path, path[1:], strict=False)))


def turns(path) -> int:
    """Interior points of an integer cell path where the direction changes (exact integer test)."""
    d = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:], strict=False) if tuple(a) != tuple(b)]
    return sum(1 for u, v in zip(d, d[1:], strict=False)
               if u[0] * v[1] - u[1] * v[0] != 0 or u[0] * v[0] + u[1] * v[1] < 0)


def is_subsequence(sub, seq) -> bool:
    it = iter(map(tuple, seq))
    return all(any(tuple(c) == s for s in it) for c in sub)


def crosses_a_blocked_cell(blocked: np.ndarray, a, b, per_cell: int = 64) -> bool:
    """True if the segment between cell centres a and b runs through the inside of a blocked cell.

    Dense samples (``per_cell`` per cell of length); samples within 1e-3 of a
    cell border are skipped, so only clear interior crossings count (a
    necessary condition of the exact rule, which also forbids corner touches).
    """
    n = max(2, int(math.ceil(math.dist(a, b) * per_cell)))
    t = np.linspace(0.0, 1.0, n + 1)
    pts = np.asarray(a, float)[None, :] + t[:, None] * (np.asarray(b, float) - np.asarray(a, float))[None, :]
    frac = pts + 0.5 - np.floor(pts + 0.5)
    inside = ((frac > 1e-3) & (frac < 1 - 1e-3)).all(axis=1)
    c = np.floor(pts[inside] + 0.5).astype(np.int64)
    return bool(blocked[c[:, 1], c[:, 0]].any())
