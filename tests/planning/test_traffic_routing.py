"""Congestion-aware routing and the turn rules of fleet traffic (`planning.traffic.routing`,
`planning.traffic.coordinator`): a robot takes another passage when the wait is longer than the detour,
and not otherwise; routes are repaired as queues change; convoys follow through for a bounded window and
the other side is never starved; robots inside a passage without a grant block it."""

from __future__ import annotations

import numpy as np
import pytest

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator, TrafficParams, passage_map
from planning.traffic.passages import point_at
from planning.traffic.routing import CLOSED_S, Router, route_time

R = 0.25
V = 0.5 * 0.8       # the coordinator's nominal speed for robots of 0.5 m/s


def two_corridors():
    """Two 4 m rooms (x < 4, x > 10) joined by two 6 m corridors 0.9 m wide, at y = 2.0 and y = 5.0."""
    return grid_from_rects(14, 7, 0.05, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4.55], [4, 5.45, 10, 7]])


def lower(x0: float, x1: float, y: float = 2.0) -> list[list[float]]:
    """A route through the lower corridor from x0 to x1 (either way)."""
    a, b = (3.5, 10.5) if x0 < x1 else (10.5, 3.5)
    return [[x0, y], [a, 2.0], [b, 2.0], [x1, y]]


def passage_at(co: Coordinator, x: float, y: float) -> int:
    return int(co.pm.cell_label(np.array([[x, y]]))[0])


# --------------------------------------------------------------------------- the router


def test_router_limit_cuts_a_search_only_when_the_route_would_be_slower():
    """``limit``: the same route when it is within the limit; None when the fastest is slower (the search
    stops early); with a mouth closed for good the limit is not applied (the bare radius may answer)."""
    pm = passage_map(two_corridors(), R)
    ro = Router(pm)
    s, g = np.array([2.0, 2.0]), np.array([12.0, 2.0])
    busy = np.zeros(ro.n_mouths)
    busy[pm.mouth_at([3.9, 2.0])] = 60.0
    full = ro.route(s, g, busy, V)
    assert full is not None
    same = ro.route(s, g, busy, V, limit=full.time_s + 0.01)
    assert same is not None and same.time_s == full.time_s
    assert np.array_equal(same.waypoints, full.waypoints)
    assert ro.route(s, g, busy, V, limit=full.time_s - 0.5) is None
    closed = np.full(ro.n_mouths, CLOSED_S)
    assert ro.route(s, g, closed, V, limit=1.0) is None       # no route at all, limit or not




def test_router_takes_the_shortest_way_when_free_and_goes_round_a_closed_passage():
    pm = passage_map(two_corridors(), R)
    assert len(pm.passages) == 2
    ro = Router(pm)
    free = np.zeros(ro.n_mouths)
    r = ro.route(np.array([2.0, 2.0]), np.array([12.0, 2.0]), free, V)
    assert r is not None and r.time_s == pytest.approx(10.0 / V, rel=0.05)
    lower_p = int(pm.cell_label(np.array([[7.0, 2.0]]))[0])
    assert [c.passage for c in pm.crossings(r.waypoints)[0]] == [lower_p]
    # the lower corridor's west mouth is busy for 60 s: the upper one (3.3 m longer, 8 s) is quicker
    busy = free.copy()
    busy[pm.mouth_at([3.9, 2.0])] = 60.0
    r2 = ro.route(np.array([2.0, 2.0]), np.array([12.0, 2.0]), busy, V)
    upper_p = int(pm.cell_label(np.array([[7.0, 5.0]]))[0])
    assert [c.passage for c in pm.crossings(r2.waypoints)[0]] == [upper_p]
    assert r.time_s < r2.time_s < r.time_s + 12.0
    # both closed for good: no route at all (the rooms are joined only by the corridors)
    closed = np.full(ro.n_mouths, CLOSED_S)
    assert ro.route(np.array([2.0, 2.0]), np.array([12.0, 2.0]), closed, V) is None
    # a short wait is waited out: free 5 s after the robot could be at the mouth (about 1.5-1.9 m away),
    # so 3-5 s of waiting there beats the 8 s detour, and the time counts the wait
    short = free.copy()
    short[pm.mouth_at([3.9, 2.0])] = 1.5 / V + 5.0
    r3 = ro.route(np.array([2.0, 2.0]), np.array([12.0, 2.0]), short, V)
    assert [c.passage for c in pm.crossings(r3.waypoints)[0]] == [lower_p]
    assert r.time_s + 3.0 < r3.time_s < r.time_s + 5.0


