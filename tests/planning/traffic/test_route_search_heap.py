"""The rerouting search's array heap (`planning.traffic.routing._search`) gives exactly what the lazy-deletion
`heapq` form it replaced gave: the same time and the same cell path (equal labels are broken the same way,
by (key, cell)), with and without waits, crowds, landmarks and limits."""

from __future__ import annotations

import heapq
import math

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import passage_map
from planning.traffic.routing import _DI, _DJ, _NO_LM, CrowdField, Router, _pack_cells, _search

R = 0.25


def _heapq_search(blocked, mouth, narrow, free_at, crowd, rows, cols, cmask, speed, res, si, sj, gi, gj,
                  limit, lm):
    """The previous kernel, line for line in Python: one heap entry per label, stale ones skipped."""
    h, w = blocked.shape
    start, target = sj * w + si, gj * w + gi
    inv = 1.0 / speed
    n_lm = lm.shape[1] if limit < np.inf else 0
    lm_t = [float(lm[target, q]) for q in range(n_lm)]
    gs, parent, done = {start: 0.0}, {}, set()
    heap = [(math.hypot(gi - si, gj - sj) * res * inv, start)]
    diag, orth = math.sqrt(2.0) * res * inv, res * inv
    while heap:
        f, u = heapq.heappop(heap)
        if f > limit:
            break
        if u in done:
            continue
        done.add(u)
        if u == target:
            break
        ui, uj = u % w, u // w
        for k in range(8):
            vi, vj = ui + int(_DI[k]), uj + int(_DJ[k])
            if vi < 0 or vj < 0 or vi >= w or vj >= h or blocked[vj, vi]:
                continue
            step = orth
            if k >= 4:
                if blocked[uj, vi] or blocked[vj, ui]:
                    continue
                step = diag
            ng = gs[u] + step * (1.0 + (0.0 if cmask[vj, vi] else crowd[rows[vj], cols[vi]]))
            m = mouth[vj, vi]
            if m > 0 and not narrow[uj, ui] and free_at[m] > ng:
                ng = float(free_at[m])
            v = vj * w + vi
            if n_lm > 0 and ng < gs.get(v, math.inf):
                hb = 0.0
                for q in range(n_lm):
                    a, b = float(lm[v, q]), lm_t[q]
                    if a < math.inf and b < math.inf and abs(a - b) > hb:
                        hb = abs(a - b)
                if ng + (hb - 1e-3) * res * inv - 1e-7 > limit:
                    continue
            if ng < gs.get(v, math.inf):
                gs[v], parent[v] = ng, u
                heapq.heappush(heap, (ng + math.hypot(gi - vi, gj - vj) * res * inv, v))
    if target not in done:
        return math.inf, [], []
    path, u = [], target
    while u != start:
        path.append(u)
        u = parent[u]
    path = [start] + path[::-1]
    return gs[target], [u % w for u in path], [u // w for u in path]


def test_the_array_heap_search_equals_the_heapq_search() -> None:
    """Random queries on a floor with racks and a corridor (many equal-cost 8-connected routes on an empty
    floor: the tie order matters), random waits at the mouths, no crowd or a random one, no limit or
    limits around the answer's time, with the landmarks: every time and cell path identical, and the work
    arrays left clean for the next search."""
    g = grid_from_rects(12, 7, 0.1, rects=[[2, 1, 2.6, 5], [4.5, 2, 5.1, 7], [7, 0, 7.6, 4],
                                           [8.5, 2.5, 11, 3.05], [8.5, 3.95, 11, 6]])
    pm = passage_map(g, R, margin=0.1)
    router = Router(pm)
    assert router.n_mouths > 1
    lm = router.landmarks()
    rng = np.random.default_rng(3)
    blocked = g.inflated(router.radii[0])
    free = np.argwhere(~blocked)
    field = CrowdField(pm)
    n = blocked.size
    router._clean = False
    work = router._buffers(n)
    rows, cols = field.square_of
    compared = found = 0
    for q in range(40):
        (sj, si), (gj, gi) = free[rng.integers(len(free), size=2)]
        fa = np.where(rng.random(router.n_mouths) < 0.5, rng.uniform(0, 20, router.n_mouths), 0.0)
        if q % 2:
            field.t = -math.inf
            field.update(0.0, {f"c{k}": p for k, p in enumerate(rng.uniform((0, 0), (12, 7), (12, 2)))})
        crowd = field.coarse_factor if q % 2 else np.zeros_like(field.coarse_factor)
        full = _heapq_search(blocked, router.mouth, router.narrow, fa, crowd, rows, cols, field.narrow, 0.4,
                             0.1, int(si), int(sj), int(gi), int(gj), math.inf, _NO_LM)
        limits = [math.inf] if not math.isfinite(full[0]) else [math.inf, full[0] * 0.9, full[0] + 1e-6,
                                                               full[0] * 1.2]
        for lim in limits:
            table = lm if math.isfinite(lim) else _NO_LM
            want = _heapq_search(blocked, router.mouth, router.narrow, fa, crowd, rows, cols, field.narrow,
                                 0.4, 0.1, int(si), int(sj), int(gi), int(gj), lim, table)
            got = _search(blocked, router.mouth, router.narrow, fa, crowd, rows, cols, field.narrow, 0.4, 0.1,
                          int(si), int(sj), int(gi), int(gj), lim, table, *work)
            assert got[0] == want[0] or (math.isinf(got[0]) and math.isinf(want[0]))
            assert got[1].tolist() == want[1] and got[2].tolist() == want[2]
            assert np.isinf(work[0]).all() and (work[1] == -1).all() and not work[2].any()
            assert (work[3] == -1).all()
            compared += 1
            found += math.isfinite(want[0])
    assert compared > 60 and found > 40


def test_the_router_searches_its_own_packed_cells_for_each_radius_and_crowd_mask() -> None:
    """`Router.route` searches the cells `_pack_cells` packs (blocked, narrow, crowd mask and mouth id of
    every cell, decoded back here), kept per (inflation, crowd mask): a route without a crowd and one with
    the crowd field's mask, in turn, each get their own, and each route equals a fresh router's."""
    from planning.traffic.routing import _BLOCKED, _MOUTH_SHIFT, _NARROW, _NO_CROWD

    g = grid_from_rects(12, 7, 0.1, rects=[[2, 1, 2.6, 5], [4.5, 2, 5.1, 7], [7, 0, 7.6, 4],
                                           [8.5, 2.5, 11, 3.05], [8.5, 3.95, 11, 6]])
    pm = passage_map(g, R, margin=0.1)
    router = Router(pm)
    field = CrowdField(pm)
    field.update(0.0, {f"c{k}": p for k, p in enumerate(np.random.default_rng(5).uniform((0, 0), (12, 7),
                                                                                          (12, 2)))})
    fa = np.zeros(router.n_mouths)
    for crowd in (None, field, None, field):
        a = router.route((1.0, 1.0), (11.5, 6.5), fa, 0.4, limit=60.0, crowd=crowd)
        b = Router(pm).route((1.0, 1.0), (11.5, 6.5), fa, 0.4, limit=60.0, crowd=crowd)
        assert a is not None and b is not None
        assert a.time_s == b.time_s and np.array_equal(a.waypoints, b.waypoints)
    blocked = g.inflated(router.radii[0])
    masks = (router._no_mask, field.narrow)
    assert len(router._packed) == 2
    for cmask in masks:
        cells = router._cells(blocked, cmask).reshape(blocked.shape)
        assert np.array_equal(cells, _pack_cells(blocked, router.mouth, router.narrow, cmask).reshape(
            blocked.shape))
        assert np.array_equal((cells & _BLOCKED) != 0, blocked)
        assert np.array_equal((cells & _NARROW) != 0, router.narrow)
        assert np.array_equal((cells & _NO_CROWD) != 0, cmask)
        assert np.array_equal(cells >> _MOUTH_SHIFT, router.mouth)
    assert field.narrow.any() and not np.array_equal(*[router._cells(blocked, m) for m in masks])
