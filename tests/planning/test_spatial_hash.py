"""The pair finder's compiled set-up (`planning.control.spatial_hash`): the same pairs, in the same order, as
the numpy code it replaced (`_dense_reference`, `_grid_pairs`), on random scenes with pairs exactly at their
reach, robots that are obstacles themselves, one reach or many; and `near_rows`, the rows with any centre in
range, exactly the distinct robots of the dense pairs."""

from __future__ import annotations

import numpy as np
import pytest

from planning.control.spatial_hash import (
    DENSE_PAIRS,
    _collect,
    _dense_pairs,
    _grid_pairs_kernel,
    near_rows,
    pairs,
)


def _dense_reference(pos, centre, reach, owner):
    """The dense numpy test that `_dense_pairs` compiles."""
    n, m = len(pos), len(centre)
    ii, jj = np.divmod(np.arange(n * m, dtype=np.int64), m)
    d = pos[ii] - centre[jj]
    keep = (np.einsum("pk,pk->p", d, d) <= reach[jj] ** 2) & (owner[jj] != ii)
    return ii[keep], jj[keep]


def _grid_pairs(pos, centre, reach, owner):
    """The numpy set-up of the uniform grid (cell = median reach, at most ~4 cells per robot) that
    `_grid_pairs_kernel` compiles, then the same compiled binning and scan."""
    lo = pos.min(axis=0)
    hi = pos.max(axis=0)
    h = max(float(reach[0]) if (reach == reach[0]).all() else float(np.median(reach)), 0.25)
    span = np.maximum(hi - lo, 1e-9)
    h = max(h, float(np.sqrt(span[0] * span[1] / (4.0 * len(pos)))))
    nx = int(span[0] // h) + 1
    ny = int(span[1] // h) + 1
    return _collect(pos, centre, reach, owner, float(lo[0]), float(lo[1]), h, nx, ny)


def _scene(rng: np.random.Generator, n: int, m: int, uniform: bool):
    pos = np.round(rng.uniform(0, 20, (n, 2)), 1)  # a 0.1 m lattice: many pairs exactly at the reach
    centre = np.round(rng.uniform(0, 20, (m, 2)), 1)
    centre[: min(n, m) // 2] = pos[: min(n, m) // 2]  # some obstacles are the robots themselves
    reach = np.full(m, 1.5) if uniform else np.round(rng.uniform(0.1, 3.0, m), 1)
    owner = np.full(m, -1, np.int64)
    owner[: min(n, m) // 2] = np.arange(min(n, m) // 2)
    return pos, centre, reach, owner


@pytest.mark.parametrize("uniform", [True, False])
@pytest.mark.parametrize("n, m", [(1, 1), (3, 40), (60, 60), (400, 250), (7, 2000)])
def test_the_compiled_pairs_are_the_numpy_ones_in_order(n, m, uniform):
    rng = np.random.default_rng(n * 1000 + m + uniform)
    for _ in range(5):
        scene = _scene(rng, n, m, uniform)
        for got, want in ((_dense_pairs(*scene), _dense_reference(*scene)),
                          (_grid_pairs_kernel(*scene), _grid_pairs(*scene))):
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
            assert got[0].dtype == want[0].dtype == np.int64


def test_culled_and_dense_find_the_same_pairs_and_bad_layouts_are_taken():
    rng = np.random.default_rng(5)
    pos, centre, reach, owner = _scene(rng, 300, 200, False)
    dense = pairs(pos, centre, reach, owner, False)
    grid = pairs(pos, centre, reach, owner, True)
    assert len(dense[0]) > 100
    assert set(zip(*map(np.ndarray.tolist, dense), strict=True)) == set(zip(*map(np.ndarray.tolist, grid),
                                                                             strict=True))
    strided = np.zeros((300, 4))
    strided[:, ::2] = pos  # a column view (not contiguous) gives the same pairs; float32 is taken as float64
    np.testing.assert_array_equal(pairs(strided[:, ::2], centre, reach, owner, True)[0], grid[0])
    p32 = pos.astype(np.float32)
    np.testing.assert_array_equal(pairs(p32, centre, reach, owner, True)[0],
                                  pairs(p32.astype(np.float64), centre, reach, owner, True)[0])
    e = pairs(np.zeros((0, 2)), centre, reach, owner, None)
    assert e[0].shape == e[1].shape == (0,)


@pytest.mark.parametrize("n, m", [(1, 1), (5, 30), (60, 60), (333, 327), (2000, 7), (7, 2000)])
def test_near_rows_are_the_distinct_rows_of_the_dense_pairs(n, m):
    """`near_rows` (the node's look over another worker's rows, scale6) against ``np.unique`` of the dense
    pairs: on a 0.1 m lattice (rows exactly at the reach), with rows and centres at NaN or +-inf, reaches
    of 0, 0.35, 1.5, 4, 40 m and infinity, on 5 m to 500 m squares; both the dense and the grid branch
    (``n x m`` above `DENSE_PAIRS`)."""
    rng = np.random.default_rng(n * 7 + m)
    grid_seen = 0
    for k in range(12):
        size = (5.0, 50.0, 500.0)[k % 3]
        rows = np.round(rng.uniform(0, size, (n, 5)), 1)
        centre = np.round(rng.uniform(0, size, (m, 2)), 1)
        if k % 4 == 1:  # coordinates that are not finite on both sides
            rows[rng.integers(0, n, 2), rng.integers(0, 2, 2)] = (np.nan, np.inf)
            centre[rng.integers(0, m, 2), rng.integers(0, 2, 2)] = (-np.inf, np.nan)
        reach = (0.0, 0.35, 1.5, 4.0, 40.0, np.inf)[k % 6]
        ii, _ = _dense_pairs(np.ascontiguousarray(rows[:, :2]), centre, np.full(m, reach),
                             np.full(m, -1, np.int64))
        got = near_rows(rows, centre, reach)
        np.testing.assert_array_equal(got, np.unique(ii))
        assert got.dtype == np.int64
        grid_seen += n * m > DENSE_PAIRS and np.isfinite(reach) and len(got) > 0
    assert grid_seen or n * m <= DENSE_PAIRS
    assert near_rows(np.zeros((0, 5)), np.zeros((3, 2)), 1.0).shape == (0,)
    assert near_rows(np.zeros((3, 5)), np.zeros((3, 2)), np.nan).shape == (0,)
    assert near_rows(np.zeros((3, 2)), np.zeros((3, 2)), -1.0).shape == (0,)
    with pytest.raises(ValueError):
        near_rows(np.zeros((3, 1)), np.zeros((3, 2)), 1.0)
