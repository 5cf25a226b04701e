"""A robot pushed into a passage while another backs out of it (issue 10, `IntrusionRule._reserve`).

A 30 s window of the 30-minute, 60-robot narrow-map run (`bench.traffic.lifelong_run(lifelong_map(
"narrow 0.9 m aisles")[0], 60, 1800, True, 1)`, main 68c1d12), cut from a trace of the run
(docs/traffic-rounds.md,
"A robot pushed into a passage behind one backing out of it"): r015, driving south past the west mouth of
aisle 16, was pushed into it at 860 s by r013 and r034 entering and backed out by that mouth; at 862.25 s
r013, pushed in 0.5 m behind it, was found inside and the aisle reserved for it eastward: nose to nose for
10 s, then r015 was turned out by the far mouth ahead of r013, 12 m through the aisle and round (60 s
without progress). A robot backing out holds no grant, so the reservation did not see it.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator

R = 0.25
WORLD = lifelong_world("narrow")
WEST, EAST = np.array([10.22, 10.55]), np.array([21.98, 10.55])    # aisle 16's mouths


def _scene() -> tuple[Coordinator, int, dict]:
    """h granted aisle 16 eastward, 4 m inside; x pushed in at the west mouth behind it, backing out."""
    co = Coordinator(WORLD, R)
    h_out = np.array([9.3, 10.55])
    co.set_goal("h", [h_out, [21.5, 10.55], [23.27, 11.6], [30.0, 11.6]], t=0.0, max_speed=0.5)
    c = co.crossings("h")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - WEST)) < 0.1
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_out) - EAST)) < 0.1
    co.update(0.05, {"h": h_out})
    assert "h" in co.holders(c.passage)
    pos = {"h": np.array([14.0, 10.55]), "x": np.array([10.8, 10.55])}   # r015 at 860 s, 0.6 m in
    co.set_goal("x", [pos["x"], [9.85, 10.15], [9.85, 3.25], [11.95, 2.05]], t=0.1, max_speed=0.5)
    co.update(0.1, pos)
    b = co.intrusions._backout.get("x")
    assert b is not None and b.passage == c.passage
    assert np.hypot(*(co.pm.mouth_centre(b.mouth) - WEST)) < 0.1        # out by the west mouth, ahead of h
    return co, c.passage, pos


def test_a_robot_pushed_in_behind_one_backing_out_is_not_granted_the_passage_against_it():
    co, p, pos = _scene()
    pos["a"] = np.array([10.3, 10.56])        # r013 at 862.25 s, 0.5 m behind x, going east
    co.set_goal("a", [pos["a"], [21.5, 10.55], [23.27, 11.6], [30.0, 11.6]], t=0.15, max_speed=0.5)
    t = 0.15
    while t < 2.0:
        t += 0.05
        co.update(t, pos)
        assert "a" not in co.holders(p), t    # not against x, which goes out west
        assert co.intrusions.backing_out("x")
    b = co.intrusions._backout.get("a")
    assert b is not None and np.hypot(*(co.pm.mouth_centre(b.mouth) - WEST)) < 0.1   # out west, ahead of x
    assert not co.holders(p).keys() - {"h"}

