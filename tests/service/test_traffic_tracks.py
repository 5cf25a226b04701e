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


def test_each_map_s_coordinator_gets_its_own_map_s_tracks():
    """A walker on one map is no walker on another: tracks go to the coordinator of the map they came with."""
    g = grid_from_rects(12, 8, 0.05, rects=[[0, 0, 12, 0.2], [0, 7.8, 12, 8]])
    nt = NodeTraffic().start()
    try:
        nt.submit_goal("m", g, "a", 1, [[1.0, 4.0], [10.0, 4.0]], max_speed=0.5, radius=0.25, t=0.0)
        nt.submit_goal("n", g, "b", 1, [[1.0, 4.0], [10.0, 4.0]], max_speed=0.5, radius=0.25, t=0.0)
        assert _wait(lambda: "m" in nt._cos and "n" in nt._cos)
        seen: dict[str, list] = {"m": [], "n": []}
        for mid, co in nt._cos.items():
            update = co.update
            co.update = (lambda m, u: lambda t, pos, obstacles=None: (seen[m].append(obstacles),
                                                                      u(t, pos, obstacles))[1])(mid, update)
        walker = Tracks(np.array([[5.0, 4.0]]), np.array([[0.0, 0.5]]), np.array([0.3]), ["w"])
        nt.submit_positions("m", 1.0, {"a": np.array([1.0, 4.0, 0.0])}, tracks=walker)
        nt.submit_positions("n", 1.0, {"b": np.array([1.0, 4.0, 0.0])}, tracks=None)
        assert _wait(lambda: bool(seen["m"]) and bool(seen["n"]))
        assert seen["m"][-1] is walker
        assert all(o is None for o in seen["n"])
    finally:
        nt.close()