def test_route_time_adds_the_waits_at_the_mouths_ahead():
    pm = passage_map(two_corridors(), R)
    wp = np.array(lower(2.0, 12.0))
    cr, cum = pm.crossings(wp)
    fa = np.zeros(max(pm.mouth_passage) + 1)
    assert route_time(cr, 0.0, cum[-1], fa, V) == pytest.approx(cum[-1] / V)
    fa[cr[0].mouth_in] = 30.0
    assert route_time(cr, 0.0, cum[-1], fa, V) == pytest.approx(30.0 + (cum[-1] - cr[0].s_in) / V)
    assert route_time(cr, cr[0].s_in + 0.5, cum[-1], fa, V) == pytest.approx((cum[-1] - cr[0].s_in - 0.5) / V)


# --------------------------------------------------------------------------- rerouting in the coordinator


def test_a_robot_facing_a_long_wait_takes_the_other_corridor():
    co = Coordinator(two_corridors(), R)
    a = co.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)          # enters the lower corridor
    assert not a.hold
    co.set_goal("b", lower(12.5, 1.5), t=0.0, max_speed=0.5)              # would wait ~17 s for a
    upper_p = passage_at(co, 7.0, 5.0)
    assert co.reroutes == 1 and [c.passage for c in co.crossings("b")] == [upper_p]
    assert not co.waiting("b")                     # not queued: the upper mouth is still 3.9 m away
    ch = co.update(1.0, {"a": np.array([3.0, 2.0]), "b": np.array([11.0, 4.0])})
    assert "b" in co.holders(upper_p) and [c.robot for c in ch] == ["b"] and not ch[0].hold


def test_a_short_wait_is_waited_out_rather_than_driven_round():
    co = Coordinator(two_corridors(), R)
    co.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)
    co.update(1.0, {"a": np.array([9.0, 2.0])})                          # a is nearly through
    b = co.set_goal("b", lower(12.5, 1.5), t=1.0, max_speed=0.5)
    assert b.hold and co.reroutes == 0 and co.waiting_for("b") == "a"
    assert [c.passage for c in co.crossings("b")] == [passage_at(co, 7.0, 2.0)]


def test_routes_are_repaired_as_queues_change():
    co = Coordinator(two_corridors(), R, TrafficParams(reroute_period=2.0))
    co.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)                             # lower, eastward
    co.set_goal("c", [[1.5, 5.0], [3.5, 5.0], [10.5, 5.0], [12.5, 5.0]], t=0.0, max_speed=0.5)  # upper
    b = co.set_goal("b", lower(12.5, 1.5), t=0.0, max_speed=0.5)
    assert b.hold and co.reroutes == 0          # both corridors busy the other way: b queues
    lower_p, upper_p = passage_at(co, 7.0, 2.0), passage_at(co, 7.0, 5.0)
    assert [c.passage for c in co.crossings("b")] == [lower_p]
    # c is through the upper corridor at once (a shortcut in time), a is still at the start of the lower
    pos = {"a": np.array([3.0, 2.0]), "c": np.array([12.0, 5.0]), "b": np.array([11.0, 1.3])}
    co.update(1.0, pos)
    co.update(1.5, {**pos, "c": np.array([13.0, 5.0])})
    assert co.holders(upper_p) == {}
    co.update(2.5, {**pos, "c": np.array([13.0, 5.0])})
    assert co.reroutes == 1 and [c.passage for c in co.crossings("b")] == [upper_p]
    assert not co.waiting("b")


