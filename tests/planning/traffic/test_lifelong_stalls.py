"""The 30 s stalls of the 30-minute narrow-aisle lifelong runs (issue 10), each cut out as a scene.

Measured with `bench.traffic.lifelong_run(lifelong_world("narrow"), 60, 1800, True, seed)` (the bench
names each stalled robot, how long and from when; the simulator is deterministic, so each moment was
traced robot by robot). Here the same moments on two rooms joined by two parallel 0.9 m corridors,
driving the `Coordinator` with positions only (no controller), as the other traffic unit tests do.
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator
from planning.traffic.intrusions import BACKOUT_HOLD_S
from planning.traffic.lanes import PARKED_S

# two rooms (x < 4, x > 10) joined by two corridors 0.9 m wide: y in (1.55, 2.45) and (4.55, 5.45)
RECTS = [[4, 0, 10, 1.55], [4, 2.45, 10, 4.55], [4, 5.45, 10, 7]]
NORTH, SOUTH = 5.0, 2.0
R = 0.25


def _co() -> tuple[Coordinator, int, int]:
    co = Coordinator(grid_from_rects(14, 7, 0.05, rects=RECTS), R)
    co.jams = None
    south = int(co.pm.cell_label(np.array([[7.0, SOUTH]]))[0])
    north = int(co.pm.cell_label(np.array([[7.0, NORTH]]))[0])
    return co, south, north


def _length(wp) -> float:
    wp = np.asarray(wp, float)
    return float(np.hypot(*np.diff(wp, axis=0).T).sum())


def test_a_stuck_replan_back_through_the_aisle_and_round_another_is_refused():
    """Seed 2, r011 (72 s from 887 s): granted aisle 24 eastward, inside it at the exit 1.9 m from its
    goal, held up 8 s by robots waiting at that mouth; the controller's stuck re-plan (round the standing
    robots as walls) led 26.9 m back west through aisle 24 and round through aisle 28, and the coordinator
    adopted it as the robot's route. Now a re-plan through passages the route does not cross, many times
    the route left, is refused: the robot keeps its grant, its direction and its path to the goal."""
    co, south, north = _co()
    goal = np.array([11.6, SOUTH])
    co.set_goal("a", [[2.0, SOUTH], goal], t=0.0, max_speed=0.5)
    way = co.crossings("a")[0].direction
    assert co.holders(south) == {"a": way}
    here = np.array([9.6, SOUTH])                            # inside, at the exit
    co.update(1.0, {"a": here})
    replan = [here, [3.0, SOUTH], [3.0, NORTH], [11.0, NORTH], goal]   # back west, round the north one
    assert _length(replan) > 20.0
    ch = co.on_replan("a", replan, t=9.0)
    assert ch is not None and not ch.hold and np.allclose(ch.path[-1], goal)
    assert _length(ch.path) < 3.0                              # straight on out of the exit
    assert co.holders(south) == {"a": way} and north not in {c.passage for c in co.crossings("a")}
    assert co.refused == 1
    # a short way round on open floor is still the controller's to take
    co.set_goal("b", [[11.0, 6.0], [13.0, 6.0]], t=10.0, max_speed=0.5)
    ch = co.on_replan("b", [[11.0, 6.0], [12.0, 6.6], [13.0, 6.0]], t=12.0)
    assert np.allclose(co.route("b")[1], [12.0, 6.6]) and co.refused == 1


def test_a_robot_backing_out_keeps_its_way_out_when_the_controller_replans_through_the_aisle():
    """Seed 2, r047 (79 s from 1391 s) and r002 (60 s from 1523 s): near its goal in front of an aisle's
    mouth, stepped aside for a holder leaving by it, pushed into the mouth; the controller's stuck re-plan
    to the wait point led through the whole 12 m aisle and another one back, and the coordinator left the
    controller's path alone ("the same wait point another way"). Now it gets its back-out path again."""
    co, south, north = _co()
    co.set_goal("a", [[2.0, SOUTH], [12.0, SOUTH]], t=0.0, max_speed=0.5)
    east = co.crossings("a")[0].mouth_out
    m = co.pm.mouth_centre(east)
    goal = m + np.array([0.4, 0.0])
    co.set_goal("p", [goal + [0.2, 0.0], goal], t=0.0, max_speed=0.5)
    pos = {"a": np.array([6.0, SOUTH]), "p": goal}
    co.update(1.0, pos)
    co.update(1.5 + PARKED_S, pos)                             # parked at its goal `PARKED_S`
    assert co.intrusions.backing_out("p")
    target = co._robots["p"].path[-1]
    here = m - np.array([0.3, 0.0])                            # pushed into the mouth
    replan = [here, [3.0, SOUTH], [3.0, NORTH], [11.0, NORTH], target]
    ch = co.on_replan("p", replan, t=5.0)
    assert ch is not None and ch.hold and np.allclose(ch.path[-1], target)
    assert _length(ch.path) < 3.0 and co.pm.crossings(ch.path)[0][0].mouth_out == east
    assert co.intrusions.backing_out("p")
    # a re-plan that only leaves by the same mouth is the controller's own way out: kept
    assert co.on_replan("p", [here, m + [0.2, 0.3], target], t=6.0) is None


