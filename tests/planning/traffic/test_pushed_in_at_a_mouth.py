"""A robot stepping off a mouth's lane and pushed into the passage (issue 10, `IntrusionRule._turn_out`).

A 30 s window of the 30-minute, 60-robot narrow-map run (`bench.traffic.lifelong_run(lifelong_map(
"narrow 0.9 m aisles")[0], 60, 1800, True, 3)`, main 171bf07), cut from a trace of the run
(docs/traffic-rounds.md, "Narrow seed 3's 83 s window on the merged code"): aisle 8 granted eastward to a
convoy (r032 and r011 inside, r035 from the south and r009 from the north granted, not yet in), r005, at
its goal (9.55, 6.65) in the lane of the west mouth, was sent by `_clear_mouths` at 749.7 s to the wait
point (8.97, 5.70), a way r035 drove into on its way to the mouth; pushed into the aisle at 752.2 s, r035
entered behind it at 759.7 s and pushed it east at 0.1 m/s; `_turn_out` let it out by the far mouth only at
768.75 s, when r032, ahead of it, had left: 83 s without progress.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator

R = 0.25
WORLD = lifelong_world("narrow")
WEST = np.array([10.22, 6.75])             # aisle 8's west mouth
EAST = np.array([21.98, 6.75])             # and its east mouth
EAST_WAY = [[21.5, 6.75], [23.23, 7.8]]    # on through the aisle and out east
X_GOAL = np.array([9.55, 6.65])


def _convoy() -> tuple[Coordinator, int, dict[str, np.ndarray]]:
    """749.7 s: h (r032) inside going east; a (r035) from the south and b (r009) from the north granted the
    aisle, to enter by the west mouth; x (r005) 0.41 m from its goal in the mouth's lane, pushed there by w
    (r051) passing north-east beside it (the run's positions)."""
    co = Coordinator(WORLD, R)
    h0 = np.array([9.3, 6.75])
    co.set_goal("h", [h0, *EAST_WAY], t=0.0, max_speed=0.5)
    c = co.crossings("h")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - WEST)) < 0.1      # the map is the bench's
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_out) - EAST)) < 0.1
    co.update(0.05, {"h": h0})
    pos = {"h": np.array([13.33, 6.74]), "a": np.array([9.72, 4.82]), "b": np.array([9.45, 7.92]),
           "x": np.array([9.96, 6.73]), "w": np.array([9.41, 6.65])}
    for r in "ab":
        co.set_goal(r, [pos[r], [9.75, 6.75], *EAST_WAY], t=0.1, max_speed=0.5)
    co.set_goal("x", [pos["x"], X_GOAL], t=0.1, max_speed=0.5)
    co.set_goal("w", [pos["w"], [9.0, 8.0], [9.0, 20.0]], t=0.1, max_speed=0.5)
    return co, c.passage, pos


def test_a_robot_pushed_in_follows_the_holders_ahead_out_by_the_far_mouth():
    co, p, pos = _convoy()
    t = 0.1
    while not co.intrusions.backing_out("x") and t < 5.0:
        t = round(t + 0.05, 2)
        co.update(t, pos)
    assert co.intrusions.backing_out("x"), t
    assert {"a", "b"} <= co.holders(p).keys()
    # 752.2 s: x pushed into the aisle, a and b not yet in: its way back out west is clear, it keeps it
    pos.update(x=np.array([10.45, 6.73]), a=np.array([9.70, 5.98]), b=np.array([9.39, 7.42]),
               h=np.array([14.47, 6.75]))
    t_in = t
    while t < t_in + 0.5:
        t = round(t + 0.05, 2)
        co.update(t, pos)
    b = co.intrusions._backout.get("x")
    assert b is not None and np.hypot(*(co.pm.mouth_centre(b.mouth) - WEST)) < 0.1
    # 759.7 s: x pushed 0.6 m into the aisle, a entered behind it (at the mouth), h ahead driving out east
    pos.update(x=np.array([10.82, 6.74]), a=np.array([10.30, 6.75]), h=np.array([17.9, 6.75]),
               b=np.array([9.75, 6.2]))
    t_in = t
    while t < t_in + 0.5:
        t = round(t + 0.05, 2)
        co.update(t, pos)
    assert "a" in co.holders(p) and "h" in co.holders(p)
    b = co.intrusions._backout.get("x")
    assert b is not None and b.passage == p
    # out ahead of a, following h: by the east mouth (on the old code, held to the west mouth until h left)
    assert np.hypot(*(co.pm.mouth_centre(b.mouth) - EAST)) < 0.1, co.pm.mouth_centre(b.mouth)

