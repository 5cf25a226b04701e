"""The exact any-angle reference against a brute-force visibility graph."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra

from planning import InvalidRequest, OccupancyGrid, anyangle_path, line_of_sight, path_length, plan, prune


def brute_force(g: OccupancyGrid, a, b) -> float:
    """Dijkstra over every pair of free cells in line of sight."""
    jj, ii = np.nonzero(~g.occupied)
    cells = list(zip(ii.tolist(), jj.tolist(), strict=True))
    n = len(cells)
    w = np.zeros((n, n))
    for u in range(n):
        for v in range(u + 1, n):
            if line_of_sight(g, cells[u], cells[v]):
                w[u, v] = w[v, u] = np.hypot(cells[u][0] - cells[v][0], cells[u][1] - cells[v][1])
    d = dijkstra(w, indices=cells.index(a))
    return float(d[cells.index(b)])


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 7), w=st.integers(1, 7), seed=st.integers(0, 2**32 - 1), data=st.data())
def test_matches_brute_force_and_bounds_pruning(h, w, seed, data):
    occ = np.random.default_rng(seed).random((h, w)) < 0.3
    g = OccupancyGrid(occ)
    free = list(zip(*np.nonzero(~occ)[::-1], strict=True))
    if not free:
        return
    a = tuple(int(v) for v in data.draw(st.sampled_from(free)))
    b = tuple(int(v) for v in data.draw(st.sampled_from(free)))
    r = anyangle_path(g, a, b)
    assert r.length == pytest.approx(brute_force(g, a, b), abs=1e-9)
    if not r.path:
        assert not plan(g, a, b).ok
        return
    assert r.path[0] == a and r.path[-1] == b
    assert all(line_of_sight(g, u, v) for u, v in zip(r.path, r.path[1:], strict=False))
    assert path_length(r.path) == pytest.approx(r.length, abs=1e-9)
    res = plan(g, a, b)
    assert r.length <= path_length(prune(g, res.path, method="shortest")) + 1e-9


def test_blocked_or_unreachable_ends_give_an_empty_path():
    occ = np.zeros((3, 5), bool)
    occ[:, 2] = True
    g = OccupancyGrid(occ)
    assert anyangle_path(g, (0, 0), (4, 0)).path == []
    assert anyangle_path(g, (2, 0), (4, 0)).length == float("inf")
    assert anyangle_path(g, (0, 0), (0, 0)).path == [(0, 0)]


def test_refuses_large_components_and_off_grid_cells():
    g = OccupancyGrid(np.zeros((10, 10), bool))
    with pytest.raises(InvalidRequest, match="component of 100 free cells exceeds max_vertices=50"):
        anyangle_path(g, (0, 0), (9, 9), max_vertices=50)
    with pytest.raises(InvalidRequest, match="outside the 10 x 10 map"):
        anyangle_path(g, (0, 0), (10, 9))