def test_no_passage_no_router():
    co = Coordinator(grid_from_rects(10, 10, 0.1), R)
    assert co.router is None
    ch = co.set_goal("r", [[1.0, 1.0], [9.0, 9.0]], t=0.0, max_speed=0.5)
    assert not ch.hold and co.update(5.0, {"r": np.array([5.0, 5.0])}) == [] and co.reroutes == 0


# --------------------------------------------------------------------------- turns


def corridor():
    return grid_from_rects(14, 4, 0.05, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])


def test_convoy_follows_through_within_the_window_then_the_other_side_goes():
    co = Coordinator(corridor(), R, TrafficParams(follow_window=3.0, reroute=False))
    co.set_goal("a0", lower(1.5, 12.5), t=0.0, max_speed=0.5)
    co.set_goal("b", lower(12.5, 1.5), t=0.0, max_speed=0.5)                  # waits for a0
    a1 = co.set_goal("a1", lower(1.5, 12.5, y=1.6), t=2.0, max_speed=0.5)      # within 3 s: joins a0
    a2 = co.set_goal("a2", lower(1.5, 12.5, y=2.4), t=3.5, max_speed=0.5)      # after: waits behind b
    assert not a1.hold and a2.hold and co.waiting("b")
    assert co.waiting_for("a2") in {"a0", "a1", "b"}


def test_no_starvation_with_an_endless_stream_the_other_way():
    """East robots ask every second for a minute; one west robot waits. The west robot gets its turn
    once the robots admitted in the follow window are through: within window + (grant distance +
    corridor + clear distance) / speed, whatever the stream does."""
    window = 3.0
    p = TrafficParams(follow_window=window, reroute=False)
    co = Coordinator(corridor(), R, p)
    v, dt = 0.5, 0.25
    s_of: dict[str, float] = {}
    t, k, t_west = 0.0, 0, None
    w_asked = None
    while t < 90.0:
        if t == 5.0:                                   # the west robot comes when the stream flows
            co.set_goal("w", lower(12.5, 1.5), t=t, max_speed=v)
            s_of["w"] = 0.0
        if k < 60 and t >= k * 1.0:
            rid = f"e{k}"
            co.set_goal(rid, lower(1.5, 12.5), t=t, max_speed=v)
            s_of[rid], k = 0.0, k + 1
        pos = {}
        for rid in list(s_of):
            route = co.route(rid)
            cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])
            cr = co.crossings(rid)
            # robots drive to the mouth and stop 0.6 m before it unless they hold the passage
            held = not cr or rid in co.holders(cr[0].passage)
            stop = cum[-1] if held else max(cr[0].s_in - 0.6, 0.0)
            s_of[rid] = min(s_of[rid] + v * dt, stop, cum[-1])
            pos[rid] = point_at(route, cum, [s_of[rid]])[0]
        co.update(t, pos)
        if w_asked is None and co.waiting("w"):
            w_asked = t
        if "w" in co.holders(co.passages[0]):
            t_west = t
            break
        t += dt
    assert w_asked is not None and t_west is not None
    bound = window + (p.grant_distance + 7.0 + co.clear_distance) / v + 2.0   # 26.2 s; unbounded: 72 s
    assert t_west - w_asked < bound, (t_west, w_asked, bound)


def test_a_robot_inside_a_passage_without_a_grant_blocks_it():
    co = Coordinator(corridor(), R, TrafficParams(reroute=False))
    co.set_goal("x", [[11.0, 3.0], [12.0, 3.0]], t=0.0, max_speed=0.5)       # no passage on its route
    co.update(0.5, {"x": np.array([7.0, 2.0])})                               # but it is in the corridor
    b = co.set_goal("b", lower(1.5, 12.5), t=1.0, max_speed=0.5)
    assert b.hold and co.waiting_for("b") == "x"
    co.update(2.0, {"x": np.array([11.5, 3.0]), "b": np.array([2.0, 2.0])})    # out again: b goes
    assert not co.holding("b")


