"""Robot-obstacle pairs in range: all pairs densely for small batches, a uniform-grid spatial hash
(compiled with numba) above `DENSE_PAIRS`, so the cost grows with the pairs in range, not N x M.

Positions in the world frame [m]. The control step, the safety layer and the evasion share this one
pair finder. `near_rows` asks the grid a smaller question: which rows have any centre within one reach (the
Zenoh node's look over the other workers' robots, `service.node_peers.NearPeers`, and its exact search).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["DENSE_PAIRS", "near_rows", "pairs"]

#: Above this many robot-obstacle pairs the step culls far pairs with a uniform grid (spatial hash).
DENSE_PAIRS = 4096


def pairs(pos: np.ndarray, centre: np.ndarray, reach: np.ndarray, owner: np.ndarray,
          cull: bool | None) -> tuple[np.ndarray, np.ndarray]:
    """Robot-obstacle pairs (i, j) with robot i within reach[j] [m] of centre[j]; self-pairs removed.

    ``pos`` (N, 2) robots, ``centre`` (M, 2) obstacles [m, world frame], ``reach`` (M,) [m], ``owner`` (M,)
    the robot each obstacle is (-1: none). Dense (every pair, ordered by i then j) up to `DENSE_PAIRS` pairs
    or with ``cull`` False, else the uniform grid (ordered by j, then by cell); one compiled call either way
    (`_dense_pairs`, `_grid_pairs_kernel`: the few numpy calls of the set-up cost more than the search on
    small batches, docs/sharding.md "A tick's fixed part, cut").
    """
    n, m = len(pos), len(centre)
    if n == 0 or m == 0:
        e = np.zeros(0, np.int64)
        return e, e
    pos, centre = np.ascontiguousarray(pos, np.float64), np.ascontiguousarray(centre, np.float64)
    reach, owner = np.ascontiguousarray(reach, np.float64), np.ascontiguousarray(owner, np.int64)
    if cull is False or (cull is None and n * m <= DENSE_PAIRS):
        return _dense_pairs(pos, centre, reach, owner)
    return _grid_pairs_kernel(pos, centre, reach, owner)


def near_rows(rows: np.ndarray, centre: np.ndarray, reach: float) -> np.ndarray:
    """Indices (ascending, int64) of the ``rows`` whose position ``rows[:, 0:2]`` is within ``reach`` [m]
    of some ``centre`` (M, 2) [m, world frame]: exactly ``np.unique(pairs(rows[:, :2], centre,
    np.full(M, reach), np.full(M, -1), None)[0])``, the same test ``dx * dx + dy * dy <= reach * reach``
    with ``dx = row - centre``, in one compiled call (`_near_rows`: a grid over the centres, each row's
    search stopping at its first centre in range). ``rows`` (N, >= 2), any further columns ignored;
    ``reach`` >= 0 (NaN or negative: no row).

    The node's look at another worker's message searched every pair in range with `pairs` and kept the
    distinct rows (`np.unique`): four numpy calls around the search and every pair written out, for a
    question with one bit per row (docs/sharding.md, scale6).
    """
    rows = np.ascontiguousarray(rows, np.float64)
    centre = np.ascontiguousarray(centre, np.float64)
    if rows.ndim != 2 or rows.shape[1] < 2 or centre.ndim != 2 or centre.shape[1] != 2:
        raise ValueError(f"rows (N, >= 2) and centre (M, 2), got {rows.shape} and {centre.shape}")
    reach = float(reach)
    if len(rows) == 0 or len(centre) == 0 or not reach >= 0.0:  # NaN or negative: nothing is in range
        return np.zeros(0, np.int64)
    return _near_rows(rows, centre, reach)


@numba.njit(cache=True, nogil=True)
def _near_rows(rows, centre, reach):  # pragma: no cover - compiled
    n, m = rows.shape[0], centre.shape[0]
    hit = np.zeros(n, np.bool_)
    r2 = reach * reach
    if reach == np.inf or n * m <= DENSE_PAIRS:
        # every pair until the first in range (an infinite reach: every finite distance is)
        for i in range(n):
            for j in range(m):
                dx = rows[i, 0] - centre[j, 0]
                dy = rows[i, 1] - centre[j, 1]
                if dx * dx + dy * dy <= r2:
                    hit[i] = True
                    break
    else:
        # a grid over the finite centres (a centre or row not finite is in range of nothing finite)
        keep = np.empty(m, np.int64)
        k = 0
        for j in range(m):
            if centre[j, 0] - centre[j, 0] == 0.0 and centre[j, 1] - centre[j, 1] == 0.0:
                keep[k] = j
                k += 1
        if k == 0:
            return np.zeros(0, np.int64)
        pts = np.empty((k, 2), np.float64)
        for q in range(k):
            pts[q, 0], pts[q, 1] = centre[keep[q], 0], centre[keep[q], 1]
        lo0, lo1, hi0, hi1 = pts[0, 0], pts[0, 1], pts[0, 0], pts[0, 1]
        for q in range(1, k):
            lo0, lo1 = min(lo0, pts[q, 0]), min(lo1, pts[q, 1])
            hi0, hi1 = max(hi0, pts[q, 0]), max(hi1, pts[q, 1])
        s0, s1 = max(hi0 - lo0, 1e-9), max(hi1 - lo1, 1e-9)
        h = max(reach, 0.25, np.sqrt(s0 * s1 / (4.0 * k)))
        nx = int(s0 // h) + 1
        ny = int(s1 // h) + 1
        start, members = _bin(pts, lo0, lo1, h, nx, ny)
        for i in range(n):
            x, y = rows[i, 0], rows[i, 1]
            # not finite, or outside the centres' box grown by the reach: no centre is in range
            if not (x + reach >= lo0 and x - reach <= hi0 and y + reach >= lo1 and y - reach <= hi1):
                continue
            cx0 = max(int((x - reach - lo0) // h), 0)
            cx1 = min(int((x + reach - lo0) // h), nx - 1)
            cy0 = max(int((y - reach - lo1) // h), 0)
            cy1 = min(int((y + reach - lo1) // h), ny - 1)
            found = False
            for cy in range(cy0, cy1 + 1):
                for cx in range(cx0, cx1 + 1):
                    c = cy * nx + cx
                    for q in range(start[c], start[c + 1]):
                        j = members[q]
                        dx = x - pts[j, 0]
                        dy = y - pts[j, 1]
                        if dx * dx + dy * dy <= r2:
                            found = True
                            break
                    if found:
                        break
                if found:
                    break
            hit[i] = found
    return np.flatnonzero(hit)


@numba.njit(cache=True, nogil=True)
def _dense_pairs(pos, centre, reach, owner):  # pragma: no cover - compiled
    # every pair, in the order (i, j) of the dense numpy test it replaces: d.d <= reach^2, owner != i
    n, m = pos.shape[0], centre.shape[0]
    ii = np.empty(n * m, np.int64)
    jj = np.empty(n * m, np.int64)
    k = 0
    for i in range(n):
        for j in range(m):
            dx = pos[i, 0] - centre[j, 0]
            dy = pos[i, 1] - centre[j, 1]
            r = reach[j]
            if dx * dx + dy * dy <= r * r and owner[j] != i:
                ii[k] = i
                jj[k] = j
                k += 1
    return ii[:k], jj[:k]


@numba.njit(cache=True, nogil=True)
def _grid_pairs_kernel(pos, centre, reach, owner):  # pragma: no cover - compiled
    # the numpy set-up it replaced (tests/planning/test_spatial_hash.py keeps it as the reference) in one
    # compiled call: the same cell size, grid and scan, so the same pairs, in the same order
    n = pos.shape[0]
    lo0, lo1, hi0, hi1 = pos[0, 0], pos[0, 1], pos[0, 0], pos[0, 1]
    for i in range(1, n):
        lo0, lo1 = min(lo0, pos[i, 0]), min(lo1, pos[i, 1])
        hi0, hi1 = max(hi0, pos[i, 0]), max(hi1, pos[i, 1])
    uniform = True
    for j in range(1, reach.shape[0]):
        if reach[j] != reach[0]:
            uniform = False
            break
    h = reach[0] if uniform else np.median(reach)
    h = max(h, 0.25)
    s0, s1 = max(hi0 - lo0, 1e-9), max(hi1 - lo1, 1e-9)
    h = max(h, np.sqrt(s0 * s1 / (4.0 * n)))
    nx = int(s0 // h) + 1
    ny = int(s1 // h) + 1
    return _collect(pos, centre, reach, owner, lo0, lo1, h, nx, ny)


@numba.njit(cache=True, nogil=True)
def _collect(pos, centre, reach, owner, x0, y0, h, nx, ny):  # pragma: no cover - compiled
    """The pairs of the grid of cell ``h`` [m], ``nx`` x ``ny`` cells from (``x0``, ``y0``): binned, then
    scanned by each obstacle's circle into arrays sized 16 per robot and obstacle, scanned again into the
    exact size when they did not fit (the first pass counted them all)."""
    start, members = _bin(pos, x0, y0, h, nx, ny)
    cap = 16 * (centre.shape[0] + pos.shape[0])
    while True:
        ii = np.empty(cap, np.int64)
        jj = np.empty(cap, np.int64)
        k = _scan(pos, centre, reach, owner, x0, y0, h, nx, ny, start, members, ii, jj)
        if k <= cap:
            return ii[:k], jj[:k]
        cap = k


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