def test_a_hold_after_backing_out_ends_once_nobody_has_to_pass_that_mouth():
    """Seed 1, r027 and r034 (46 and 34 s), seed 2, r033 (39 s, cleared off a mouth twice): stepped aside
    beside a mouth, they held the full ``BACKOUT_HOLD_S`` (then 20 s) while any robot granted the aisle
    had that mouth in its direction, though the robot leaving by it had long gone. Now the hold lasts while
    a robot still has to pass that mouth (inside, leaving by it; or about to enter by it)."""
    co, south, _north = _co()
    co.set_goal("a", [[2.0, SOUTH], [12.5, SOUTH]], t=0.0, max_speed=0.5)
    co.set_goal("e", [[2.5, SOUTH + 0.6], [12.0, SOUTH]], t=0.1, max_speed=0.5)   # a's convoy
    assert {"a", "e"} <= set(co.holders(south))
    east = co.crossings("a")[0].mouth_out
    m = co.pm.mouth_centre(east)
    goal = m + np.array([0.4, 0.0])
    co.set_goal("p", [goal + [0.2, 0.0], goal], t=0.2, max_speed=0.5)
    pos = {"a": np.array([6.0, SOUTH]), "e": np.array([2.5, SOUTH + 0.6]), "p": goal}
    t0 = 1.5 + PARKED_S                                        # parked at its goal `PARKED_S`: it steps aside
    co.update(1.0, pos)
    co.update(t0, pos)
    assert co.intrusions.backing_out("p")
    slot = co._robots["p"].path[-1]
    pos["p"] = slot
    co.update(t0 + 2.0, {**pos, "a": np.array([9.0, SOUTH])})
    assert co.intrusions.backing_out("p")                     # a still has to come out by that mouth
    co.update(t0 + 3.0, {**pos, "a": np.array([11.2, SOUTH])})   # a is out; e has not even entered
    assert not co.intrusions.backing_out("p") and not co.holding("p")
    assert np.allclose(co.route("p")[-1], goal)
    assert 3.0 < BACKOUT_HOLD_S <= 10.0


def test_a_queued_robot_re_planned_off_its_route_keeps_its_place_in_the_queue():
    """Seed 1, r031 (32 s from 579 s) and the robots of the crowds at the wait points: a queued robot
    pushed off its route whose controller re-planned was given a new route, and with it a new request
    behind every robot that had asked since, so a stream the other way kept going first. Now it keeps its
    request time: robots that asked after it wait for its turn (first come, first served, no starvation)."""
    co, south, _north = _co()
    co.router = None                      # no way round: the scene is the queue at one corridor
    co.set_goal("a", [[2.0, SOUTH], [12.0, SOUTH]], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[11.5, SOUTH], [2.0, SOUTH]], t=0.5, max_speed=0.5)
    assert b.hold and co.waiting("b") and co.waiting_for("b") == "a"
    co.update(1.0, {"a": np.array([5.0, SOUTH]), "b": np.asarray(b.path[-1])})
    c = co.set_goal("c", [[2.5, SOUTH + 0.6], [3.5, SOUTH], [12.0, SOUTH]], t=2.0, max_speed=0.5)
    assert c.hold and co.waiting("c") and "c" not in co.holders(south)   # a's way, asked after b
    here = np.asarray(b.path[-1]) - [0.0, 0.6]               # pushed off its route in the crowd
    ch = co.on_replan("b", [here, [10.6, SOUTH], [2.0, SOUTH]], t=9.0)
    assert ch is not None and co.waiting("b") and co._robots["b"].t_req == 0.5
    # a comes out: b's turn comes before c's
    co.update(20.0, {"a": np.array([12.0, SOUTH]), "b": here, "c": np.array([2.5, SOUTH + 0.6])})
    assert "b" in co.holders(south) and "c" not in co.holders(south)


