"""A robot on its way to a wait point, stopped in the lane of another passage's mouth (issue 10,
`LaneRule._clear_stuck`, `LaneRule._slot_clear_of`).

A 30 s window of the 30-minute, 60-robot narrow-map run (`bench.traffic.lifelong_run(lifelong_map(
"narrow 0.9 m aisles")[0], 60, 1800, True, 2)`, main 68c1d12), cut from a trace of the run
(docs/traffic-rounds.md,
"A robot pushed into a passage behind one backing out of it"): r057, re-routed by aisle 21 and on its way
to a wait point of that aisle's west mouth (a hold path, no request yet), stood 0.2 m in front of the east
mouth of aisle 28 from 860 to 876 s, with r007, granted aisle 28 westward, pressed 0.51-0.56 m against it
and r027 granted behind: r007 42 s and r027 32 s without progress. `_clear_stuck` left it alone (a robot
with a hold path), and had it not, every wait point's way started at r057's centre, closer than
``2 r + 0.05`` to r007: none was "clear".
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator
from planning.traffic.lanes import LANE_STUCK_S

R = 0.25
WORLD = lifelong_world("narrow")
MOUTH = np.array([21.98, 16.25])          # the east mouth of aisle 28
H_AT = np.array([22.45, 15.72])           # r007 at 864 s, granted aisle 28 westward
X_AT = np.array([22.16, 16.17])           # r057, 0.2 m from the mouth, 0.54 m from r007


def _scene() -> tuple[Coordinator, int]:
    co = Coordinator(WORLD, R)
    co.set_goal("h", [H_AT, [21.6, 16.25], [10.6, 16.25], [9.0, 17.0], [7.25, 22.55]], t=0.0, max_speed=0.5)
    c = co.crossings("h")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - MOUTH)) < 0.05
    # its goal east of aisle 21, by the aisle: more than `grant_distance` from its mouth, so not asking yet
    co.set_goal("x", [X_AT, [23.6, 15.0], [23.6, 12.45], [24.6, 12.45], [28.9, 12.45], [30.45, 10.75]],
                t=0.0, max_speed=0.5)
    assert co.crossings("x")[0].passage != c.passage
    return co, c


def test_a_robot_on_its_way_to_a_wait_point_stopped_in_a_lane_in_use_steps_aside_away_from_the_holder():
    co, c = _scene()
    t = 0.0
    while not co.intrusions.backing_out("x") and t < 10.0:      # both stand still
        t += 0.05
        co.update(t, {"h": H_AT, "x": X_AT})
        if t < 1.0:
            rx = co._robots["x"]
            assert "h" in co.holders(c.passage) and rx.hold and rx.t_req is None and not rx.granted
    assert co.intrusions.backing_out("x") and t <= LANE_STUCK_S + 0.5, t
    end = co._robots["x"].path[-1]
    slots = co.pm.wait_slots(c.mouth_in)
    assert np.min(np.hypot(*(slots - end).T)) < 1e-9            # a wait point of that mouth ...
    e = end - X_AT
    assert float((H_AT - X_AT) @ e) <= 0.0                      # ... whose way leads away from the holder


def test_a_robot_arriving_at_its_goal_keeps_the_strict_way_test():
    """`_clear_mouths` (a robot near its goal in the lane) still sends it nowhere past a holder pressed
    against it: it may be driving by (the seventh round's rule, unchanged)."""
    co, c = _scene()
    co.set_goal("x", [X_AT, [22.3, 16.5]], t=0.0, max_speed=0.5)     # its goal 0.37 m on, in the lane
    t = 0.0
    while t < 6.0:
        t += 0.05
        co.update(t, {"h": H_AT, "x": X_AT})
        assert not co.intrusions.backing_out("x"), t


X_010 = np.array([7.98, 16.09])           # seed 3, r010 at 1065 s, 0.33 m from the east mouth of aisle 27


def test_a_robot_stuck_against_a_holder_that_still_moves_keeps_the_strict_way_test():
    """Seed 3 (main 61568ec, narrowwin2's trace): r010, driving south past the east mouth of aisle 27
    (mouth 52, (7.68, 16.25)), stood 3 s in its lane while r032, granted the aisle westward, pushed past it
    0.51-0.56 m away; `_clear_stuck` sent it to a wait point north-east, away from r032 (the relaxed way
    test), and it was pushed into the aisle ahead of r032 and went on through it: 34 s without progress.
    Here the holder circles r010 0.53 m from it at 0.15 m/s for 4.3 s (it moves `LANE_MOVED_M` in less
    than `LANE_STUCK_S`), on the side away from the wait points, then stops: r010 stays while it moves
    (every way passes it closer than ``2 r + 0.05``), and steps aside once both have stood still."""
    co = Coordinator(WORLD, R)
    a0, a1, v, rad = np.radians(-30.0), np.radians(-100.0), 0.15, 0.53
    t_stop = (a0 - a1) * rad / v

    def h_at(t: float) -> np.ndarray:
        a = a0 - min(t, t_stop) * v / rad
        return X_010 + rad * np.array([np.cos(a), np.sin(a)])

    co.set_goal("h", [h_at(0.0), [7.68, 16.25], [3.32, 16.25], [2.75, 24.15]], t=0.0, max_speed=0.5)
    c = co.crossings("h")[0]
    assert c.passage == 27 and np.hypot(*(co.pm.mouth_centre(c.mouth_in) - [7.68, 16.25])) < 0.05
    co.set_goal("x", [X_010, [8.2, 15.0], [8.2, 2.0], [5.25, 0.85]], t=0.0, max_speed=0.5)
    assert co.crossings("x") == []
    t = 0.0
    while not co.intrusions.backing_out("x") and t < 12.0:
        t = round(t + 0.05, 2)
        co.update(t, {"h": h_at(t), "x": X_010})
        if t < 1.0:
            assert "h" in co.holders(27) and not co._robots["x"].hold
    assert co.intrusions.backing_out("x"), t
    assert t >= t_stop + LANE_STUCK_S - 1.0, (t, t_stop)     # not while the holder moved
    end = co._robots["x"].path[-1]
    assert np.min(np.hypot(*(co.pm.wait_slots(c.mouth_in) - end).T)) < 1e-9
