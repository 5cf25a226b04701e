"""Robots inside a passage they hold no turn for (`planning.traffic.intrusions`, issue 10).

The permanent deadlock measured on the narrow-aisle map (60 robots, seed 1): r023, granted aisle 29, was
pushed off its route at the mouth and its potential field drew it down the parallel aisle 25, head-on
into r057 granted aisle 25. Here the same on two parallel 0.9 m corridors between two rooms.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planning.scenario import RobotSpec, Scenario, grid_from_rects
from planning.simulate import run_scenario
from planning.traffic import Coordinator
from planning.traffic.lanes import PARKED_S

# two rooms (x < 4, x > 10) joined by two corridors 0.9 m wide: y in (1.55, 2.45) and (4.55, 5.45)
RECTS = [[4, 0, 10, 1.55], [4, 2.45, 10, 4.55], [4, 5.45, 10, 7]]
NORTH, SOUTH = 5.0, 2.0


def grid():
    return grid_from_rects(14, 7, 0.05, rects=RECTS)


def setup():
    co = Coordinator(grid(), 0.25)
    co.jams = None
    # "a" goes east through the south corridor, "b" west through the north one (they never meet)
    a = co.set_goal("a", [[2.0, SOUTH], [12.0, SOUTH]], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[12.0, NORTH], [2.0, NORTH]], t=0.0, max_speed=0.5)
    assert not a.hold and not b.hold
    south = co.pm.cell_label(np.array([[7.0, SOUTH]]))[0]
    north = co.pm.cell_label(np.array([[7.0, NORTH]]))[0]
    assert co.holders(south) == {"a": co.crossings("a")[0].direction}
    return co, int(south), int(north)


def test_a_robot_drawn_into_an_occupied_passage_backs_out_and_the_holder_keeps_it():
    co, south, north = setup()
    # a is inside the south corridor; b, granted the north one, was pushed into the south one's east end
    co.update(1.0, {"a": np.array([6.0, SOUTH]), "b": np.array([9.6, SOUTH])})
    changes = {c.robot: c for c in co.update(1.5, {"a": np.array([6.2, SOUTH]),
                                                     "b": np.array([9.6, SOUTH])})}
    assert "a" in co.holders(south) and "b" not in co.holders(south)
    assert "b" not in co.holders(north)          # its old grant is given up
    assert co.intrusions.backing_out("b")
    path = co._robots["b"].path if "b" not in changes else changes["b"].path
    end = path[-1]
    assert end[0] > 10.0 and co.pm.cell_label(end[None])[0] == 0    # out by the east mouth, off the aisle
    # nobody is granted the south corridor against a while b is inside it
    c = co.set_goal("c", [[12.0, SOUTH], [2.0, SOUTH]], t=2.0, max_speed=0.5)
    assert c.hold and "c" not in co.holders(south)
    # once out and a through, b gets a route again and asks for its turns
    co.update(20.0, {"a": np.array([12.0, SOUTH]), "b": end, "c": np.array([12.0, SOUTH])})
    co.update(21.0, {"a": np.array([12.0, SOUTH]), "b": end, "c": np.array([12.0, SOUTH])})
    assert not co.intrusions.backing_out("b")
    assert np.allclose(co.route("b")[-1], [2.0, NORTH])


def test_a_robot_found_in_a_free_passage_gets_it_and_oncoming_robots_are_held():
    co, south, north = setup()
    # a is granted the south corridor but still in the west room; b is found inside its east end
    changes = {c.robot: c for c in co.update(1.0, {"a": np.array([3.0, SOUTH]),
                                                     "b": np.array([9.6, SOUTH])})}
    assert set(co.holders(south)) == {"b"} and co.intrusions.reserved == 1
    assert "b" not in co.holders(north)
    assert co.crossings("b")[0].passage == south and co.crossings("b")[0].mouth_in == 0
    assert changes["a"].hold and co.waiting("a") and co.waiting_for("a") == "b"


def test_two_robots_starting_head_on_in_one_corridor_both_arrive():
    # both start inside the south corridor facing each other; before, each was granted it at once
    g = grid_from_rects(14, 7, 0.05, rects=RECTS[:1] + [[4, 2.45, 10, 7]])
    robots = (RobotSpec("a", (5.0, SOUTH), (12.5, SOUTH), 0.5, 0.25),
              RobotSpec("b", (9.0, SOUTH), (1.5, SOUTH), 0.5, 0.25))
    sc = Scenario("head-on inside", g, 0.05, 90.0, "predictive", 20.0, {}, robots, ())
    res = run_scenario(sc)
    bad = [(m.id, m.reached, m.wall_collisions, m.robot_collisions) for m in res.robots
           if not m.reached or m.collided]
    assert not bad, bad
    assert res.coordination is not None
    off = run_scenario(replace(sc, duration=40.0), coordination=False)   # the instance is a real one
    assert not all(m.reached for m in off.robots)


def test_robots_starting_inside_one_corridor_the_same_way_form_a_convoy_not_a_backout():
    co = Coordinator(grid(), 0.25)
    co.jams = None
    co.set_goal("a", [[7.0, SOUTH], [12.0, SOUTH]], t=0.0, max_speed=0.5)
    b = co.set_goal("b", [[5.5, SOUTH], [12.0, SOUTH]], t=0.0, max_speed=0.5)
    c = co.set_goal("c", [[9.0, SOUTH], [2.0, SOUTH]], t=0.0, max_speed=0.5)   # head-on with a
    south = int(co.pm.cell_label(np.array([[7.0, SOUTH]]))[0])
    assert set(co.holders(south)) == {"a", "b"} and not b.hold
    assert c.hold and "c" not in co.holders(south)
    co.update(0.5, {"a": np.array([7.0, SOUTH]), "b": np.array([5.5, SOUTH]), "c": np.array([9.0, SOUTH])})
    assert co.intrusions.backing_out("c") and not co.intrusions.backing_out("b")
    assert co._robots["c"].path[-1][0] > 10.0      # out by the east mouth, the one it is nearer than a


def test_a_robot_parked_in_front_of_a_mouth_steps_aside_for_robots_leaving_by_it():
    co, south, _north = setup()
    east = co.crossings("a")[0].mouth_out
    m = co.pm.mouth_centre(east)
    goal = m + np.array([0.4, 0.0])          # its goal is in the lane in front of the east mouth
    co.set_goal("p", [goal + [0.2, 0.0], goal], t=0.0, max_speed=0.5)
    pos = {"a": np.array([6.0, SOUTH]), "b": np.array([12.0, NORTH]), "p": goal}
    co.update(1.0, {**pos, "a": np.array([3.0, SOUTH])})     # a not inside yet: p stays
    assert not co.intrusions.backing_out("p")
    co.update(2.0, pos)                                       # a inside, leaving by the east mouth
    assert not co.intrusions.backing_out("p")                 # p may be arriving (`ARRIVING_M`) ...
    co.update(2.5 + PARKED_S, pos)                            # ... it stood there `PARKED_S`: it steps aside
    assert co.intrusions.backing_out("p") and co.holding("p")
    end = co._robots["p"].path[-1]
    assert np.hypot(*(end - m)) > 2 * 0.25 + 0.3 and co.pm.cell_label(end[None])[0] == 0
    co.update(3.5 + PARKED_S, {**pos, "p": end})
    assert co.intrusions.backing_out("p")                     # a still in: p holds beside the mouth
    co.update(30.0, {**pos, "a": np.array([12.0, SOUTH]), "p": end})
    co.update(31.0, {**pos, "a": np.array([12.0, SOUTH]), "p": end})
    assert not co.intrusions.backing_out("p") and np.allclose(co.route("p")[-1], goal)


def test_a_robot_parked_just_past_the_exit_mouth_releases_the_passage():
    co = Coordinator(grid(), 0.25)
    co.jams = None
    south = int(co.pm.cell_label(np.array([[7.0, SOUTH]]))[0])
    co.set_goal("a", [[2.0, SOUTH], [10.3, SOUTH]], t=0.0, max_speed=0.5)   # goal 0.3 m past the exit
    c = co.crossings("a")[0]
    assert c.mouth_out != 0 and c.s_out + co.clear_distance > co._robots["a"].cum[-1]
    co.update(1.0, {"a": np.array([7.0, SOUTH])})
    assert "a" in co.holders(south)
    co.update(20.0, {"a": np.array([10.3, SOUTH])})
    assert co.holders(south) == {}      # before: held while parked there, and the passage never freed
    b = co.set_goal("b", [[12.0, SOUTH], [2.0, SOUTH]], t=21.0, max_speed=0.5)
    assert "b" in co.holders(south) or not b.hold


def test_robots_about_to_enter_behind_a_robot_backing_out_queue_again():
    co, south, _north = setup()
    e = co.set_goal("e", [[2.5, SOUTH + 0.6], [12.0, SOUTH]], t=0.1, max_speed=0.5)   # a's convoy
    assert not e.hold and "e" in co.holders(south)
    # x, going nowhere through the corridor, was pushed into its west end behind a
    co.set_goal("x", [[3.5, SOUTH + 1.0], [2.0, SOUTH + 1.0]], t=0.2, max_speed=0.5)
    pos = {"a": np.array([7.0, SOUTH]), "b": np.array([12.0, NORTH]), "e": np.array([3.0, SOUTH + 0.6]),
           "x": np.array([4.6, SOUTH])}
    changes = {c.robot: c for c in co.update(1.0, pos)}
    assert co.intrusions.backing_out("x") and co._robots["x"].path[-1][0] < 4.0   # out west, behind a
    assert "e" not in co.holders(south) and co.waiting("e") and changes["e"].hold
    assert "a" in co.holders(south)
