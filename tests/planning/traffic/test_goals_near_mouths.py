"""Robots arriving at goals near a passage's mouth (issue 10, `planning.traffic.lanes`).

Narrow-aisle map, 60 robots, 30 min, seed 2, r014 (33 s from 1522 s, the run's only 30 s window): 1.0 m
from its goal (22.85, 19.25), 0.77 m from the mouth of aisle 36 (21.98, 20.05) that a robot was about to
use, it was sent off that mouth's lane to a wait point (`LaneRule._clear_mouths`), drove over its
goal on the way there (0.04 m from it at 1523 s, but its path ended at the wait point, so it never
arrived), waited, came back, and was boxed in at the mouth by the robot granted it. Its goal was 1.18 m
from the mouth: outside the lane (``2 r + 0.3`` = 0.8 m), so once there it would have stood in nobody's
way. Only robots whose goal lies in the lane are cleared off it now.
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator

R = 0.25



def _scene(goal_off: float, start_off: tuple[float, float] = (0.6, 0.4),
           a_x: float = 6.0) -> tuple[Coordinator, np.ndarray, np.ndarray]:
    """A robot ``a`` inside the south aisle at x = ``a_x`` [m] leaving it by its east mouth (x = 10 m);
    ``p`` 0.6 m east of that mouth on its way to a goal ``goal_off`` metres east of it. Returns the
    coordinator, the mouth's centre and p's goal."""
    co = Coordinator(grid_from_rects(14, 7, 0.05, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4.55],
                                                         [4, 5.45, 10, 7]]), R)
    co.jams = None
    y = 2.0
    co.set_goal("a", [[2.0, y], [12.0, y]], t=0.0, max_speed=0.5)
    east = co.crossings("a")[0].mouth_out
    m = co.pm.mouth_centre(east)
    goal = m + np.array([goal_off, 0.0])
    start = m + np.array(start_off)
    co.set_goal("p", [start, goal], t=0.0, max_speed=0.5)
    co.update(1.0, {"a": np.array([a_x, y]), "p": start})      # a inside, leaving by that mouth
    return co, m, goal


def test_a_robot_whose_goal_is_beyond_the_mouths_lane_is_not_cleared_off_it_on_its_way():
    reach = 2 * R + 0.3
    co, m, goal = _scene(1.2)
    assert np.hypot(*(goal - m)) > reach + R
    assert not co.intrusions.backing_out("p")                  # it drives on to its goal, out of the lane
    assert np.allclose(co._robots["p"].path[-1], goal)


def test_a_robot_whose_goal_is_in_the_mouths_lane_is_cleared_off_it():
    # it would stand in the lane, and a is nearer the mouth than p its goal (0.86 m): it steps aside
    co, m, goal = _scene(0.5, (0.0, 0.7), a_x=9.3)
    assert co.intrusions.backing_out("p")
    assert not np.allclose(co._robots["p"].path[-1], goal)


def test_a_robot_arriving_at_its_goal_in_a_mouths_lane_may_arrive_before_it_is_cleared():
    """Narrow map, 60 robots, 30 min, seed 2 (the code with the test above): r020 cleared off the lane of
    a mouth of aisle 18 0.43 m from its goal (36.25, 10.75) drove past it (0.14 m) to the wait point: 34
    s without a task; r046 the same 0.1-0.3 m from its goal (23.95, 5.25): 35 s. Within ``ARRIVING_M`` of
    its goal a robot is arriving: it is cleared only once it has stood there for ``PARKED_S`` (in a
    lifelong fleet it has its next task by then), as a robot that stepped aside once already is."""
    from planning.traffic.lanes import ARRIVING_M, PARKED_S

    co = Coordinator(grid_from_rects(14, 7, 0.05, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4.55],
                                                         [4, 5.45, 10, 7]]), R)
    co.jams = None
    y = 2.0
    co.set_goal("a", [[2.0, y], [12.0, y]], t=0.0, max_speed=0.5)
    m = co.pm.mouth_centre(co.crossings("a")[0].mouth_out)
    goal = m + np.array([0.5, 0.0])
    near = goal + np.array([0.0, 0.4])                          # 0.4 m short, in the lane
    assert np.hypot(*(near - goal)) <= ARRIVING_M and np.hypot(*(near - m)) < 2 * R + 0.3
    co.set_goal("p", [near, goal], t=0.0, max_speed=0.5)
    t = 1.0
    while t < 1.0 + PARKED_S - 0.25:
        co.update(t, {"a": np.array([6.0, y]), "p": near})      # a inside, leaving by that mouth
        assert not co.intrusions.backing_out("p"), t             # it may arrive
        t += 0.5
    co.update(1.0 + PARKED_S + 0.5, {"a": np.array([6.5, y]), "p": near})
    assert co.intrusions.backing_out("p")                        # it stood there: it steps aside now
