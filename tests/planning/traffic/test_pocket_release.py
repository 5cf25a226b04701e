"""A pocket's hold ends once the jammed robot is past the blocker's spot along its own route (issue 10,
`planning.traffic.jams`, ``JamParams.release_past``).

The jam rule's other tests of "gone by" measure the jammed robot's way past the spot along its band as it was
when the pocket was given (a straight line from the robot to the band's end), or its distance from the
pocket: a jammed robot that turns just past the spot is counted by neither, and its blocker is held to
``hold_time`` and counted in vain (bundled warehouse, 60 robots, 600 s, seeds 1-6: 223 of 592 pockets held in
vain without ``release_past``, 135 of 588 with it; docs/traffic-rounds.md, whfloor4). With it the blocker
goes back to its route once the jammed robot's route left is a disc and ``gap`` below that of the spot.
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


def _pocket_then_turn(params: JamParams, a_then, t_end: float = 20.0):
    """a bound east along y = 4 m to x = 3.3 m, then north; b standing 0.55 m ahead of it, bound south to
    (3, 1). b is sent to a pocket for a and stands on it from the next update, a at ``a_then`` from then on.
    Returns when b was sent, when it was released (None: not by ``t_end``) and the rule."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, params)
    co.set_goal("a", [[2.45, 4.0], [3.3, 4.0], [3.3, 7.5]], t=0.0, max_speed=0.5)
    co.set_goal("b", [[3.0, 4.0], [3.0, 1.0]], t=1.0, max_speed=0.5)
    pos = {"a": np.array([2.45, 4.0]), "b": np.array([3.0, 4.0])}
    t, t_sent = 0.0, None
    while t <= t_end:
        for ch in co.update(t, pos if t >= 1.0 else {"a": pos["a"]}):   # b shows up 1 s after a
            if ch.robot == "b" and co.jams.aside("b") == "a" and t_sent is None:
                t_sent, pos = t, {"a": np.asarray(a_then, float), "b": np.asarray(ch.path[-1], float)}
        if t_sent is not None and t > t_sent and co.jams.aside("b") is None:
            return t_sent, t, co.jams
        t += 0.5
    return t_sent, None, co.jams


def test_a_pocket_ends_once_the_jammed_robot_turned_past_the_spot():
    # a turned north past b's spot (3, 4): 0.7 m past it along its route, 0.5 m from it in a straight line
    a_then = (3.3, 4.4)
    t0, t1, rule = _pocket_then_turn(JamParams(release_past=True), a_then)
    assert t0 is not None
    assert t1 is not None and t1 - t0 <= 1.0, (t0, t1)
    assert rule.released == 1 and rule.in_vain == 0
    # the other tests do not see it go by: b holds to ``hold_time``, in vain, at the same step
    s0, s1, rule0 = _pocket_then_turn(JamParams(release_past=False), a_then)
    assert s0 == t0
    assert s1 is not None and s1 - s0 >= rule0.params.hold_time, (s0, s1)
    assert rule0.in_vain == 1 and rule0.released == 0


def test_a_pocket_is_held_while_the_jammed_robot_is_short_of_the_spot():
    """a moved on 0.55 m but is still short of b's spot along its route (and not 1 m farther from the
    pocket): b holds to ``hold_time`` with the option as without it."""
    t0, t1, rule = _pocket_then_turn(JamParams(release_past=True), (3.0, 4.0))
    assert t0 is not None and t1 is not None and t1 - t0 >= rule.params.hold_time, (t0, t1)
    assert rule.in_vain == 1
