"""Compiled search engine behind `planning.astar.plan`: A* and Jump Point Search.

One resumable kernel, `search`, runs either plain A* (every legal neighbour is
a successor) or Jump Point Search (successors are jump points), on a padded
free-cell array so that no move needs a bounds check.

Jump Point Search without corner cutting
----------------------------------------
Moves are 8-connected, straight cost 1, diagonal sqrt(2), and a diagonal move
needs both orthogonal neighbours free. The canonical order among equal-length
paths is "diagonal first". From the pruning rule of Harabor and Grastien [1]_
(a neighbour n of x, reached from parent p, is pruned when some path from p to
n avoiding x is no longer), with no corner cutting this gives:

* diagonal move p -> x: successors are the two straight moves and the diagonal
  move continuing in the same direction; there are no forced neighbours (any
  cell "behind" is reached from p through a free orthogonal cell).
* straight move p -> x, say east: the natural successor is east; if the cell
  north of x is free and the cell north of p is blocked, the moves north and
  north-east are forced (the diagonal p -> north-of-x is illegal). Likewise
  south.

A straight jump stops at the goal or at a cell with a forced neighbour; a
diagonal jump stops at the goal or at a cell from which a straight jump (along
either of its components) stops. Consecutive jump points are joined by a
straight or a pure diagonal segment, so the cell path is recovered exactly.
The test suite checks the result against every MovingAI scenario and against
Dijkstra on random grids.

In JPS mode straight scans run on bit lines of the grid (rows, and columns
transposed), 64 cells per step with no data-dependent branch, as in the
block-based jumps of Harabor and Grastien [2]_; plain A* uses the byte grid.

Node bookkeeping uses the sparse-set trick: a per-cell int32 ``idx`` array
that is never cleared (it may hold garbage) maps a cell to its slot in compact
node arrays, and the slot is valid only if it is in range and the slot's cell
is that cell. The per-cell array can therefore be reused across queries
without an O(cells) reset, and node arrays grow with the nodes touched.

References
----------
.. [1] D. Harabor and A. Grastien, "Online Graph Pruning for Pathfinding on
   Grid Maps", AAAI 2011, doi:10.1609/aaai.v25i1.7994.
.. [2] D. Harabor and A. Grastien, "Improving Jump Point Search", ICAPS 2014,
   doi:10.1609/icaps.v24i1.13633.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.cpython.unsafe.numbers import leading_zeros, trailing_zeros

SQRT2 = math.sqrt(2.0)

#: Kernel return codes.
FOUND, PAUSED, EXHAUSTED, NEED_ROOM = 0, 1, 2, 3

#: Counter slots of the ``cnt`` state array.
N_NODES, HEAP_SIZE, EXPANSIONS, GOAL_NODE = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True, inline="always")
def _jump_straight(free, p, d, side, t, jps):  # pragma: no cover - compiled
    """Steps from cell ``p`` along stride ``d`` to the next jump point; 0 if none."""
    if not jps:
        return 1 if free[p + d] else 0
    n = 0
    # the side cells of the previous step, carried to save two loads a step
    up = free[p + side]
    down = free[p - side]
    while True:
        p += d
        n += 1
        if free[p] == 0:
            return 0
        if p == t:
            return n
        u = free[p + side]
        w = free[p - side]
        if (u and not up) or (w and not down):
            return n
        up = u
        down = w

_ZERO = np.uint64(0)
_ONE = np.uint64(1)
_ALL = ~np.uint64(0)
_S63 = np.uint64(63)


@numba.njit(cache=True, nogil=True, inline="always")
def _scan_fwd(bits, line, s1, s2, pos):  # pragma: no cover - compiled
    """First position c > pos on bit line ``line`` that is blocked or has a forced neighbour.

    ``s1`` and ``s2`` are the two side lines. A forced neighbour at c, moving
    towards larger positions, is a side cell free at c and blocked at c - 1.
    Returns (c, True if c is blocked). 64 cells a step, no data-dependent branch.
    """
    w = pos >> 6
    if w > 0:
        pu = bits[s1, w - 1]
        pd = bits[s2, w - 1]
    else:
        pu = _ZERO
        pd = _ZERO
    mask = (_ALL << np.uint64(pos & 63)) << _ONE
    while True:
        u = bits[s1, w]
        d = bits[s2, w]
        r = bits[line, w]
        forced = (u & ~((u << _ONE) | (pu >> _S63))) | (d & ~((d << _ONE) | (pd >> _S63)))
        stop = (forced | ~r) & mask
        if stop != _ZERO:
            b = trailing_zeros(stop)
            return (w << 6) + b, ((r >> np.uint64(b)) & _ONE) == _ZERO
        mask = _ALL
        pu = u
        pd = d
        w += 1


@numba.njit(cache=True, nogil=True, inline="always")
def _scan_bwd(bits, line, s1, s2, pos):  # pragma: no cover - compiled
    """As `_scan_fwd`, towards smaller positions (forced: side free at c, blocked at c + 1)."""
    w = pos >> 6
    if w + 1 < bits.shape[1]:
        nu = bits[s1, w + 1]
        nd = bits[s2, w + 1]
    else:
        nu = _ZERO
        nd = _ZERO
    mask = (_ALL >> np.uint64(63 - (pos & 63))) >> _ONE
    while True:
        u = bits[s1, w]
        d = bits[s2, w]
        r = bits[line, w]
        forced = (u & ~((u >> _ONE) | (nu << _S63))) | (d & ~((d >> _ONE) | (nd << _S63)))
        stop = (forced | ~r) & mask
        if stop != _ZERO:
            b = 63 - leading_zeros(stop)
            return (w << 6) + b, ((r >> np.uint64(b)) & _ONE) == _ZERO
        mask = _ALL
        nu = u
        nd = d
        w -= 1


@numba.njit(cache=True, nogil=True, inline="always")
def _jump_line(rows, cols, xi, xj, dx, dy, ti, tj):  # pragma: no cover - compiled
    """Steps from padded cell (xi, xj) along the straight move (dx, dy) to the next jump point; 0 if none."""
    if dy == 0:
        if dx > 0:
            c, blocked = _scan_fwd(rows, xj, xj + 1, xj - 1, xi)
            if tj == xj and xi < ti <= c:
                return ti - xi
            return 0 if blocked else c - xi
        c, blocked = _scan_bwd(rows, xj, xj + 1, xj - 1, xi)
        if tj == xj and c <= ti < xi:
            return xi - ti
        return 0 if blocked else xi - c
    if dy > 0:
        c, blocked = _scan_fwd(cols, xi, xi + 1, xi - 1, xj)
        if ti == xi and xj < tj <= c:
            return tj - xj
        return 0 if blocked else c - xj
    c, blocked = _scan_bwd(cols, xi, xi + 1, xi - 1, xj)
    if ti == xi and c <= tj < xj:
        return xj - tj
    return 0 if blocked else xj - c


@numba.njit(cache=True, nogil=True)
def _jump_diag_bits(free, rows, cols, p, xi, xj, dx, dy, W2, ti, tj):  # pragma: no cover - compiled
    """Diagonal steps from padded cell p = (xi, xj) along (dx, dy) to the next jump point; 0 if none."""
    dyw = dy * W2
    d = dx + dyw
    n = 0
    while True:
        if free[p + dx] == 0 or free[p + dyw] == 0 or free[p + d] == 0:
            return 0
        p += d
        xi += dx
        xj += dy
        n += 1
        if xi == ti and xj == tj:
            return n
        if _jump_line(rows, cols, xi, xj, dx, 0, ti, tj) or _jump_line(rows, cols, xi, xj, 0, dy, ti, tj):
            return n


@numba.njit(cache=True, nogil=True)
def _jump_diag(free, p, dx, dyw, W2, t, jps):  # pragma: no cover - compiled
    """Diagonal steps from ``p`` (columns ``dx``, rows stride ``dyw``) to the next jump point; 0 if none."""
    d = dx + dyw
    n = 0
    while True:
        if free[p + dx] == 0 or free[p + dyw] == 0 or free[p + d] == 0:
            return 0
        p += d
        n += 1
        if not jps or p == t:
            return n
        if _jump_straight(free, p, dx, W2, t, jps) or _jump_straight(free, p, dyw, 1, t, jps):
            return n


@numba.njit(cache=True, nogil=True, inline="always")
def _h(qi, qj, ti, tj, heur):  # pragma: no cover - compiled
    dx = abs(qi - ti)
    dy = abs(qj - tj)
    if heur == 0:
        return math.sqrt(dx * dx + dy * dy)
    if dx > dy:
        return dx + (SQRT2 - 1.0) * dy
    return dy + (SQRT2 - 1.0) * dx


@numba.njit(cache=True, nogil=True, inline="always")
def _less(f1, h1, f2, h2):  # pragma: no cover - compiled
    # Equal f: prefer the node nearer the goal (larger g), fewer ties expanded.
    return f1 < f2 or (f1 == f2 and h1 < h2)


# _nrt=False: no reference counting in the loop. With it, numba's atomic
# incref/decref of the array arguments of the inlined scans took about half of
# the search time; the kernel allocates nothing, the driver grows its arrays.
@numba.njit(cache=True, nogil=True, _nrt=False)
def search(
    free, rows, cols, W2, s, t, idx, ncell, ng, npar, nclosed, hf, hh, hn, cnt, budget, jps, heur,
    lm, lcols, lmt, lunit, margin, succ,
):  # pragma: no cover
    """Run (or resume) the search for at most ``budget`` expansions (<= 0: no limit).

    Parameters
    ----------
    free : ndarray of shape (H2 * W2,), dtype uint8
        Padded grid, flattened; 1 where free. The border ring is 0.
    rows, cols : ndarray of dtype uint64
        The same cells as bit lines: rows[j] holds padded row j (bit i of
        word i // 64 set where free), cols[i] padded column i.
    W2 : int
        Padded width (map width + 2).
    s, t : int
        Padded flat indices of start and goal.
    idx : ndarray of shape (H2 * W2,), dtype int32
        Cell -> node slot (sparse set; contents may be garbage).
    ncell, ng, npar, nclosed : ndarray
        Node arrays: cell, g [cells], parent slot, closed flag.
    hf, hh, hn : ndarray
        Binary heap: f, h, node slot.
    cnt : ndarray of int64
        Counters (N_NODES, HEAP_SIZE, EXPANSIONS, GOAL_NODE), updated in place.
    budget : int
        Expansions allowed in this call.
    jps : bool
        Jump Point Search (True) or plain A*.
    heur : int
        0 Euclidean, 1 octile.
    lm : ndarray of shape (H2 * W2, L), dtype uint16
        Distances from L landmarks to every cell (L may be 0), in ``lunit``
        cells, rounded down.
    lcols : ndarray of shape (A,), dtype int64
        Columns of ``lm`` to consult.
    lmt : ndarray of shape (A,), dtype float64
        Those landmarks' stored distances to the goal (reachable ones).
    lunit : float
        Cells per stored unit.
    succ : ndarray of shape (16,), dtype int64
        Scratch for the successor directions.
    margin : float
        Subtracted from each landmark bound to cover the rounding down, so
        the bound stays admissible; a node is reopened if a shorter path to it
        turns up, so the small inconsistency left cannot cost optimality.

    Returns
    -------
    int
        FOUND, PAUSED (budget spent), EXHAUSTED (no path), or NEED_ROOM: the
        node or heap arrays may overflow in the next expansion; grow them
        (keeping their contents) and call again.
    """
    ti = t % W2
    tj = t // W2
    n_nodes = cnt[N_NODES]
    size = cnt[HEAP_SIZE]
    exp0 = cnt[EXPANSIONS]
    expansions = exp0
    code = EXHAUSTED
    sdx = succ[:8]
    sdy = succ[8:]
    while size > 0:
        if budget > 0 and expansions - exp0 >= budget:
            code = PAUSED
            break
        if n_nodes + 8 > ncell.shape[0] or size + 8 > hf.shape[0]:
            # an expansion adds at most 8 nodes and heap entries
            code = NEED_ROOM
            break
        # pop
        x = hn[0]
        size -= 1
        if size > 0:
            lf = hf[size]
            lh = hh[size]
            ln = hn[size]
            k = 0
            while True:
                c = 2 * k + 1
                if c >= size:
                    break
                if c + 1 < size and _less(hf[c + 1], hh[c + 1], hf[c], hh[c]):
                    c += 1
                if not _less(hf[c], hh[c], lf, lh):
                    break
                hf[k] = hf[c]
                hh[k] = hh[c]
                hn[k] = hn[c]
                k = c
            hf[k] = lf
            hh[k] = lh
            hn[k] = ln
        if nclosed[x]:
            continue
        nclosed[x] = 1
        expansions += 1
        xc = ncell[x]
        if xc == t:
            cnt[GOAL_NODE] = x
            code = FOUND
            break
        xi = xc % W2
        xj = xc // W2
        # successor directions
        m = 0
        pnode = npar[x]
        if pnode < 0 or not jps:
            for a in range(-1, 2):
                for b in range(-1, 2):
                    if a != 0 or b != 0:
                        sdx[m] = a
                        sdy[m] = b
                        m += 1
        else:
            pc = ncell[pnode]
            dx = np.sign(xi - pc % W2)
            dy = np.sign(xj - pc // W2)
            if dx != 0 and dy != 0:
                sdx[0] = dx
                sdy[0] = 0
                sdx[1] = 0
                sdy[1] = dy
                sdx[2] = dx
                sdy[2] = dy
                m = 3
            elif dx != 0:
                sdx[0] = dx
                sdy[0] = 0
                m = 1
                for sgn in (-1, 1):
                    if free[xc + sgn * W2] and not free[xc - dx + sgn * W2]:
                        sdx[m] = 0
                        sdy[m] = sgn
                        sdx[m + 1] = dx
                        sdy[m + 1] = sgn
                        m += 2
            else:
                sdx[0] = 0
                sdy[0] = dy
                m = 1
                for sgn in (-1, 1):
                    if free[xc + sgn] and not free[xc - dy * W2 + sgn]:
                        sdx[m] = sgn
                        sdy[m] = 0
                        sdx[m + 1] = sgn
                        sdy[m + 1] = dy
                        m += 2
        gx = ng[x]
        for e in range(m):
            dx = sdx[e]
            dyw = sdy[e] * W2
            if dx != 0 and dyw != 0:
                if jps:
                    steps = _jump_diag_bits(free, rows, cols, xc, xi, xj, dx, sdy[e], W2, ti, tj)
                else:
                    steps = _jump_diag(free, xc, dx, dyw, W2, t, jps)
                cost = steps * SQRT2
            else:
                if jps:
                    steps = _jump_line(rows, cols, xi, xj, dx, sdy[e], ti, tj)
                elif dx != 0:
                    steps = _jump_straight(free, xc, dx, W2, t, jps)
                else:
                    steps = _jump_straight(free, xc, dyw, 1, t, jps)
                cost = float(steps)
            if steps == 0:
                continue
            q = xc + steps * (dx + dyw)
            g = gx + cost
            k = idx[q]
            if k >= 0 and k < n_nodes and ncell[k] == q:
                if g >= ng[k] - 1e-9:
                    continue
                nclosed[k] = 0
            else:
                k = n_nodes
                n_nodes += 1
                idx[q] = k
                ncell[k] = q
                nclosed[k] = 0
            ng[k] = g
            npar[k] = x
            h = _h(xi + steps * dx, xj + steps * sdy[e], ti, tj, heur)
            for a in range(lmt.shape[0]):
                b = abs(lm[q, lcols[a]] - lmt[a]) * lunit - margin
                if b > h:
                    h = b
            f = g + h
            # push
            j = size
            size += 1
            while j > 0:
                pj = (j - 1) // 2
                if not _less(f, h, hf[pj], hh[pj]):
                    break
                hf[j] = hf[pj]
                hh[j] = hh[pj]
                hn[j] = hn[pj]
                j = pj
            hf[j] = f
            hh[j] = h
            hn[j] = k
    cnt[N_NODES] = n_nodes
    cnt[HEAP_SIZE] = size
    cnt[EXPANSIONS] = expansions
    return code


@numba.njit(cache=True, nogil=True)
def trace(ncell, npar, goal_node, W2):  # pragma: no cover - compiled
    """Cell path (K, 2) int64 of (i, j), start first, with every single move filled in.

    Also returns the numbers of straight and diagonal moves.
    """
    m = 0
    k = goal_node
    while k >= 0:
        m += 1
        k = npar[k]
    jp = np.empty(m, np.int64)
    k = goal_node
    for a in range(m - 1, -1, -1):
        jp[a] = ncell[k]
        k = npar[k]
    total = 1
    for a in range(1, m):
        di = abs(jp[a] % W2 - jp[a - 1] % W2)
        dj = abs(jp[a] // W2 - jp[a - 1] // W2)
        total += max(di, dj)
    out = np.empty((total, 2), np.int64)
    out[0, 0] = jp[0] % W2 - 1
    out[0, 1] = jp[0] // W2 - 1
    r = 1
    straight = 0
    diagonal = 0
    for a in range(1, m):
        i0 = jp[a - 1] % W2
        j0 = jp[a - 1] // W2
        i1 = jp[a] % W2
        j1 = jp[a] // W2
        si = np.sign(i1 - i0)
        sj = np.sign(j1 - j0)
        n = max(abs(i1 - i0), abs(j1 - j0))
        if si != 0 and sj != 0:
            diagonal += n
        else:
            straight += n
        for _ in range(n):
            i0 += si
            j0 += sj
            out[r, 0] = i0 - 1
            out[r, 1] = j0 - 1
            r += 1
    return out, straight, diagonal


@numba.njit(cache=True, nogil=True)
def pad_free(blocked):  # pragma: no cover - compiled
    """Flattened (H + 2) * (W + 2) uint8 array: 1 on free cells, 0 on blocked cells and the border ring."""
    H, W = blocked.shape
    W2 = W + 2
    out = np.zeros((H + 2) * W2, np.uint8)
    for j in range(H):
        base = (j + 1) * W2 + 1
        for i in range(W):
            if not blocked[j, i]:
                out[base + i] = 1
    return out


@numba.njit(cache=True, nogil=True)
def distances(free, W2, src):  # pragma: no cover - compiled
    """Exact path length [cells] from padded cell ``src`` to every cell (inf if unreachable).

    Dijkstra with a bucket queue: buckets one cell-length wide (the smallest
    move cost), so a node's distance is final once its bucket comes up and
    the nodes of one bucket need no order among themselves (Dial's method).
    Three buckets in a ring suffice, as no move costs 2 or more.
    """
    n = free.shape[0]
    dist = np.full(n, np.inf)
    done = np.zeros(n, np.uint8)
    cap = 1024
    buckets = np.empty((3, cap), np.int64)
    sizes = np.zeros(3, np.int64)
    dist[src] = 0.0
    buckets[0, 0] = src
    sizes[0] = 1
    offs = np.array([1, -1, W2, -W2, 1 + W2, 1 - W2, -1 + W2, -1 - W2])
    k = 0
    empty = 0
    while empty < 3:
        b = k % 3
        if sizes[b] == 0:
            empty += 1
            k += 1
            continue
        empty = 0
        e = 0
        while e < sizes[b]:
            u = buckets[b, e]
            e += 1
            if done[u]:
                continue
            done[u] = 1
            du = dist[u]
            for a in range(8):
                o = offs[a]
                v = u + o
                if free[v] == 0 or done[v]:
                    continue
                if a >= 4:
                    ox = 1 if a < 6 else -1
                    if free[u + ox] == 0 or free[u + o - ox] == 0:
                        continue
                    nd = du + SQRT2
                else:
                    nd = du + 1.0
                if nd < dist[v]:
                    dist[v] = nd
                    c = int(nd) % 3
                    if sizes[c] == buckets.shape[1]:
                        nb = np.empty((3, 2 * buckets.shape[1]), np.int64)
                        nb[:, : buckets.shape[1]] = buckets
                        buckets = nb
                    buckets[c, sizes[c]] = v
                    sizes[c] += 1
        sizes[b] = 0
        k += 1
    return dist


@numba.njit(cache=True, nogil=True)
def pack_bits(free, W2):  # pragma: no cover - compiled
    """Bit lines of the padded grid: rows (H2, ceil(W2 / 64)) and cols (W2, ceil(H2 / 64)), uint64."""
    H2 = free.shape[0] // W2
    rows = np.zeros((H2, (W2 + 63) // 64), np.uint64)
    cols = np.zeros((W2, (H2 + 63) // 64), np.uint64)
    for j in range(H2):
        for i in range(W2):
            if free[j * W2 + i]:
                rows[j, i >> 6] |= _ONE << np.uint64(i & 63)
                cols[i, j >> 6] |= _ONE << np.uint64(j & 63)
    return rows, cols