def test_a_robot_pushed_into_the_aisle_while_stepping_aside_goes_out_ahead_of_the_robots_entering():
    """Seed 2 with the fixes above, r041 (154 s from 1316 s): near its goal beside the mouth of aisle 36,
    it stepped aside for robots entering there, was pushed in by them and, sent back to that mouth against
    them, was pushed the whole 12 m aisle at 0.1 m/s. Now, inside with a robot granted the aisle between it
    and that mouth, it backs out by the other mouth, ahead of them."""
    co, south, _north = _co()
    co.router = None
    w = co.set_goal("w", [[12.0, SOUTH], [2.0, SOUTH]], t=0.0, max_speed=0.5)   # westward, granted
    assert not w.hold and "w" in co.holders(south)
    east = co.crossings("w")[0].mouth_in
    m = co.pm.mouth_centre(east)
    goal = m + np.array([0.4, 0.0])
    co.set_goal("p", [goal + [0.2, 0.0], goal], t=0.0, max_speed=0.5)
    # w about to enter by p's mouth, 1.2 m behind p (0.4 m behind it, every wait point's way passed w: p is
    # not sent across it since the lane rule's wait-point check, docs/traffic-rounds.md "The far
    # mouth's turn-outs")
    co.update(1.0, {"w": m + [1.6, 0.0], "p": goal})
    co.update(1.5 + PARKED_S, {"w": m + [1.6, 0.0], "p": goal})  # p parked there `PARKED_S`
    assert co.intrusions.backing_out("p") and co._robots["p"].path[-1][0] > 10.0
    pos = {"w": np.array([9.6, SOUTH]), "p": np.array([9.0, SOUTH])}   # both in, w behind p
    ch = {c.robot: c for c in co.update(2.5 + PARKED_S, pos)}
    assert "p" in ch and ch["p"].hold and ch["p"].path[-1][0] < 4.0   # out west, ahead of w
    assert co.intrusions.backing_out("p") and "w" in co.holders(south)
    again = co.update(3.0 + PARKED_S, {"w": np.array([9.0, SOUTH]), "p": np.array([8.4, SOUTH])})
    assert "p" not in {c.robot for c in again}                     # once, not at every update


def test_a_robot_stepping_aside_for_a_robot_about_to_enter_holds_once_not_at_every_update():
    """The release and the clearing of a mouth's lane agree: a robot beside a mouth by which a granted
    robot will enter holds until it is in, and is not sent aside again and released at every update
    (a first version released it when the entering robot was more than 1.5 m away and `_clear_mouths`
    sent it aside at the next update: 624 back-outs in the seed-2 run against 182)."""
    co, south, _north = _co()
    co.router = None
    co.set_goal("w", [[12.6, SOUTH], [2.0, SOUTH]], t=0.0, max_speed=0.5)        # westward, granted
    east = co.crossings("w")[0].mouth_in
    goal = co.pm.mouth_centre(east) + np.array([0.4, 0.0])
    co.set_goal("p", [goal + [0.2, 0.0], goal], t=0.0, max_speed=0.5)
    changed = []
    for k in range(8):                                           # w still 2.6 m out, slow to come
        changed += [c.robot for c in co.update(1.0 + 0.5 * k, {"w": np.array([12.6, SOUTH]), "p": goal})]
    assert co.intrusions.backing_out("p") and changed.count("p") == 1
    co.update(6.0, {"w": np.array([8.0, SOUTH]), "p": goal})     # w is in, leaving west: p goes back
    assert not co.intrusions.backing_out("p") and np.allclose(co.route("p")[-1], goal)
