"""Pockets that cost the robot sent there less (issue 10, `planning.traffic.jams`, open floor).

On the bundled warehouse the only thing coordination costs is the jam rule's pockets (the map has no
passage): 1.1-1.3 % of the fleet's time in 30 minutes, 60 robots. A blocker was sent to the nearest
admissible pocket whatever its own way, and held there until the jammed robot was 1 m farther or past its
spot, or ``hold_time``. Now the pocket is the one on the shortest way to the blocker's own goal
(``along_route``), and the blocker goes back to its route as soon as the jammed robot has made progress
(``release_on_progress``).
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
    co, pos = _blocker_south_bound(JamParams())
    route = np.asarray(co._robots["b"].route, float)
    _t, q = _first_pocket(co, pos)
    assert abs(q[1] - 4.0) >= 2 * R + co.jams.params.gap, q          # out of a's way
    # stepping aside is progress: at least 0.5 m less of its route left than where it stood
    assert route_left(route, q) <= route_left(route, pos["b"]) - 0.5, (q, route)
    # the nearest pocket (the rule before) took it north, away from its goal: no progress
    co0, pos0 = _blocker_south_bound(JamParams(along_route=False))
    _t0, q0 = _first_pocket(co0, pos0)
    assert route_left(route, q0) >= route_left(route, pos0["b"]) - 1e-9, q0


def _release_after_progress(params: JamParams):
    """b sent aside for a; a then drives 0.6 m on (progress) but neither past b's spot nor 1 m farther
    from the pocket, and stops there. Returns (when a moved on, when b was released)."""
    co, pos = _blocker_south_bound(params)
    t, q = _first_pocket(co, pos)
    pos["b"] = q
    t += 0.5
    t_moved, t_back = None, None
    t_end = t + 30.0
    while t <= t_end and t_back is None:
        if t_moved is None:
            pos["a"] = np.array([3.05, 4.0])
            t_moved = t
        for ch in co.update(t, pos):
            if ch.robot == "b" and co.jams.aside("b") is None:
                t_back = t
        t += 0.5
    return co, t_moved, t_back


def test_a_pocket_ends_once_the_jammed_robot_has_made_progress():
    co, t_moved, t_back = _release_after_progress(JamParams())
    p = co.jams.params
    assert t_back is not None and t_back - t_moved <= p.period + 1e-9, (t_moved, t_back)
    assert (co.jams.released, co.jams.in_vain) == (1, 0)
    # the rule before held it to ``hold_time``, in vain
    co0, t0, back0 = _release_after_progress(JamParams(release_on_progress=False))
    assert back0 is not None and back0 - t0 >= p.hold_time - 2 * p.period, (t0, back0)
    assert (co0.jams.released, co0.jams.in_vain) == (0, 1)
