"""A robot driving past a jammed one is not sent to a pocket (issue 10, `planning.traffic.jams`, open floor).

On the bundled warehouse (no passage: the jam rule is all coordination does there) 69 % of the pockets
went to robots that were making progress themselves and were counted as blockers because they drove at
the jammed robot (the rule's ``approach``); 137 of 546 (seeds 3 and 4, 30 min, 60 robots) to robots whose
own way did not lead to the jammed robot at all: a crowd that clears by itself (docs/traffic.md,
"Coordination on an open floor"). A moving blocker now gets a pocket only when the jam is mutual: the
jammed robot lies in the band of its own path too (PIBT's conflict is two agents wanting each other's
place, Okumura et al. 2022).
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


def _pockets_for_passing_b(params: JamParams, b_goal: tuple[float, float]) -> list[tuple[float, str]]:
    """a stands at (2.45, 4) bound east (jammed from 6 s); b drives from 5 s at 0.5 m/s towards ``b_goal``
    through a's band, towards a. Returns the pockets given (time, robot)."""
    co = Coordinator(_open_floor(), R)
    co.jams = JamRule(co, params)
    a = np.array([2.45, 4.0])
    s = np.array([3.785, 4.18])
    d = (np.asarray(b_goal) - s) / np.hypot(*(np.asarray(b_goal) - s))
    co.set_goal("a", [a.tolist(), [10.0, 4.0]], t=0.0, max_speed=0.5)
    out, t = [], 0.0
    while t <= 7.5:
        pos = {"a": a}
        if t >= 5.0:
            if "b" not in co._robots:
                co.set_goal("b", [s.tolist(), list(b_goal)], t=t, max_speed=0.5)
            pos["b"] = s + (t - 5.0) * 0.5 * d
        for ch in co.update(t, pos):
            if co.jams.aside(ch.robot) is not None:
                out.append((t, ch.robot))
        t += 0.5
    return out


def test_a_robot_driving_past_a_jammed_one_is_not_sent_aside():
    # b's way leads north-west, past a (1 m from it): it clears a's band by itself
    assert _pockets_for_passing_b(JamParams(), (1.0, 6.5)) == []
    # the rule before: b counted as a blocker (it comes at a) and sent to a pocket
    before = _pockets_for_passing_b(JamParams(moving_mutual_only=False), (1.0, 6.5))
    assert before and before[0][1] == "b", before


def test_a_robot_driving_at_a_jammed_one_is_still_sent_aside():
    # b's way leads through a (towards (1.2, 3.9)): the two block each other, b steps aside
    got = _pockets_for_passing_b(JamParams(), (1.2, 3.9))
    assert got and got[0][1] == "b", got
