"""A robot stopped in front of a mouth that robots granted the passage must enter by (issue 10,
`planning.traffic.lanes.LaneRule._clear_stuck`).

Narrow-aisle map, 60 robots, 30 min, seed 1 (`bench.traffic.lifelong_run(lifelong_world("narrow"), 60,
1800, True, 1)`): r016, out of aisle 30 for a goal south of it, (37.25, 10.45), stood 0.3 m in front of
the east mouth of aisle 26 (35.68, 14.35) from 1446 s to 1476 s, while r006 and r049, granted aisle 26 by
that mouth, stood 0.4-0.8 m behind it waiting to enter, and boxed it in: each waited for the other, out of
every passage (the jam rule neither moves nor re-plans a robot that near a passage; the lane rule cleared
only robots near their goals). r002, r006 and r049 went 34-41 s without a task. A robot stopped in such a
lane for `LANE_STUCK_S` now steps aside to a wait point beside the mouth, wherever its goal is.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator
from planning.traffic.lanes import LANE_MOVED_M, LANE_STUCK_S

R = 0.25
MOUTH = np.array([35.68, 14.35])          # the east mouth of aisle 26 (y = 14.35 m), as the map's
A_AT = np.array([36.1, 14.7])             # a, granted aisle 26, 0.45 m before its entry
X_AT = np.array([35.95, 14.1])            # x, 0.37 m in front of the mouth, its goal 4 m south-east
X_GOAL = np.array([37.25, 10.45])


def _scene() -> tuple[Coordinator, int]:
    """Robot ``a`` granted aisle 26 by its east mouth (from the cross aisle's north, west through the aisle),
    robot ``x`` in front of that mouth on its way south. Returns the coordinator and the mouth's id."""
    co = Coordinator(lifelong_world("narrow"), R)
    co.set_goal("a", [[36.9, 17.0], [36.3, 14.35], [30.3, 14.35]], t=0.0, max_speed=0.5)
    c = co.crossings("a")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - MOUTH)) < 0.05   # the map is the bench's
    co.set_goal("x", [X_AT, [36.8, 12.0], X_GOAL], t=0.0, max_speed=0.5)
    assert not co.crossings("x")                                         # x goes by, through no passage
    return co, c.mouth_in


def test_a_robot_stopped_in_front_of_a_mouth_in_use_steps_aside_for_the_robots_granted_it():
    co, mouth = _scene()
    co.update(0.5, {"a": A_AT, "x": X_AT})
    assert "a" in co.holders(co.crossings("a")[0].passage)               # a is granted, about to enter
    t = 1.0
    co.update(t, {"a": A_AT, "x": X_AT})                                 # x stopped in its mouth's lane
    while t < 1.0 + LANE_STUCK_S - 0.25:
        assert not co.intrusions.backing_out("x"), t                     # not before it has stood there
        t += 0.5
        co.update(t, {"a": A_AT, "x": X_AT})
    co.update(1.0 + LANE_STUCK_S + 0.25, {"a": A_AT, "x": X_AT})
    assert co.intrusions.backing_out("x")                                # stopped in the lane: it steps aside
    end = co._robots["x"].path[-1]
    assert np.min(np.hypot(*(co.pm.wait_slots(mouth) - end).T)) < 1e-9   # to a wait point beside the mouth
    assert "a" in co.holders(co.crossings("a")[0].passage)               # a keeps its turn


def test_a_robot_driving_through_the_lane_of_a_mouth_in_use_is_left_alone():
    co, _mouth = _scene()
    co.update(0.5, {"a": A_AT, "x": X_AT})
    t, q = 1.0, X_AT.copy()
    step = np.array([0.5, -1.0]) / np.hypot(0.5, 1.0) * (LANE_MOVED_M + 0.05)   # along its way, every 0.5 s
    while t < 1.0 + 2 * LANE_STUCK_S:
        co.update(t, {"a": A_AT, "x": q})
        assert not co.intrusions.backing_out("x"), t
        t, q = t + 0.5, q + step if np.hypot(*(q - MOUTH)) < 0.8 else q
    assert np.allclose(co._robots["x"].path[-1], X_GOAL)


def test_a_robot_stopped_in_a_lane_is_not_sent_past_the_robot_entering():
    """The first version sent a robot to the mouth's first free wait point, behind the robot about to enter
    (narrow map, 60 robots, 30 min, seed 1: r038 was pushed into aisle 13 ahead of r033 and through it, 34
    s): a wait point whose straight way passes a holder of the passage is skipped."""
    co, mouth = _scene()
    a_at, x_at = np.array([36.4, 13.95]), np.array([35.9, 14.55])   # a between x and the first wait point
    slots = co.pm.wait_slots(mouth)
    t = 0.5
    while t < 1.0 + LANE_STUCK_S + 0.5:
        co.update(t, {"a": a_at, "x": x_at})
        t += 0.5
    assert co.intrusions.backing_out("x")
    end = co._robots["x"].path[-1]
    assert not np.allclose(end, slots[0]) and np.min(np.hypot(*(slots - end).T)) < 1e-9
