"""A pocket that frees nobody ends early (issue 10, `planning.traffic.jams`, ``JamParams.idle_release``).

Bundled warehouse, 60 robots, 30 min, seed 2 (main 3480b8c): 99 of the 312 pockets were held the whole
``hold_time`` (6 s) with the jammed robot still not by, 594 of the 1377 robot-seconds spent in pockets.
In the crowd at the crossing (12.3, 9.9) r034 and r036 were sent aside for r003 at 1501.0 and 1502.0 s;
r003 moved 0.20 and 0.14 m in the next 3 s (boxed in by others), and both were held to 1507.0 / 1508.0 s,
r036 driving to its pocket through r024 (that robot's 30 s window). The jammed robots freed by a pocket in
the same trace had moved 0.55-1.5 m 3 s after it was given. Now a pocket whose jammed robot has not moved
``idle_move`` (0.25 m) from where it stood ``idle_release`` (3 s) after it was given ends there, counted in
vain (so that robot is not sent aside for the same jam again, ``memory``).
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


def _hold(params: JamParams, a_speed: float) -> tuple[float, float, int, int]:
    """Robot a bound east along y = 4 m, robot p parked at its goal 0.55 m ahead in a's way. p drives to
    the pocket it is sent to for a at once; from then a drives east at ``a_speed`` [m/s]. Returns when p was
    sent and when it got its route back [s], and the rule's ``released`` and ``in_vain``."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, params)
    co.set_goal("a", [[2.0, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("p", [[3.0, 4.0], [3.0, 4.0]], t=0.0, max_speed=0.5)
    pos = {"a": np.array([2.45, 4.0]), "p": np.array([3.0, 4.0])}
    t, t_sent, t_back = 0.0, None, None
    while t <= 30.0 and t_back is None:
        for ch in co.update(t, pos):
            if ch.robot == "p" and co.jams.aside("p") == "a":
                t_sent = t
                pos["p"] = np.asarray(ch.path[-1])
            elif ch.robot == "p" and t_sent is not None:
                t_back = t
        if t_sent is not None:
            pos["a"] = pos["a"] + np.array([a_speed * 0.5, 0.0])
        t += 0.5
    assert t_sent is not None and t_back is not None
    return t_sent, t_back, co.jams.released, co.jams.in_vain


def test_a_pocket_whose_jammed_robot_does_not_move_ends_at_idle_release():
    jp = JamParams()
    assert 0 < jp.idle_release < jp.hold_time
    t_sent, t_back, released, in_vain = _hold(jp, a_speed=0.0)       # a stays boxed in
    assert t_back - t_sent <= jp.idle_release + jp.period + 1e-9, (t_sent, t_back)
    assert (released, in_vain) == (0, 1)
    # the rule before: held the whole hold_time
    t0, t1, _r, _v = _hold(JamParams(idle_release=0.0), a_speed=0.0)
    assert t1 - t0 >= jp.hold_time - 1e-9, (t0, t1)


def test_a_pocket_whose_jammed_robot_creeps_on_is_held_as_before():
    """a moves 0.45 m in 3 s (0.15 m/s): the pocket is doing its job, it is not ended at idle_release."""
    jp = JamParams()
    t_sent, t_back, _released, _in_vain = _hold(jp, a_speed=0.15)
    t0, t1, r0, v0 = _hold(JamParams(idle_release=0.0), a_speed=0.15)
    assert t_back - t_sent > jp.idle_release + jp.period, (t_sent, t_back)
    assert (t_sent, t_back, _released, _in_vain) == (t0, t1, r0, v0)
