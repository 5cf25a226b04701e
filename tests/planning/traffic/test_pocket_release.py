"""A pocket's hold ends once the robot sent there is out of the jammed robot's way for good (issue 10,
`planning.traffic.jams`, ``JamParams.release_clear``).

On the bundled warehouse a task in which its robot was sent to a pocket took 4.5 s longer than the same task
without coordination, about its hold, and 567 of 1686 pockets were held to ``hold_time`` (30 min, seeds 1-6,
docs/traffic-rounds.md, whfloor3). With ``release_clear`` a robot in a pocket goes back to its route as soon
as its way on (its disc and the first ``look_ahead`` of its route from where it is) stays clear of the
jammed robot's band, or the jammed robot is past the spot it stood on along its own route, instead of
waiting for the jammed robot to drive 1 m off or ``hold_time`` (PIBT, Okumura et al. 2022: the pushed
agent's move lasts one step).
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule

R = 0.25


def _open_floor(w: float = 12.0, h: float = 8.0):
    t = 0.2
    return grid_from_rects(w, h, 0.05, rects=[[0, 0, w, t], [0, h - t, w, h], [0, 0, t, h], [w - t, 0, w, h]])


def _pocket_then_hold(params: JamParams, a_at=(2.45, 4.0), t_end: float = 20.0):
    """a bound east along y = 4 m, b standing 0.55 m ahead of it bound south to (3, 1): b is sent to a
    pocket for a, drives there (it stands on it from the next update) while a stays at ``a_at``. Returns the
    time b was sent, the time it was released (None: not by ``t_end``) and the rule."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, params)
    co.set_goal("a", [[2.45, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("b", [[3.0, 4.0], [3.0, 1.0]], t=1.0, max_speed=0.5)
    pos = {"a": np.array([2.45, 4.0]), "b": np.array([3.0, 4.0])}
    t, t_sent = 0.0, None
    while t <= t_end:
        for ch in co.update(t, pos if t >= 1.0 else {"a": pos["a"]}):   # b shows up 1 s after a
            if ch.robot == "b" and co.jams.aside("b") == "a" and t_sent is None:
                t_sent, pos = t, {"a": np.asarray(a_at, float), "b": np.asarray(ch.path[-1], float)}
        if t_sent is not None and t > t_sent and co.jams.aside("b") is None:
            return t_sent, t, co.jams
        t += 0.5
    return t_sent, None, co.jams


def test_a_pocket_ends_once_the_blocker_s_way_on_is_clear():
    t0, t1, rule = _pocket_then_hold(JamParams(release_clear=True))
    assert t0 is not None
    # b's pocket is along its own way south, out of a's band; from there its route leads away from a
    assert t1 is not None and t1 - t0 <= 1.0, (t0, t1)
    assert rule.released == 1 and rule.in_vain == 0
    # without the option b holds to ``hold_time`` (a never drives 1 m off nor past b's spot), in vain
    s0, s1, rule0 = _pocket_then_hold(JamParams(release_clear=False))
    assert s0 == t0
    assert s1 is not None and s1 - s0 >= rule0.params.hold_time, (s0, s1)
    assert rule0.in_vain == 1


def test_a_pocket_is_held_while_the_blocker_s_way_crosses_the_band():
    """b standing in a's way head-on, bound west along it: from a pocket beside a's band its way on leads
    through the band, so it holds as before (the jammed robot neither drives 1 m off nor past b's spot)."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, JamParams(release_clear=True))
    co.set_goal("a", [[2.45, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("b", [[3.0, 4.0], [0.6, 4.0]], t=1.0, max_speed=0.5)
    pos = {"a": np.array([2.45, 4.0]), "b": np.array([3.0, 4.0])}
    t, t_sent = 0.0, None
    while t <= 20.0:
        for ch in co.update(t, pos if t >= 1.0 else {"a": pos["a"]}):
            if ch.robot == "b" and co.jams.aside("b") == "a" and t_sent is None:
                t_sent, pos = t, {"a": pos["a"], "b": np.asarray(ch.path[-1], float)}
        if t_sent is not None and t < t_sent + co.jams.params.hold_time - 0.5:
            assert co.jams.aside("b") == "a", t
        t += 0.5
    assert t_sent is not None
