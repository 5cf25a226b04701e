"""Crowds on the open floor cost time in routing (`planning.traffic.routing.CrowdField`): of two equally
long ways round a block, a robot takes the one without a crowd, a small crowd is not worth a detour (the
hysteresis gain), and no crowd weight means the planner's route is kept."""

from __future__ import annotations

import numpy as np
import pytest

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator, TrafficParams, passage_map
from planning.traffic.routing import CrowdField, Router

R = 0.25
V = 0.5 * 0.8       # the coordinator's nominal speed for robots of 0.5 m/s
START, GOAL = (3.0, 6.0), (17.0, 6.0)
NORTH = [[3.0, 6.0], [5.5, 10.5], [14.5, 10.5], [17.0, 6.0]]     # round the block, the two ways
SOUTH = [[3.0, 6.0], [5.5, 1.5], [14.5, 1.5], [17.0, 6.0]]


def block_room():
    """A 28 x 12 m room with a block (x 6-14, y 3-9) in the middle: two 3 m wide ways round it, north and
    south, of the same length from (3, 6) to (17, 6); a 0.9 m corridor at y = 6 from x = 20 to 24 gives
    the map a passage (so the coordinator has a router)."""
    return grid_from_rects(28, 12, 0.1, rects=[[6, 3, 14, 9], [20, 0, 24, 5.55], [20, 6.45, 24, 12]])


def crowd(y: float, n: int = 8) -> dict[str, np.ndarray]:
    """``n`` robots standing in the way centred at height ``y`` [m], x from 7.5 to 12.5 m, in two rows
    0.75 m either side of it (from wall to block: no way past them without crossing the crowd)."""
    return {f"c{k}": np.array([x, y + (0.75 if k % 2 else -0.75) * (n > 1)])
            for k, x in enumerate(np.linspace(7.5, 12.5, n))}


def side(path: np.ndarray) -> str:
    """Which way round the block a path goes."""
    inner = np.asarray(path)[1:-1]
    assert len(inner), "a path round the block has corners"
    return "north" if inner[:, 1].mean() > 6.0 else "south"


def coordinator(weight: float) -> Coordinator:
    co = Coordinator(block_room(), R, TrafficParams(crowd_weight=weight))
    assert co.passages, "the corridor is a passage"
    return co


def stand(co: Coordinator, people: dict[str, np.ndarray]) -> None:
    """Register the crowd's robots at their places (goal reached) and show the coordinator where they are."""
    for rid, p in people.items():
        co.set_goal(rid, [p, p], t=0.0, max_speed=0.5)
    co.update(0.0, people)


# --------------------------------------------------------------------------- the field and the router


def test_the_field_is_a_density_on_the_open_floor_only():
    """The factor is w x robots per m^2 of free floor around a cell: 0 far from the robots and in narrow
    cells, larger where more of them stand, and rebuilt no more often than its period."""
    pm = passage_map(block_room(), R, margin=0.1)
    f = CrowdField(pm, weight=2.0, period=1.0)
    assert f.update(0.0, crowd(10.5, 4))
    g = pm.grid
    at = lambda x, y: f.factor[g.world_to_cell(x, y)[::-1]]   # noqa: E731 - (i, j) -> [j, i]
    assert at(10.0, 10.5) == pytest.approx(2.0 * 2 / 6.25)   # w x 2 robots in its 2.5 m square of floor
    assert at(10.0, 1.5) == 0.0 and at(3.0, 6.0) == 0.0
    assert at(22.0, 6.0) == 0.0                 # the corridor is narrow: its waits, no crowd term
    low = at(10.0, 10.5)
    assert not f.update(0.5, crowd(10.5, 8))    # within the period: kept
    assert f.update(1.0, crowd(10.5, 8)) and at(10.0, 10.5) > low
    before = f.factor.copy()
    poses = {k: np.array([*p, 0.5]) for k, p in crowd(10.5, 8).items()}     # (x, y, heading): the same
    assert f.update(2.0, poses)
    np.testing.assert_array_equal(f.factor, before)
    assert f.update(3.0, {}) and not f.factor.any()                            # nobody: no crowd
    with pytest.raises(ValueError, match="crowd weight"):
        CrowdField(pm, weight=0.0)
    with pytest.raises(ValueError, match="odd"):
        CrowdField(pm, window=4)


def test_of_two_equal_ways_the_router_takes_the_one_without_a_crowd():
    """The fastest route under crowd costs goes round the crowded side, whichever it is; its expected time
    counts the crowd (no crowd: the plain driving time, the same both ways)."""
    pm = passage_map(block_room(), R, margin=0.1)
    router = Router(pm)
    fa = np.zeros(router.n_mouths)
    plain = router.route(np.array(START), np.array(GOAL), fa, V)
    assert plain is not None
    for crowded, free in (("north", "south"), ("south", "north")):
        f = CrowdField(pm)
        f.update(0.0, crowd(10.5 if crowded == "north" else 1.5))
        r = router.route(np.array(START), np.array(GOAL), fa, V, crowd=f.factor)
        assert r is not None and side(r.waypoints) == free
        assert r.time_s == pytest.approx(plain.time_s, rel=0.05)     # the free way costs its driving
    with pytest.raises(ValueError, match="grid's shape"):
        router.route(np.array(START), np.array(GOAL), fa, V, crowd=np.zeros((3, 3)))


# --------------------------------------------------------------------------- the coordinator


def test_a_new_goal_through_a_crowd_takes_the_equal_way_round_it():
    """A robot given a route (from the planner) through the crowded way gets the other, equally long one;
    without the crowd term (weight 0) it keeps the planner's route."""
    for weight, expect in ((2.0, "south"), (0.0, "north")):
        co = coordinator(weight)
        stand(co, crowd(10.5))
        ch = co.set_goal("a", NORTH, t=0.1, max_speed=0.5)
        assert side(ch.path) == expect, weight
        assert side(co.route("a")) == expect
        assert co.reroutes == (1 if weight else 0)


def test_a_small_crowd_is_not_worth_a_detour():
    """One robot standing in the way adds less than the hysteresis gain (``reroute_gain``): the route is
    kept, even though the other way is as long (no flapping between equal ways)."""
    co = coordinator(2.0)
    stand(co, crowd(10.5, 1))
    ch = co.set_goal("a", NORTH, t=0.1, max_speed=0.5)
    assert side(ch.path) == "north" and co.reroutes == 0


def test_the_periodic_look_moves_a_robot_off_a_way_a_crowd_has_filled():
    """A robot whose route (through the corridor, a passage ahead) goes round the north side while that
    side is empty keeps it; once a crowd stands there, its next periodic look (``reroute_period``) sends
    it round the south side."""
    co = coordinator(2.0)
    route = [*NORTH[:-1], [17.0, 6.0], [26.0, 6.0]]
    ch = co.set_goal("a", route, t=0.0, max_speed=0.5)
    assert side(ch.path[:4]) == "north" and co.crossings("a")        # nobody there yet
    people = crowd(10.5)
    stand(co, people)
    moved = None
    for k in range(1, 40):                     # 0.1 s updates, the robot at its start
        for c in co.update(0.1 * k, {**people, "a": np.array(START)}):
            if c.robot == "a":
                moved = c
    assert moved is not None
    assert side(co.route("a")[:-1]) == "south" and co.reroutes == 1
