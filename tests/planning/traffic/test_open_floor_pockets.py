"""A pocket on the blocker's own way (issue 10, `planning.traffic.jams`, ``JamParams.along_route``).

On the bundled warehouse (no passage) what coordination costs is mostly the jam rule's pockets: a task in
which its robot was sent to one took 4.7-7.5 s longer than the same task without coordination (the
per-robot goal streams pair them; 60 robots, 600 s, seeds 1-4, docs/traffic-rounds.md, whfloor3), about
the hold plus the way back. The nearest admissible pocket is taken whatever the blocker's own way; with
``along_route`` the admissible pocket on the shortest way to its goal (the drive there plus its route left
from there) is taken, so stepping aside is progress where the map allows it (PIBT, Okumura et al. 2022:
the pushed agent takes its best free neighbour by its own distance to its goal).
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule, route_left

R = 0.25


def _open_floor(w: float = 12.0, h: float = 8.0):
    t = 0.2
    return grid_from_rects(w, h, 0.05, rects=[[0, 0, w, t], [0, h - t, w, h], [0, 0, t, h], [w - t, 0, w, h]])


def _blocker_south_bound(params: JamParams):
    """a bound east along y = 4 m, b standing 0.55 m ahead of it, bound south to (3, 1): b is in a's way
    (it never moves by itself in this scene), a is jammed after ``jam_time``."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, params)
    co.set_goal("a", [[2.45, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("b", [[3.0, 4.0], [3.0, 1.0]], t=1.0, max_speed=0.5)
    return co, {"a": np.array([2.45, 4.0]), "b": np.array([3.0, 4.0])}


def _first_pocket(co, pos, t_end: float = 20.0):
    t = 0.0
    while t <= t_end:
        for ch in co.update(t, pos if t >= 1.0 else {"a": pos["a"]}):   # b shows up 1 s after a
            if ch.robot == "b" and co.jams.aside("b") == "a":
                return t, np.asarray(ch.path[-1], float)
        t += 0.5
    raise AssertionError("b was never sent aside for a")


def test_a_blocker_steps_aside_along_its_own_route():
    co, pos = _blocker_south_bound(JamParams(along_route=True))
    route = np.asarray(co._robots["b"].route, float)
    t, q = _first_pocket(co, pos)
    assert abs(q[1] - 4.0) >= 2 * R + co.jams.params.gap, q          # out of a's way
    # stepping aside is progress: at least 0.5 m less of its route left than where it stood
    assert route_left(route, q) <= route_left(route, pos["b"]) - 0.5, (q, route)
    # the nearest pocket (the rule without it) took it north, away from its goal, at the same step
    co0, pos0 = _blocker_south_bound(JamParams(along_route=False))
    t0, q0 = _first_pocket(co0, pos0)
    assert t0 == t
    assert route_left(route, q0) >= route_left(route, pos0["b"]) - 1e-9, q0
