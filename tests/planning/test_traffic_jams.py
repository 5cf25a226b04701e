"""Crowd jams on open floor (issue 10, `planning.traffic.jams`): PIBT's rule lifted to the controller.

Unit tests drive a `Coordinator` with positions only (no controller): who is jammed, who steps aside,
where to, and when it goes back. The lifelong test runs the fleet the way users run it: random tasks,
two-way aisles, moving obstacles walking the aisles (simulated time, `bench.traffic.lifelong_run`).
"""

from __future__ import annotations

import numpy as np
import pytest

from planning.scenario import grid_from_rects
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, _dist_to_polyline, route_left

R = 0.25


def _open_floor(w: float = 12.0, h: float = 8.0):
    t = 0.2
    return grid_from_rects(w, h, 0.05, rects=[[0, 0, w, t], [0, h - t, w, h], [0, 0, t, h], [w - t, 0, w, h]])


def _feed(co: Coordinator, pos: dict, t0: float, t1: float, dt: float = 0.5) -> list:
    out, t = [], t0
    while t <= t1 + 1e-9:
        out += co.update(t, pos)
        t += dt
    return out


def test_a_parked_robot_steps_aside_for_a_jammed_one_and_goes_back():
    g = _open_floor()
    co = Coordinator(g, R)
    co.set_goal("a", [[2.0, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    co.set_goal("p", [[3.0, 4.0], [3.0, 4.0]], t=0.0, max_speed=0.5)     # parked at its goal, in a's way
    pos = {"a": np.array([2.45, 4.0]), "p": np.array([3.0, 4.0])}
    jp = JamParams()
    early = _feed(co, pos, 0.0, jp.jam_time - 1.0)
    assert early == []                                  # not jammed yet
    ch = _feed(co, pos, jp.jam_time - 0.5, jp.jam_time + 0.5)
    assert [c.robot for c in ch] == ["p"] and ch[0].hold
    pocket = ch[0].path[-1]
    assert co.holding("p") and co.jams.aside("p") == "a"
    band = np.array([[2.45, 4.0], [4.45, 4.0]])
    assert _dist_to_polyline(pocket[None], band)[0] >= 2 * R + jp.gap   # out of a's way
    assert g.distance_field()[tuple(g.world_to_cells(pocket[None])[0][::-1])] > R + jp.wall_clearance
    assert np.hypot(*(pocket - pos["a"])) >= np.hypot(*(pos["p"] - pos["a"]))   # not towards a
    # p reaches its pocket, a drives by: p gets its route back to its goal
    pos = {"a": np.array([6.0, 4.0]), "p": pocket}
    back = _feed(co, pos, jp.jam_time + 1.0, jp.jam_time + 2.0)
    assert [c.robot for c in back] == ["p"] and not back[0].hold
    assert np.allclose(back[0].path[-1], [3.0, 4.0]) and not co.holding("p")


def test_the_longer_jammed_robot_has_priority_and_nobody_else_moves():
    """Two robots nose to nose: the one jammed longer keeps its way, the other steps aside (PIBT)."""
    co = Coordinator(_open_floor(), R)
    co.set_goal("a", [[4.0, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    _feed(co, {"a": np.array([4.0, 4.0])}, 0.0, 2.0)     # a has stood still 2 s longer
    co.set_goal("b", [[4.6, 4.0], [1.0, 4.0]], t=2.0, max_speed=0.5)
    pos = {"a": np.array([4.0, 4.0]), "b": np.array([4.6, 4.0])}
    ch = _feed(co, pos, 2.5, 9.0)
    assert [c.robot for c in ch] == ["b"], ch            # b, jammed for less time, makes room
    assert co.jams.aside("b") == "a" and co.jams.aside("a") is None


def test_robots_queued_for_a_passage_are_never_sent_to_a_pocket():
    """A robot holding at a passage's wait point is the turn table's, not the jam rule's, even when it
    blocks a jammed robot."""
    g = grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])
    co = Coordinator(g, R)
    co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[12.0, 2.0], [2.0, 2.0]], t=0.0, max_speed=0.5)
    assert b.hold and co.waiting("b")
    slot = np.asarray(b.path[-1])
    co.set_goal("c", [slot + [0.8, 0.0], slot - [0.3, 0.0]], t=0.0, max_speed=0.5)   # b is in c's way
    pos = {"a": np.array([3.0, 2.0]), "b": slot, "c": slot + [0.8, 0.0]}
    ch = _feed(co, pos, 0.0, 9.0)          # c is jammed from 6 s on; the turn repair starts at 10 s
    assert "b" not in [c.robot for c in ch] and co.jams.aside("b") is None and co.waiting("b")
    co.jams._aside.clear()
    assert not co.jams._movable("b")


def test_a_jammed_robot_nobody_blocks_gets_its_route_again():
    co = Coordinator(_open_floor(), R)
    co.set_goal("a", [[2.0, 4.0], [10.0, 4.0]], t=0.0, max_speed=0.5)
    pos = {"a": np.array([5.0, 6.5])}                      # pushed off its route, standing still
    ch = _feed(co, pos, 0.0, 7.0)
    assert [c.robot for c in ch] == ["a"] and not ch[0].hold
    assert np.allclose(ch[0].path[0], pos["a"], atol=0.1) and np.allclose(ch[0].path[-1], [10.0, 4.0])
    assert co.jams.restarts == 1


def test_a_robot_pushed_back_by_an_oncoming_one_is_jammed_and_the_pusher_steps_aside():
    """Cut from `lifelong_run(lifelong_world("warehouse"), 60, 1800, True, 1)`: r000, given a goal back
    west, met r005 driving east in the same aisle; its controller backed away ahead of r005 for 15 s (5.6
    m, 35 s without progress) until r005 parked. Moving, it never counted as jammed (progress was "moved
    1 m"), and r005, moving, never as a blocker. Now progress is along the route (or straight to the
    goal): the pushed robot is jammed after ``jam_time`` and the robot driving at it steps aside."""
    co = Coordinator(_open_floor(16.0), R)
    co.set_goal("a", [[4.0, 4.0], [1.0, 4.0]], t=0.0, max_speed=0.5)      # a wants to go west
    co.set_goal("b", [[3.4, 4.0], [14.0, 4.0]], t=0.0, max_speed=0.5)     # b drives east, into a
    jp = JamParams()
    ch, t = [], 0.0
    while not ch and t <= jp.jam_time + 2.0:
        pos = {"b": np.array([3.4 + 0.5 * t, 4.0]), "a": np.array([4.0 + 0.5 * t, 4.0])}  # a pushed east
        ch = co.update(t, pos)
        t += 0.5
    assert [c.robot for c in ch] == ["b"] and ch[0].hold, ch
    assert t - 0.5 >= jp.jam_time                       # not before a is jammed
    assert co.jams.aside("b") == "a" and co.jams.aside("a") is None
    pocket = ch[0].path[-1]
    band = np.array([pos["a"], pos["a"] - [2.0, 0.0]])  # a's way west
    assert _dist_to_polyline(pocket[None], band)[0] >= 2 * R + jp.gap


def test_a_granted_robot_jammed_beside_the_far_mouth_is_replanned_and_frees_the_passage():
    """Cut from `lifelong_run(lifelong_world("narrow"), 60, 1800, True, 1)`: r011, granted aisle 38 and
    holding for aisle 36 beyond it, was pushed off the entry mouth, drove round the rack to the exit mouth
    and stood there (its route still ran through the aisle): 34 s without progress, the run's only
    stall. Its path ends at a wait point, and the jam rule skipped every such robot as queued; now only
    robots that wait (queued, in a pocket, backing out) are skipped, so it is re-planned from where it
    stands and its route no longer crosses the aisle (the grant is freed)."""
    w, h, t = 30.0, 10.0, 0.2
    g = grid_from_rects(w, h, 0.05, rects=[[0, 0, w, t], [0, h - t, w, h], [0, 0, t, h], [w - t, 0, w, h],
                                           [8, 2, 12, 4.55], [8, 5.45, 12, 8],        # corridor 1
                                           [18, 2, 22, 4.55], [18, 5.45, 22, 8]])     # corridor 2
    co = Coordinator(g, R)
    first, second = co.passages
    ch = co.set_goal("a", [[6.0, 5.0], [28.0, 5.0]], t=0.0, max_speed=0.5)
    assert ch.hold and "a" in co.holders(first) and not co.waiting("a")   # granted 1, held before 2
    pos = {"a": np.array([12.5, 6.1])}            # beside corridor 1's exit, never went through it
    jp = JamParams()
    early = _feed(co, pos, 0.5, jp.jam_time - 0.5)
    assert early == [] and "a" in co.holders(first)
    ch = _feed(co, pos, jp.jam_time, jp.jam_time + 1.0)
    assert [c.robot for c in ch] == ["a"] and co.jams.restarts == 1
    assert np.allclose(ch[0].path[0], pos["a"], atol=0.1)
    assert co.holders(first) == {} and [c.passage for c in co.crossings("a")] == [second]


def test_robots_waiting_for_a_turn_are_never_jammed():
    """The other side of the rule above: a robot queued at a wait point stands still by design."""
    g = grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])
    co = Coordinator(g, R)
    co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[12.0, 2.0], [2.0, 2.0]], t=0.0, max_speed=0.5)
    assert co.waiting("b")
    out = _feed(co, {"a": np.array([5.0, 2.0]), "b": np.asarray(b.path[-1])}, 0.0, 9.0)
    assert "b" not in [c.robot for c in out] and co.jams.restarts == 0 and co.waiting("b")


