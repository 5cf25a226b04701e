"""A robot near its goal in the lane of a mouth in use is sent only to a wait point whose way is clear (issue
10, `LaneRule._clear_mouths`).

Narrow-aisle map, 60 robots, 30 min, seed 3 (`bench.traffic.lifelong_run(lifelong_world("narrow"), 60, 1800,
True, 3)`, main 3480b8c; docs/traffic-rounds.md, "The far mouth's turn-outs"): r037 66 s from 281 s. Its goal
(22.85, 10.45) lies 0.87 m east of the east mouth of aisle 16; 0.55 m from it at 281.1 s, with r041 and r033
granted the aisle westward closing in on the mouth from the north-east and the south-east, the lane rule sent
it at once (not first at the lane) to the wait point (23.23, 9.5), a straight way through r033 (0.01 m from
it). It turned into r033's way, was pushed into the aisle ahead of r041 and r033 at 282.5 s, and `_turn_out`
backed it out by the west mouth ahead of them: 13 m through the aisle and 13 m back. A wait point is now
chosen, as `_clear_stuck` chooses it, only when its straight way passes no robot holding the passage; when
none is, the robot is not sent and is looked at again at the next update.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import lifelong_world
from planning.traffic import Coordinator

R = 0.25
WORLD = lifelong_world("narrow")
MOUTH = np.array([21.98, 10.55])          # the east mouth of aisle 16 (y = 10.55 m), as the map's
A_AT = np.array([22.98, 10.95])           # r041 at 281.0 s, granted aisle 16 westward
B_AT = np.array([23.03, 9.82])            # r033, the same
X_AT = np.array([22.40, 10.77])           # r037, 0.55 m from its goal
X_GOAL = np.array([22.85, 10.45])


def _scene(holders: dict[str, np.ndarray]) -> Coordinator:
    co = Coordinator(WORLD, R)
    co.jams = None                        # the lane rule alone
    for rid, at in holders.items():
        co.set_goal(rid, [at, [22.3, 10.55], [10.0, 10.55], [9.0, 10.55]], t=0.0, max_speed=0.5)
        c = co.crossings(rid)[0]
        assert np.hypot(*(co.pm.mouth_centre(c.mouth_in) - MOUTH)) < 0.05    # the map is the bench's
    co.set_goal("x", [X_AT, X_GOAL], t=0.0, max_speed=0.5)
    assert not co.crossings("x")
    return co


def _passes(a: np.ndarray, b: np.ndarray, q: np.ndarray) -> float:
    """The distance [m] of point ``q`` from segment ``a``-``b``."""
    e = b - a
    f = min(max(float((q - a) @ e) / float(e @ e), 0.0), 1.0)
    return float(np.hypot(*(a + f * e - q)))


def test_a_robot_near_its_goal_is_not_sent_across_the_robots_entering():
    co = _scene({"a": A_AT, "b": B_AT})
    co.update(0.05, {"a": A_AT, "b": B_AT, "x": X_AT})
    p = co.crossings("a")[0].passage
    assert {"a", "b"} <= set(co.holders(p))           # both granted, about to enter by the east mouth
    # a and b close in on the mouth at 0.3 m/s, x stands 0.55 m from its goal (not first at the lane)
    t, va, vb = 0.05, (MOUTH - A_AT) / np.hypot(*(MOUTH - A_AT)) * 0.3, (MOUTH - B_AT) / np.hypot(*(
        MOUTH - B_AT)) * 0.3
    while t < 2.0:
        t += 0.1
        pa, pb = A_AT + va * (t - 0.05), B_AT + vb * (t - 0.05)
        co.update(t, {"a": pa, "b": pb, "x": X_AT})
        if co.intrusions.backing_out("x"):            # sent aside: its way there passes neither holder
            end = co._robots["x"].path[-1]
            assert min(_passes(X_AT, end, pa), _passes(X_AT, end, pb)) >= 2 * R + 0.05, t
            break
    else:
        assert np.allclose(co._robots["x"].path[-1], X_GOAL)   # not sent: it keeps its goal


def test_a_robot_near_its_goal_still_steps_aside_when_a_wait_points_way_is_clear():
    co = _scene({"a": A_AT})                          # only the robot from the north-east
    t = 0.0
    while not co.intrusions.backing_out("x") and t < 10.0:    # both stand still: x steps aside in time
        t += 0.25
        co.update(t, {"a": A_AT, "x": X_AT})
    assert co.intrusions.backing_out("x"), t
    end = co._robots["x"].path[-1]
    assert np.min(np.hypot(*(co.pm.wait_slots(co.crossings("a")[0].mouth_in) - end).T)) < 1e-9
    assert _passes(X_AT, end, A_AT) >= 2 * R + 0.05


def test_a_robot_held_near_a_goal_stopped_in_the_lane_of_the_robot_it_waits_for_steps_aside():
    """Narrow map, 60 robots, 30 min, seed 1, on the first commit of this change: r040, held by goal
    reservation for r058 (their goals 0.51 m apart north of the east mouth of aisle 30), was pushed from its
    wait spot into that mouth's lane while r058, granted the aisle, was leaving by it: r058 stopped 0.1 m
    inside, r040 waited for it, and the lane rules left r040 alone (a robot with a hold path): r030, r040
    and r058 went 73-80 s without progress, two more behind them. A robot held near a goal now counts, like
    any other stopped there, as stuck in the lane."""
    co = Coordinator(WORLD, R)
    co.jams = None
    a_at, a_goal = np.array([35.45, 16.28]), np.array([36.25, 17.35])      # r058 at 1700 s, inside
    x_at, x_goal = np.array([36.14, 16.34]), np.array([36.35, 17.85])      # r040, in front of the mouth
    co.set_goal("a", [a_at, [36.0, 16.28], a_goal], t=0.0, max_speed=0.5)
    co.set_goal("x", [[36.4, 14.0], x_goal], t=0.0, max_speed=0.5)
    pos = {"a": a_at, "x": np.array([36.4, 14.5])}
    t = 0.0
    while co.waiting_for("x") != "a" and t < 3.0:        # x comes up behind a's goal: held for a
        t += 0.25
        co.update(t, pos)
    assert co.waiting_for("x") == "a"
    p = co.pm.label[tuple(co.grid.world_to_cell(*a_at))[::-1]]
    assert "a" in co.holders(int(p)) and co.crossings("a") and co.crossings("a")[0].mouth_in == 0
    pos["x"] = x_at                                      # pushed off its wait spot into the mouth's lane
    t0 = t
    while not co.intrusions.backing_out("x") and t < t0 + 10.0:
        t += 0.25
        co.update(t, pos)
    assert co.intrusions.backing_out("x"), t             # it steps aside for a, in bounded time
    end = co._robots["x"].path[-1]
    assert _passes(x_at, end, a_at) >= 2 * R + 0.05