def test_a_hold_path_is_never_replanned_through_a_passage_it_does_not_hold():
    co = Coordinator(two_corridors(), R, TrafficParams(reroute=False))
    co.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)
    co.set_goal("b", lower(12.5, 1.5), t=0.0, max_speed=0.5)
    assert co.holding("b")
    # the controller, stuck, replans b's way to its wait point through the upper corridor: refused
    ch = co.on_replan("b", [[11.0, 2.5], [10.5, 5.0], [3.5, 5.0], [3.0, 2.5]], t=1.0)
    assert ch is not None and ch.hold and not co.pm.crossings(ch.path)[0]
    # a replan that stays in the room is kept
    assert co.on_replan("b", [[11.0, 2.5], [11.2, 1.0]], t=1.5) is None


def test_a_robot_asking_from_inside_a_passage_does_not_wait_for_itself():
    """Found with walkers (narrow map, 30 min): r035, inside an aisle without a turn, asked for that aisle
    and waited 229 s for itself, its own intrusion counting as a robot going every way (`TurnTable._held`)."""
    co = Coordinator(corridor(), R, TrafficParams(reroute=False))
    co.jams = None
    co.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)
    x = co.set_goal("x", lower(12.5, 1.5), t=0.0, max_speed=0.5)
    p = co.passages[0]
    assert x.hold and co.waiting_for("x") == "a" and "x" in co._requests[p]
    co.remove("a")
    co._intruders["x"] = p          # x was pushed into the corridor while it waited for its turn
    co._serve(1.0)
    assert "x" in co.holders(p) and not co.waiting_for("x")
    # another robot's intrusion still blocks it
    co2 = Coordinator(corridor(), R, TrafficParams(reroute=False))
    co2.jams = None
    co2.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)
    co2.set_goal("x", lower(12.5, 1.5), t=0.0, max_speed=0.5)
    co2.remove("a")
    co2._intruders["y"] = p
    co2._serve(1.0)
    assert "x" not in co2.holders(p)


@pytest.mark.parametrize("relook", [True, False])
def test_a_robot_that_kept_its_route_looks_again_only_once_its_delay_grew(relook):
    """b queues for the lower corridor behind a while c holds the upper one: its look at the new goal
    searches and keeps the route; with ``relook_on_delay`` a periodic look searches again only when the
    delay on its route grew: at 2 s (the crowd field's first rebuild adds the crowd round b), not at 4 s
    (a got on: a shorter wait, the same crowd), at 6 s (a pushed back west: a longer wait); without it,
    every period."""
    co = Coordinator(two_corridors(), R, TrafficParams(reroute_period=2.0, relook_on_delay=relook))
    searches = []
    route = co.router.route
    co.router.route = lambda *a, **k: searches.append(a[3]) or route(*a, **k)
    co.set_goal("a", lower(1.5, 12.5), t=0.0, max_speed=0.5)
    co.set_goal("c", [[1.5, 5.0], [3.5, 5.0], [10.5, 5.0], [12.5, 5.0]], t=0.0, max_speed=0.5)
    co.set_goal("b", lower(12.5, 1.5), t=0.0, max_speed=0.5)
    assert co.waiting("b") and len(searches) == 1 and co.reroutes == 0
    pos = {"a": np.array([1.5, 2.0]), "c": np.array([1.5, 5.0]), "b": np.array([12.5, 2.0])}
    for t, xa in ((2.0, 2.0), (4.0, 2.5), (6.0, 1.6)):      # a on its way, then pushed back west
        co.update(t, {**pos, "a": np.array([xa, 2.0])})
    assert co.reroutes == 0 and [c.passage for c in co.crossings("b")] == [passage_at(co, 7.0, 2.0)]
    assert len(searches) == (3 if relook else 4)
