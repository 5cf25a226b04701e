"""At sub-ticks the node asks `service.node_peers.NearPeers` for the peers near every fresh robot of the map
(stepped or resting), not near the sub-tick's stepped ones (a set that changes at every sub-tick and made it
look over every row each time); `service.node_tick._near` then keeps those near the stepped robots. Each
sub-tick's result (ids, order, rows) is the whole search's, with one look per message."""

from __future__ import annotations

import numpy as np
from _near_check import near_as_whole_search  # tests/service (on sys.path under pytest)

from service.node_peers import NearPeers


def test_near_peers_over_the_fresh_robots_give_each_sub_tick_the_whole_search(monkeypatch):
    rng = np.random.default_rng(3)
    n_own, n_peer, vmax, reach, k = 80, 120, 1.0, 3.4, 4
    own_xy = rng.uniform(0, 40, (n_own, 2))
    peer_xy = rng.uniform(0, 40, (n_peer, 2))
    own_v = rng.uniform(-0.7, 0.7, (n_own, 2))
    peer_v = rng.uniform(-0.7, 0.7, (n_peer, 2))
    phase = rng.integers(0, k, n_own)  # each robot stepped at one sub-tick of the period
    near = NearPeers()
    from service import node_peers

    calls: list = []
    real = node_peers.near_rows
    monkeypatch.setattr(node_peers, "near_rows", lambda *a: calls.append(1) or real(*a))
    seen = looks = messages = 0
    for j in range(160):
        now = 100.0 + 0.05 / k * j
        own_xy = own_xy + own_v * 0.05 / k
        peer_xy = peer_xy + peer_v * 0.05 / k
        if j % (2 * k) == 0:  # every 0.1 s
            rows = np.column_stack([peer_xy, peer_v, np.full(n_peer, 0.2)])
            ids = [f"p{i}" for i in range(n_peer)]
            peers = {"w1": (ids, rows.copy(), now - 0.01)}
            messages += 1
        fresh = {f"o{i}": [*own_xy[i], 0.0, *own_v[i]] for i in range(n_own)}
        stepped = {r: p for i, (r, p) in enumerate(fresh.items()) if phase[i] == j % k}
        seen += near_as_whole_search(near, stepped, fresh, peers, now, 0.03, reach, vmax)
        looks = len(calls)
    assert seen > 100
    assert looks <= 2 * messages  # a message and the hold (0.15 s) between two: not one look per sub-tick
