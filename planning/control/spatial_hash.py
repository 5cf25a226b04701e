"""Robot-obstacle pairs in range: all pairs densely for small batches, a uniform-grid spatial hash
(compiled with numba) above `DENSE_PAIRS`, so the cost grows with the pairs in range, not N x M.

Positions in the world frame [m]. The control step, the safety layer and the evasion share this one
pair finder.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["DENSE_PAIRS", "pairs"]

#: Above this many robot-obstacle pairs the step culls far pairs with a uniform grid (spatial hash).
DENSE_PAIRS = 4096


def pairs(pos: np.ndarray, centre: np.ndarray, reach: np.ndarray, owner: np.ndarray,
          cull: bool | None) -> tuple[np.ndarray, np.ndarray]:
    """Robot-obstacle pairs (i, j) with robot i within reach[j] [m] of centre[j]; self-pairs removed."""
    n, m = len(pos), len(centre)
    if n == 0 or m == 0:
        e = np.zeros(0, np.int64)
        return e, e
    if cull is False or (cull is None and n * m <= DENSE_PAIRS):
        ii, jj = np.divmod(np.arange(n * m, dtype=np.int64), m)
        d = pos[ii] - centre[jj]
        keep = (np.einsum("pk,pk->p", d, d) <= reach[jj] ** 2) & (owner[jj] != ii)
        return ii[keep], jj[keep]
    return _grid_pairs(np.ascontiguousarray(pos), np.ascontiguousarray(centre), np.ascontiguousarray(reach),
                       np.ascontiguousarray(owner))


def _grid_pairs(pos, centre, reach, owner):
    """Pairs via a uniform grid over the robots (cell = median reach), scanned by each obstacle's circle."""
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    # one reach for all (robots of one radius): its median without np.median's ~60 us
    h = max(float(reach[0]) if (reach == reach[0]).all() else float(np.median(reach)), 0.25)
    # at most ~4 cells per robot, so sparse fleets on huge maps do not allocate huge grids
    span = np.maximum(hi - lo, 1e-9)
    h = max(h, float(np.sqrt(span[0] * span[1] / (4.0 * len(pos)))))
    nx = int(span[0] // h) + 1
    ny = int(span[1] // h) + 1
    x0, y0 = float(lo[0]), float(lo[1])
    start, members = _bin(pos, x0, y0, h, nx, ny)
    cap = 16 * (len(centre) + len(pos))
    while True:
        ii = np.empty(cap, np.int64)
        jj = np.empty(cap, np.int64)
        k = _scan(pos, centre, reach, owner, x0, y0, h, nx, ny, start, members, ii, jj)
        if k <= cap:
            return ii[:k], jj[:k]
        cap = k  # the first pass counted them all: the second fits exactly


@numba.njit(cache=True, nogil=True)
def _bin(pos, x0, y0, h, nx, ny):  # pragma: no cover - compiled
    n = pos.shape[0]
    cell = np.empty(n, np.int64)
    for i in range(n):
        cx = min(max(int((pos[i, 0] - x0) // h), 0), nx - 1)
        cy = min(max(int((pos[i, 1] - y0) // h), 0), ny - 1)
        cell[i] = cy * nx + cx
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for i in range(n):
        members[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return start, members


@numba.njit(cache=True, nogil=True)
def _scan(pos, centre, reach, owner, x0, y0, h, nx, ny, start, members, out_i,
          out_j):  # pragma: no cover - compiled
    # Writes pairs while they fit and always counts them all; the caller retries if they did not fit.
    m = centre.shape[0]
    cap = out_i.shape[0]
    k = 0
    for j in range(m):
        r = reach[j]
        r2 = r * r
        cx0 = max(int((centre[j, 0] - r - x0) // h), 0)
        cx1 = min(int((centre[j, 0] + r - x0) // h), nx - 1)
        cy0 = max(int((centre[j, 1] - r - y0) // h), 0)
        cy1 = min(int((centre[j, 1] + r - y0) // h), ny - 1)
        for cy in range(cy0, cy1 + 1):
            for cx in range(cx0, cx1 + 1):
                c = cy * nx + cx
                for q in range(start[c], start[c + 1]):
                    i = members[q]
                    if i == owner[j]:
                        continue
                    dx = pos[i, 0] - centre[j, 0]
                    dy = pos[i, 1] - centre[j, 1]
                    if dx * dx + dy * dy <= r2:
                        if k < cap:
                            out_i[k] = i
                            out_j[k] = j
                        k += 1
    return k

