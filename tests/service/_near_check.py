"""The check the NearPeers tests share: a tick's near peers from `NearPeers` equal the whole search's."""

from __future__ import annotations

import numpy as np

from service.node_peers import NearPeers, others_rows
from service.node_tick import _near


def near_as_whole_search(near: NearPeers, stepped: dict, fresh: dict, peers: dict, now: float, age: float,
                         reach: float, vmax: float) -> int:
    """Assert that the peers near ``stepped`` (robot -> pose row) through ``near`` (``fresh``: every own
    robot's pose this tick) are, ids, order and rows, those of the whole search over ``peers`` at ``now``
    with ``age`` [s]; returns how many there are. Only ``near`` looks with `service.node_peers.near_rows`."""
    got_ids, got_rows = _near(stepped, *near.rows("m", peers, {}, now, age, fresh, reach, vmax), reach)
    want_ids, want_rows = _near(stepped, *others_rows(peers, {}, now, age), reach)
    assert got_ids == want_ids
    np.testing.assert_array_equal(got_rows, want_rows)
    return len(want_ids)
