"""Test helpers: a scipy grid graph with lodestar's move rules, and a move checker."""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from bench._gridgraph import grid_graph


def dijkstra_length(blocked: np.ndarray, start, goal) -> float:
    """Shortest path length [cells] from cell start=(i, j) to goal, inf if unreachable."""
    W = blocked.shape[1]
    d = dijkstra(grid_graph(blocked), indices=start[1] * W + start[0])
    return float(d[goal[1] * W + goal[0]])


def assert_legal_path(blocked: np.ndarray, path, start, goal) -> None:
    """Every cell free and in the map, ends right, every step one 8-connected move without corner cutting."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    assert len(p) >= 1
    assert tuple(p[0]) == tuple(start) and tuple(p[-1]) == tuple(goal)
    H, W = blocked.shape
    assert ((p[:, 0] >= 0) & (p[:, 0] < W) & (p[:, 1] >= 0) & (p[:, 1] < H)).all()
    assert not blocked[p[:, 1], p[:, 0]].any()
    d = np.diff(p, axis=0)
    assert (np.abs(d).max(axis=1) == 1).all(), "a step is not a single move"
    diag = (d[:, 0] != 0) & (d[:, 1] != 0)
    a = p[:-1][diag]
    b = p[1:][diag]
    assert not blocked[a[:, 1], b[:, 0]].any(), "corner cut"
    assert not blocked[b[:, 1], a[:, 0]].any(), "corner cut"


def steps_length(path) -> float:
    """Length [cells] of a cell path from its moves."""
    d = np.abs(np.diff(np.asarray(path, dtype=float).reshape(-1, 2), axis=0))
    return float(np.hypot(d[:, 0], d[:, 1]).sum())
