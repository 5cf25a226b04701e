"""`service.node_tick._near`: the other workers' robots that enter this worker's controller, against brute
force (the shared pair finder, dense below `DENSE_PAIRS` pairs and gridded above)."""

from __future__ import annotations

import numpy as np
import pytest

from service.node_tick import _near


@pytest.mark.parametrize(("n_own", "n_peers"), [(3, 5), (400, 600)])
@pytest.mark.parametrize("reach", [0.5, 2.5])
def test_near_peers_match_brute_force(n_own, n_peers, reach):
    rng = np.random.default_rng(n_own + n_peers)
    own = {f"r{i}": [float(x), float(y), 0.0, 0.0, 0.0]
           for i, (x, y) in enumerate(rng.uniform(0, 60, (n_own, 2)))}
    rows = np.column_stack([rng.uniform(0, 60, (n_peers, 2)), np.zeros((n_peers, 2)), np.full(n_peers, 0.2)])
    ids = [f"p{i}" for i in range(n_peers)]
    got_ids, got_rows = _near(own, ids, rows, reach)
    xy = np.asarray([p[:2] for p in own.values()])
    d = np.linalg.norm(rows[:, None, :2] - xy[None, :, :], axis=2).min(axis=1)
    want = np.flatnonzero(d <= reach)
    assert got_ids == [ids[i] for i in want]
    assert np.array_equal(got_rows, rows[want])
    assert 0 < len(want) < n_peers or n_own == 3  # the case is not trivial (some in reach, not all)


def test_near_without_peers_or_robots():
    ids, got = _near({"a": [0.0, 0.0, 0.0, 0.0, 0.0]}, [], np.zeros((0, 5)), 1.0)
    assert ids == [] and got.shape == (0, 5)
    ids, got = _near({}, ["p"], np.zeros((1, 5)), 1.0)
    assert ids == [] and got.shape == (0, 5)
