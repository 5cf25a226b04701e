"""The scipy reference for grid shortest paths: lodestar's move rules as a sparse graph.

Used by the peer benchmark (scipy's Dijkstra as a peer) and by the tests (as an oracle).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix

__all__ = ["MOVES", "grid_graph"]

MOVES = [(1, 0, 1.0), (0, 1, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0))]


def grid_graph(blocked: np.ndarray):
    """Sparse (H*W, H*W) graph: 8-connected, costs 1 and sqrt(2), no corner cutting; node = j * W + i."""
    H, W = blocked.shape
    free = ~blocked
    rows, cols, vals = [], [], []
    jj, ii = np.mgrid[0:H, 0:W]
    for di, dj, c in MOVES:
        ok = free & (ii + di < W) & (ii + di >= 0) & (jj + dj < H) & (jj + dj >= 0)
        a = np.flatnonzero(ok)
        ai, aj = a % W, a // W
        bi, bj = ai + di, aj + dj
        keep = free[bj, bi]
        if di and dj:
            keep &= free[aj, bi] & free[bj, ai]
        a, b = a[keep], (bj * W + bi)[keep]
        rows += [a, b]
        cols += [b, a]
        vals += [np.full(a.shape, c)] * 2
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    return coo_matrix((v, (r, c)), shape=(H * W, H * W)).tocsr()
