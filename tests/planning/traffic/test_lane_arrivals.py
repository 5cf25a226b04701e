"""Robots arriving at a goal in the lane of a mouth in use (issue 10, `LaneRule._clear_mouths`).

Two 30 s windows of the 30-minute, 60-robot narrow-map runs (`bench.traffic.lifelong_run(lifelong_world(
"narrow"), 60, 1800, True, seed)`, main 492284e), both cut from traces of the runs
(docs/traffic-rounds.md, "The
last windows of the narrow map"):

- seed 1, r033 38 s from 462 s: 0.76 m from its goal (24.45, 18.15), 0.07 m off the west mouth of aisle
  33, driving to it at full speed while r057, granted the aisle, came east 1.45 m from that mouth: it was
  sent to a wait point at once, turned back into r057's way, was pushed into the aisle by it, backed out
  by the far mouth ahead of it (5 m) and came back through the aisle on its turn. It was at its goal
  first: the lane goes to the first robot there, as a passage's turn does.
- seed 2, r027 34 s from 867 s: its goal (22.55, 12.25) 0.55 m off the east mouth of aisle 20; it came
  within ``ARRIVING_M`` at 868 s, was pushed off by the convoy behind it and a jam pocket, and came back
  0.33 m from its goal at 881.75 s: the arrival clock started at 868 s was still there, so it was sent
  aside at once (and drove within 0.07 m of its goal on the way to the wait point). The clock now runs
  only while the robot is arriving without a break.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator
from planning.traffic.lanes import PARKED_S

R = 0.25
WORLD = lifelong_world("narrow")


def test_a_robot_at_its_goal_in_a_lane_before_the_robot_entering_may_arrive_first():
    co = Coordinator(WORLD, R)
    a_at = np.array([23.08, 17.97])                 # r057 at 461.05 s, granted aisle 33 eastward
    co.set_goal("a", [a_at, [24.0, 18.15], [29.5, 18.15], [30.2, 18.15]], t=0.0, max_speed=0.5)
    c = co.crossings("a")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - [24.52, 18.15])) < 0.1   # the west mouth of aisle 33
    goal, x_at = np.array([24.45, 18.15]), np.array([24.05, 17.51])            # r033, 0.76 m from its goal
    co.set_goal("x", [x_at, goal], t=0.0, max_speed=0.5)
    assert not co.crossings("x")
    co.update(0.05, {"a": a_at, "x": x_at})
    assert "a" in co.holders(c.passage)
    # both drive on at 0.4 m/s: x is at its goal first, it is not sent back into a's way
    va, vx = np.array([0.4, 0.0]), (goal - x_at) / np.hypot(*(goal - x_at)) * 0.4
    t = 0.05
    while t < 1.5:
        t += 0.25
        co.update(t, {"a": a_at + va * t, "x": x_at + vx * t})
        assert not co.intrusions.backing_out("x"), t
        assert np.allclose(co._robots["x"].path[-1], goal)


def test_a_robot_first_at_a_lane_that_does_not_arrive_steps_aside_in_bounded_time():
    co = Coordinator(WORLD, R)
    a_at = np.array([23.08, 17.97])
    co.set_goal("a", [a_at, [24.0, 18.15], [29.5, 18.15], [30.2, 18.15]], t=0.0, max_speed=0.5)
    goal, x_at = np.array([24.45, 18.15]), np.array([24.05, 17.51])
    co.set_goal("x", [x_at, goal], t=0.0, max_speed=0.5)
    t = 0.0
    while not co.intrusions.backing_out("x") and t < 10.0:     # both stand still
        t += 0.25
        co.update(t, {"a": a_at, "x": x_at})
    d = np.hypot(*(goal - x_at))
    assert PARKED_S <= t <= PARKED_S + d / (0.5 * co.params.speed_factor) + 0.5   # the time to drive there
    assert not np.allclose(co._robots["x"].path[-1], goal)                         # and park, then aside


def test_the_arrival_clock_starts_again_when_a_robot_comes_back_to_its_goal():
    co = Coordinator(WORLD, R)
    co.jams = None
    a_at = np.array([23.07, 10.46])                 # r052 at 881.75 s, granted aisle 20 westward
    co.set_goal("a", [a_at, [22.6, 12.45], [17.0, 12.45], [16.0, 12.45]], t=0.0, max_speed=0.5)
    c = co.crossings("a")[0]
    assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - [22.0, 12.45])) < 0.2    # the east mouth of aisle 20
    goal = np.array([22.55, 12.25])
    near, away = np.array([22.77, 12.5]), np.array([23.85, 13.35])  # 0.33 m from its goal; pushed off, 1.7 m
    co.set_goal("x", [near, goal], t=0.0, max_speed=0.5)
    t = 0.0
    for _ in range(3):                              # arriving for 0.75 s (less than PARKED_S) ...
        t += 0.25
        co.update(t, {"a": a_at, "x": near})
    assert "a" in co.holders(c.passage) and not co.intrusions.backing_out("x")
    while t < 10.0:                                 # ... pushed off its goal and out of the lane ...
        t += 0.25
        co.update(t, {"a": a_at, "x": away})
    back = t
    while t < back + PARKED_S - 0.25:               # ... and back: it may arrive again, PARKED_S
        t += 0.25
        co.update(t, {"a": a_at, "x": near})
        assert not co.intrusions.backing_out("x"), t
    co.update(back + PARKED_S + 0.25, {"a": a_at, "x": near})
    assert co.intrusions.backing_out("x")           # it stood there: now it steps aside