def test_route_left_is_measured_along_the_route():
    route = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    assert route_left(route, np.array([1.0, 0.5])) == pytest.approx(6.0)
    assert route_left(route, np.array([5.0, 2.0])) == pytest.approx(1.0)
    assert route_left(route[:1], np.array([3.0, 4.0])) == pytest.approx(5.0)
    assert route_left(np.zeros((0, 2)), np.zeros(2)) == np.inf


@pytest.mark.parametrize("obstacles", [2])
def test_lifelong_two_way_aisles_with_moving_obstacles_keep_flowing(obstacles):
    """16 robots, random tasks, a 24 x 14 m warehouse with two-way 2.5 m aisles, obstacles walking the
    cross aisles: tasks keep being completed, no contact of any kind, nobody starved or stuck."""
    from bench.traffic import lifelong_obstacles, lifelong_run
    from planning.warehouse import generate_warehouse

    w = generate_warehouse(2, width=24, height=14, cross_aisles=1, min_block=3.0)
    obs = lifelong_obstacles(w.lanes, obstacles)
    row = lifelong_run(w.grid, 16, 150.0, True, seed=2, obstacles=obs)
    assert row["robot_contacts"] == 0 and row["wall_contacts"] == 0, row
    assert row["obstacle_contacts"] == 0 and row["obstacle_contacts_unavoidable"] == 0, row
    # no robot starved: nobody goes 60 s without progress outside a queue (30 s stalls remain where a
    # robot meets an obstacle head-on in an aisle and the controller flees ahead of it:
    # docs/traffic-rounds.md)
    assert all(s["stuck_s"] < 60.0 for s in row["stuck_at"]), row["stuck_at"]
    assert row["min_tasks"] >= 2, row
    assert row["tasks"] >= 30, row
    assert max(row["task_gaps_s"]) < 30.0, row           # tasks keep being completed
