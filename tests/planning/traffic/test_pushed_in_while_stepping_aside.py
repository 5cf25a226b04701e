"""A robot stepping off a mouth's lane, pushed into the passage (issue 10, `IntrusionRule.step`).

A 30 s window of the 30-minute, 60-robot narrow-map run (`bench.traffic.lifelong_run(lifelong_map(
"narrow 0.9 m aisles")[0], 60, 1800, True, 3)`, main 10457dd), cut from a trace of the run
(docs/traffic-rounds.md, "Narrow seed 3's 83 s window on the merged code"): r005, arriving at its goal
(9.55, 6.65) in the lane of aisle 8's west mouth while a convoy held the aisle eastward, was sent by
`_clear_mouths` to a wait point at 749.7 s and pushed into the aisle at 752.2 s (r051 passing north beside
it, r035 driving north into its way). r035 and r009, granted the aisle and not yet in, kept their grants
(an intruder's `_back_out` takes them, but r005 was already backing out), entered behind it and pushed it
12 m east through the aisle: 83 s without progress.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator

R = 0.25
WORLD = lifelong_world("narrow")
WEST = np.array([10.22, 6.75])             # aisle 8's west mouth (13)
EAST_WAY = [[21.5, 6.75], [23.23, 7.8]]    # on through the aisle and out east


def test_holders_entering_behind_a_robot_pushed_in_while_stepping_aside_queue_again():
    co = Coordinator(WORLD, R)
    h0 = np.array([9.3, 6.75])
    co.set_goal("h", [h0, *EAST_WAY], t=0.0, max_speed=0.5)
    c = co.crossings("h")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - WEST)) < 0.1
    co.update(0.05, {"h": h0})
    p = c.passage
    # 749.5 s: h (r032) inside going east; a (r035) from the south and b (r009) from the north to enter
    # by the west mouth; x (r005) at its goal in the lane; w (r051) passing north beside it
    pos = {"h": np.array([13.4, 6.75]), "a": np.array([9.71, 4.72]), "b": np.array([9.46, 7.98]),
           "x": np.array([9.6, 6.67]), "w": np.array([9.36, 6.60])}
    for r in "ab":
        co.set_goal(r, [pos[r], [9.75, 6.75], *EAST_WAY], t=0.1, max_speed=0.5)
    co.set_goal("x", [pos["x"], [9.55, 6.65]], t=0.1, max_speed=0.5)
    co.set_goal("w", [pos["w"], [9.0, 8.0], [9.0, 20.0]], t=0.1, max_speed=0.5)
    t = 0.1
    while not co.intrusions.backing_out("x") and t < 5.0:
        t = round(t + 0.05, 2)
        co.update(t, pos)
    assert co.intrusions.backing_out("x"), t                   # sent off the lane (`_clear_mouths`)
    assert {"a", "b"} <= co.holders(p).keys()
    pos["x"] = np.array([10.45, 6.73])                         # 752.2 s: pushed in, 0.2 m past the mouth
    t_in = t
    while t < t_in + 1.0:
        t = round(t + 0.05, 2)
        co.update(t, pos)
        assert not co.holders(p).keys() & {"a", "b"}, t       # they queue again, not in behind it
        b = co.intrusions._backout.get("x")
        assert b is not None and np.hypot(*(co.pm.mouth_centre(b.mouth) - WEST)) < 0.1   # out west
    for r in "ab":    # held at the mouth, or gone another way (`Repairs._quicker`): not in behind x
        cr = co.crossings(r)
        assert co._robots[r].hold or not cr or cr[0].passage != p or cr[0].mouth_in != c.mouth_in, r
    assert "h" in co.holders(p)
