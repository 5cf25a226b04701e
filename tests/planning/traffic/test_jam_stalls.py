"""The jam rule's part in the 30 s stalls of the 30-minute lifelong runs (issue 10, `planning.traffic.jams`).

Each scene is cut from a run of `bench.traffic.lifelong_run` (or the narrow-100 one-shot) that the bench
named (the simulator is deterministic, so the moment was traced robot by robot), then re-enacted here on a
small map by driving the `Coordinator` with positions only (no controller), as the other traffic unit
tests do. Each test fails on the code before its fix.
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator
from planning.traffic.jams import JamParams

# a 10 m room (x < 10) and a 4 m one (x > 16) joined by two corridors 0.9 m wide
RECTS = [[10, 0, 16, 1.55], [10, 2.45, 16, 4.55], [10, 5.45, 16, 7]]
NORTH, SOUTH = 5.0, 2.0
R = 0.25


def _co() -> Coordinator:
    co = Coordinator(grid_from_rects(20, 7, 0.05, rects=RECTS), R)
    co.router = None            # no way round: the scene is the one corridor
    return co


def test_a_robot_on_its_way_to_a_wait_point_pushed_back_before_it_asks_is_jammed():
    """Narrow map, seed 2, r040 (38 s from 488 s): with a hold path for aisle 17 (a robot held it the
    other way) but more than ``grant_distance`` from the mouth, so it had not asked for its turn, it was
    pushed back 3 m along the cross aisle by robots coming the other way. The jam rule counted every robot
    with a hold path not granted as waiting: never jammed, nobody stepped aside for it. Now only robots
    that asked (or are in a pocket, or backing out) wait: it is jammed and the pusher steps aside."""
    co = _co()
    co.set_goal("h", [[17.0, SOUTH], [2.0, SOUTH]], t=0.0, max_speed=0.5)     # holds the south one west
    co.set_goal("a", [[4.0, SOUTH], [18.0, SOUTH]], t=0.0, max_speed=0.5)     # a: east through it
    co.set_goal("p", [[5.5, SOUTH + 0.1], [1.0, SOUTH]], t=0.0, max_speed=0.5)   # p drives west, into a
    co.update(0.0, {"h": np.array([15.5, SOUTH]), "a": np.array([4.0, SOUTH]),
                    "p": np.array([5.5, SOUTH + 0.1])})
    assert co.holding("a") and not co.waiting("a")             # a hold path; not asked yet (6 m off)
    jp = JamParams()
    ch, t = [], 0.5
    while not any(c.robot == "p" for c in ch) and t <= jp.jam_time + 2.0:
        pos = {"h": np.array([15.5 - 0.5 * t, SOUTH]), "a": np.array([4.0 - 0.4 * t, SOUTH]),
               "p": np.array([5.5 - 0.4 * t, SOUTH + 0.1])}   # a pushed west ahead of p
        ch = co.update(t, pos)
        t += 0.5
    assert [c.robot for c in ch if c.robot == "p"] == ["p"], ch
    assert t - 0.5 >= jp.jam_time                              # not before a is jammed
    assert co.jams.aside("p") == "a" and not co.waiting("a")


def _open_floor(w: float = 12.0, h: float = 8.0):
    t = 0.2
    return grid_from_rects(w, h, 0.05, rects=[[0, 0, w, t], [0, h - t, w, h], [0, 0, t, h], [w - t, 0, w, h]])


def test_a_robot_released_from_a_pocket_in_vain_is_not_sent_back_for_the_same_jam():
    """Narrow-aisle one-shot, 100 robots: r037 was sent to a jam-rule pocket for a jammed robot and
    released ``hold_time`` later with that robot still jammed, then sent to a pocket again for it, every
    13 s (the makespan went 113 -> 286 s). Now a robot released in vain is not sent aside for the same
    jammed robot again: it goes first (it inherits that robot's priority), and the jammed one steps aside
    for it."""
    co = Coordinator(_open_floor(), R)
    co.set_goal("a", [[2.45, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)     # a drives east ...
    co.set_goal("b", [[3.0, 4.0], [1.0, 4.0]], t=1.0, max_speed=0.5)       # ... b west: nose to nose
    jp = JamParams()
    pos = {"a": np.array([2.45, 4.0]), "b": np.array([3.0, 4.0])}
    sent: list[tuple[float, str, str | None]] = []
    t = 0.0
    while t <= 40.0:
        for c in co.update(t, pos if t >= 1.0 else {"a": pos["a"]}):   # b comes 1 s later
            sent.append((t, c.robot, co.jams.aside(c.robot)))
            if co.jams.aside(c.robot) is not None:
                pos[c.robot] = np.asarray(c.path[-1])         # it drives to its pocket
            elif c.robot == "b":
                pos["b"] = np.array([3.0, 4.0])                # released: back in a's way
        t += 0.5
    pockets = [(t, r, f) for t, r, f in sent if f is not None]
    assert pockets[0][1:] == ("b", "a") and pockets[0][0] < jp.jam_time + 1.5   # a jammed longer
    b_again = [x for x in pockets[1:] if x[1] == "b"]
    assert b_again == [], pockets                      # released in vain: not again for a (turns alternate)
    assert ("a", "b") in [x[1:] for x in pockets]      # b goes first: a steps aside for it


def test_a_robot_that_stepped_off_a_mouth_for_its_goal_is_not_cleared_again_while_it_arrives():
    """Narrow map, seed 1, r048 (120 s from 192 s): its goal in the lane in front of the mouth of aisle
    16, it was sent off the lane 8 times in 115 s (`LaneRule._clear_mouths`): having stepped aside
    once, it was cleared again the moment it came back within 0.3 m of its goal, before its controller
    said "reached" (0.1 m), so it never arrived. Now it is cleared again only once parked there for
    ``PARKED_S``."""
    from planning.traffic.lanes import ARRIVED_M, PARKED_S

    co = Coordinator(grid_from_rects(14, 7, 0.05, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4.55],
                                                         [4, 5.45, 10, 7]]), R)
    co.jams = None
    co.set_goal("a", [[2.0, SOUTH], [12.0, SOUTH]], t=0.0, max_speed=0.5)
    east = co.crossings("a")[0].mouth_out
    m = co.pm.mouth_centre(east)
    goal = m + np.array([0.4, 0.0])                # p's goal is in the lane in front of the east mouth
    co.set_goal("p", [goal + [0.8, 0.0], goal], t=0.0, max_speed=0.5)
    co.update(1.0, {"a": np.array([6.0, SOUTH]), "p": goal})       # a inside, leaving by that mouth
    co.update(1.5 + PARKED_S, {"a": np.array([6.0, SOUTH]), "p": goal})   # parked there `PARKED_S`
    assert co.intrusions.backing_out("p")
    end = co._robots["p"].path[-1]
    co.update(20.0, {"a": np.array([12.0, SOUTH]), "p": end})      # a is out: p goes back to its goal
    assert not co.intrusions.backing_out("p") and np.allclose(co.route("p")[-1], goal)
    co.set_goal("c", [[2.0, SOUTH], [12.5, SOUTH]], t=21.0, max_speed=0.5)   # the next one through
    near = goal + np.array([0.2, 0.0])             # p arriving, within ARRIVED_M, c inside
    assert np.hypot(*(near - goal)) <= ARRIVED_M
    t = 22.0
    while t < 22.0 + PARKED_S - 0.25:
        co.update(t, {"a": np.array([12.0, SOUTH]), "c": np.array([6.0, SOUTH]), "p": near})
        assert not co.intrusions.backing_out("p"), t          # it may arrive
        t += 0.5
    co.update(22.0 + PARKED_S + 0.5, {"a": np.array([12.0, SOUTH]), "c": np.array([6.0, SOUTH]), "p": near})
    assert co.intrusions.backing_out("p")                     # parked there: it steps aside again
