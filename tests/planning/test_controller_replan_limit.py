"""`Controller(max_replans=k)`: robots that become stuck together are replanned k per step, none lost."""

from __future__ import annotations

import numpy as np

from planning.controller import Controller, ControllerParams, Tracks
from planning.grid import OccupancyGrid


def _stuck_fleet(max_replans):
    grid = OccupancyGrid(np.zeros((40, 40), bool), resolution=0.25)
    c = Controller(ControllerParams.from_dict("predictive", stuck_time=0.1), grid, max_replans=max_replans)
    poses = {}
    for k in range(5):
        rid = f"r{k}"
        c.set_robot(rid, radius=0.2, max_speed=0.5)
        c.set_path(rid, np.array([[1.0, 1.0 + 1.5 * k], [9.0, 1.0 + 1.5 * k]]))
        poses[rid] = np.array([1.0, 1.0 + 1.5 * k, 0.0, 0.0, 0.0])  # never moves: stuck after 0.1 s
    replanned = []
    for i in range(6):
        out = c.step(0.2 * i, poses, Tracks.empty(), 0.05)
        replanned.append(list(out.replan))
    return replanned


def test_stuck_robots_are_replanned_a_few_per_step_and_all_of_them():
    limited = _stuck_fleet(2)
    assert max(len(r) for r in limited) == 2
    assert {rid for r in limited for rid in r} == {f"r{k}" for k in range(5)}  # none is lost
    unlimited = _stuck_fleet(None)
    assert max(len(r) for r in unlimited) == 5
