"""The node's coordinator gets the moving-obstacle tracks its controllers get (`service.coordination`).

The jam rule reads them (`planning.traffic.walkers`); the simulator passes its world's tracks to
`Coordinator.update` (`planning.traffic.sim`), and the node's worker must pass the same input: one rule.
"""

from __future__ import annotations

import time

import numpy as np

from planning.control.batch import Tracks
from planning.scenario import grid_from_rects
from service.coordination import NodeTraffic


def _wait(cond, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_the_node_hands_the_tracks_to_its_coordinator():
    g = grid_from_rects(12, 8, 0.05, rects=[[0, 0, 12, 0.2], [0, 7.8, 12, 8]])
    nt = NodeTraffic().start()
    try:
        nt.submit_goal("m", g, "a", 1, [[1.0, 4.0], [10.0, 4.0]], max_speed=0.5, radius=0.25, t=0.0)
        assert _wait(lambda: "m" in nt._cos)
        co = nt._cos["m"]
        seen = []
        update = co.update
        co.update = lambda t, pos, obstacles=None: (seen.append(obstacles), update(t, pos, obstacles))[1]
        walker = Tracks(np.array([[5.0, 4.0]]), np.array([[0.0, 0.5]]), np.array([0.3]), ["w"])
        nt.submit_positions("m", 1.0, {"a": np.array([1.0, 4.0, 0.0])}, tracks=walker)
        assert _wait(lambda: bool(seen))
        assert seen[-1] is walker and co.obstacles is walker
        nt.submit_positions("m", 2.0, {"a": np.array([1.1, 4.0, 0.0])}, tracks=Tracks.empty())
        assert _wait(lambda: len(seen) >= 2)
        assert co.obstacles is None        # none: the rules run as without the input
    finally:
        nt.close()
