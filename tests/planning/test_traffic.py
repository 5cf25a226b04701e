"""Unit tests of fleet traffic coordination (`planning.traffic`): passage detection, conflict detection
and turn-taking, and the plan repairs (late grant, pushed off the route, controller replan, new goal)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planning.maps import load_map
from planning.scenario import grid_from_rects
from planning.traffic import Coordinator, TrafficParams, passage_map
from planning.traffic.instances import corridor_swap, doors_crossing, ring_far_side

ROOT = Path(__file__).resolve().parents[2]
R = 0.25


def corridor(width: float = 0.9):
    """Two 4 m rooms joined by a 6 m corridor of ``width`` along y = 2 (x 4-10 m)."""
    lo, hi = 2.0 - width / 2, 2.0 + width / 2
    return grid_from_rects(14, 4, 0.05, rects=[[4, 0, 10, lo], [4, hi, 10, 4]])


def west_east(co: Coordinator, rid: str, y: float = 2.0, t: float = 0.0, x0: float = 1.5, x1: float = 12.5):
    return co.set_goal(rid, [[x0, y], [3.5, 2.0], [10.5, 2.0], [x1, y]], t=t, max_speed=0.5)


# --------------------------------------------------------------------------- passages


@pytest.mark.parametrize("width, narrow", [(0.9, True), (1.05, True), (1.2, False), (2.5, False)])
def test_a_corridor_is_a_passage_only_when_two_robots_cannot_pass(width, narrow):
    # two robots of 0.25 m need 2 x 0.5 m + 0.1 m margin = 1.1 m
    pm = passage_map(corridor(width), R)
    assert (len(pm.passages) == 1) is narrow
    if narrow:
        assert sorted(pm.mouth_passage.values()) == [pm.passages[0]] * 2
        lab = pm.cell_label(np.array([[7.0, 2.0], [2.0, 2.0], [12.0, 2.0]]))
        assert lab.tolist() == [pm.passages[0], 0, 0]


def test_open_floor_and_bundled_warehouse_have_no_passages():
    assert passage_map(grid_from_rects(10, 10, 0.1), R).passages == []
    g = load_map(str(ROOT / "service" / "data" / "warehouse.yaml"))
    pm = passage_map(g, R)
    assert pm.passages == []          # its aisles are 2.5 m: robots pass each other
    co = Coordinator(g, R)
    route = np.array([[2.0, 2.0], [20.0, 2.0], [38.0, 22.0]])
    ch = co.set_goal("r", route, t=0.0, max_speed=0.5)
    assert not ch.hold and np.allclose(ch.path, route)    # the layer does nothing on an open floor
    assert co.update(1.0, {"r": np.array([3.0, 2.0])}) == []


def test_corner_pockets_are_not_passages():
    # a room with a thin wall stub: its inner corners are narrow pockets with one mouth, dropped
    g = grid_from_rects(8, 8, 0.05, rects=[[0, 0, 8, 0.2], [0, 7.8, 8, 8], [0, 0, 0.2, 8], [7.8, 0, 8, 8],
                                            [3.9, 0, 4.1, 3]])
    assert passage_map(g, R).passages == []


def test_crossings_of_routes_through_doors_and_ring():
    sc = doors_crossing()
    from planning.scenario import load_scenario

    g = load_scenario(sc).grid
    pm = passage_map(g, R)
    assert len(pm.passages) == 2
    cr, cum = pm.crossings(np.array([[3.0, 4.0], [17.0, 4.0]]))
    assert len(cr) == 1 and cr[0].mouth_in != cr[0].mouth_out
    assert 6.0 < cr[0].s_in < cr[0].s_out < 7.6 and cum[-1] == pytest.approx(14.0)   # the wall: x 9.8-10.2
    back, _ = pm.crossings(np.array([[17.0, 4.0], [3.0, 4.0]]))
    assert back[0].direction == cr[0].direction[::-1]
    ring = load_scenario(ring_far_side()).grid
    assert len(passage_map(ring, R).passages) == 4


def test_wait_slots_are_beside_the_mouth_and_off_the_axis():
    pm = passage_map(corridor(), R)
    for m in pm.mouth_passage:
        slots = pm.wait_slots(m)
        assert len(slots) >= 4
        assert (np.abs(slots[:, 1] - 2.0) >= 2 * R + 0.5).all()            # a free lane along the axis
        assert ((slots[:, 0] < 4.0) | (slots[:, 0] > 10.0)).all()           # outside the corridor
        d = np.hypot(*(slots[:, None] - slots[None]).transpose(2, 0, 1))
        assert (d[np.triu_indices(len(slots), 1)] > 2 * R).all()            # two robots fit in two slots


def test_shipped_traffic_scenarios_are_the_generated_ones():
    for name, fn in (("corridor", corridor_swap), ("doors", doors_crossing), ("ring", ring_far_side)):
        assert json.loads((ROOT / "scenarios" / f"traffic-{name}.json").read_text()) == fn()


# --------------------------------------------------------------------------- conflicts and turns


def test_opposite_robots_conflict_and_take_turns():
    co = Coordinator(corridor(), R)
    a = west_east(co, "a")
    b = co.set_goal("b", [[12.5, 2.0], [1.5, 2.0]], t=0.0, max_speed=0.5)
    assert not a.hold and b.hold
    assert co.waiting("b") and co.waiting_for("b") == "a" and not co.waiting("a")
    # b's controller path ends at a wait point beside the east mouth, off the axis, outside the corridor
    end = b.path[-1]
    assert end[0] > 10.0 and abs(end[1] - 2.0) >= 2 * R
    # a moves through; b is released only once a's centre is clear of the west... east mouth
    t = 0.0
    released = None
    for x in np.arange(1.5, 12.6, 0.25):
        t += 0.5
        ch = co.update(t, {"a": np.array([x, 2.0]), "b": end})
        if any(c.robot == "b" for c in ch):
            released = x
            break
    assert released is not None and released > 10.0 + co.clear_distance - 0.3
    assert not co.holding("b") and co.holders(co.passages[0]) == {"b": co.crossings("b")[0].direction}


def test_same_direction_robots_share_the_passage():
    co = Coordinator(corridor(), R)
    a = west_east(co, "a", y=1.5)
    b = west_east(co, "b", y=2.5)
    assert not a.hold and not b.hold
    assert set(co.holders(co.passages[0])) == {"a", "b"}


def test_far_robots_do_not_reserve_and_first_come_is_served_first():
    co = Coordinator(corridor(), R, TrafficParams(grant_distance=3.0))
    a = co.set_goal("a", [[0.5, 2.0], [13.5, 2.0]], t=0.0, max_speed=0.5)   # 3.5 m from the mouth: far
    assert a.hold and not co.waiting("a") and co.holders(co.passages[0]) == {}
    # b (the other way) asks first, a asks later: b goes first, a waits for b
    b = co.set_goal("b", [[12.0, 2.0], [1.0, 2.0]], t=1.0, max_speed=0.5)
    assert not b.hold
    co.update(2.0, {"a": np.array([1.5, 2.0]), "b": np.array([11.5, 2.0])})
    assert co.waiting("a") and co.waiting_for("a") == "b"


def test_no_starvation_a_stream_does_not_overtake_a_waiting_robot():
    co = Coordinator(corridor(), R)
    west_east(co, "a0")
    co.set_goal("b", [[12.5, 2.0], [1.5, 2.0]], t=0.0, max_speed=0.5)      # waits for a0
    later = west_east(co, "a1", t=1.0, y=1.6)                              # same way as a0, but later
    assert later.hold and co.waiting_for("a1") in {"a0", "b"}
    co.update(30.0, {"a0": np.array([12.5, 2.0]), "b": np.array([11.0, 1.3]), "a1": np.array([2.0, 1.6])})
    assert not co.holding("b") and co.holding("a1")                        # b's turn before a1's


def test_goal_inside_a_passage_holds_it_exclusively():
    co = Coordinator(corridor(), R)
    co.set_goal("a", [[2.0, 2.0], [7.0, 2.0]], t=0.0, max_speed=0.5)
    b = west_east(co, "b", y=1.5, t=0.1)
    assert b.hold                     # not a convoy: a stays inside
    assert co.crossings("a")[0].mouth_out == 0


# --------------------------------------------------------------------------- repairs


def test_late_grant_is_repaired_when_another_robot_waits():
    co = Coordinator(corridor(), R, TrafficParams(late_slack=5.0))
    a = west_east(co, "a", x0=1.8)
    assert not a.hold
    co.set_goal("b", [[12.5, 2.0], [1.5, 2.0]], t=0.0, max_speed=0.5)
    assert co.waiting_for("b") == "a"
    # a never moves (pushed back, blocked): after its expected entry plus the slack it loses its turn
    ch = co.update(3.0, {"a": np.array([1.8, 2.0]), "b": np.array([11.0, 1.3])})
    assert ch == [] and co.waiting_for("b") == "a"
    ch = co.update(20.0, {"a": np.array([1.8, 2.0]), "b": np.array([11.0, 1.3])})
    assert {c.robot for c in ch} == {"a", "b"} and co.holding("a") and not co.holding("b")
    assert co.waiting_for("a") == "b"


def test_pushed_off_route_gets_a_new_route_from_where_it_is():
    co = Coordinator(corridor(), R, TrafficParams(off_route=1.0))
    co.set_goal("a", [[1.0, 1.0], [12.5, 1.0]], t=0.0, max_speed=0.5)      # a straight line is not feasible
    co.set_goal("a", [[1.0, 2.0], [3.5, 2.0], [10.5, 2.0], [12.5, 2.0]], t=0.0, max_speed=0.5)
    ch = co.update(1.0, {"a": np.array([1.5, 3.4])})
    assert len(ch) == 1 and np.allclose(ch[0].path[0], [1.5, 3.4])
    assert np.allclose(co.route("a")[0], [1.5, 3.4]) and np.allclose(co.route("a")[-1], [12.5, 2.0])


def test_controller_replan_and_new_goal_replace_the_reservations():
    co = Coordinator(corridor(), R)
    west_east(co, "a")
    p = co.passages[0]
    assert "a" in co.holders(p)
    # a replan that still goes through the corridor the same way keeps the turn
    ch = co.on_replan("a", [[2.0, 1.8], [3.5, 2.0], [10.5, 2.0], [12.5, 2.0]], t=1.0)
    assert ch is not None and not ch.hold and "a" in co.holders(p)
    # a new goal in the same room frees the passage
    ch = co.set_goal("a", [[2.0, 1.8], [1.0, 3.0]], t=2.0, max_speed=0.5)
    assert not ch.hold and co.holders(p) == {} and co.crossings("a") == []
    co.remove("a")
    assert co.robots() == []


def test_timed_plan_has_increasing_times_and_a_wait():
    co = Coordinator(corridor(), R)
    west_east(co, "a")
    co.set_goal("b", [[12.5, 2.0], [1.5, 2.0]], t=0.0, max_speed=0.5)
    pa, pb = co.timed_plan("a", 0.0), co.timed_plan("b", 0.0)
    assert pa.shape[1] == 3 and (np.diff(pa[:, 2]) >= 0).all() and (np.diff(pb[:, 2]) >= 0).all()
    # b's plan stops at its cut point until a should be out: it arrives later than it would alone
    free = 11.0 / (0.5 * 0.8)
    assert pb[-1, 2] > free + 5.0 and pa[-1, 2] == pytest.approx(11.0 / 0.4, rel=0.05)
    assert co.timed_plan("nobody", 0.0).shape == (0, 3)
