"""A robot driving on its way is not sent back along it to make room (issue 10, `JamParams.forward`).

Scene modelled on the bundled warehouse, 60 robots, 30 min, seed 6, main 5008bad
(`bench.traffic.lifelong_run`, docs/traffic.md "whfloor2"): r046, driving north up the cross aisle at
x 12.3 m at 0.45 m/s and making progress towards its goal (10.75, 13.05), was sent to a pocket for the
jammed r009 at 914 s, 1.1 m back south-east against its own way ((12.05, 12.13) -> (12.74, 11.33)),
and its 35 s window began. The robots are the run's (r009's and r046's goals; r013 and r032 standing
where they stood at 914 s); r009 stands still on its route south (jammed) and r046 drives at it as it
did. On main the rule gives r046 a pocket behind it (south-east, as in the run); a blocker that drives
and makes progress now gets none behind it along its route: here one to its side, west.
"""

from __future__ import annotations

import numpy as np

from bench.traffic import RADIUS, lifelong_map
from planning.control import ControllerParams
from planning.simulate import plan_robot_path
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule

_START_GOAL = {"r009": ((12.35, 13.6), (2.45, 3.95)), "r046": ((12.35, 9.0), (10.75, 13.05)),
               "r013": ((11.78, 11.64), (35.15, 2.35)), "r032": ((11.34, 12.27), (2.35, 17.05))}


def _pocket_for_r009(params: JamParams, y0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r046 drives north from (12.35, ``y0``) at 0.45 m/s up to (12.35, 11.7), in r009's way, and stands
    there, until it is sent to a
    pocket (at most 12 s, the rule fed every 0.5 s); returns where it stood, the pocket and the unit
    direction of its route there (towards the route's point 1 m on) [m]."""
    grid, _lanes = lifelong_map("warehouse")
    co = Coordinator(grid, RADIUS)
    co.jams = JamRule(co, params)
    for rid, (s, g) in _START_GOAL.items():
        co.set_goal(rid, plan_robot_path(grid, np.array(s), np.array(g), RADIUS, ControllerParams()),
                    t=0.0, max_speed=0.5)
    t = 0.0
    while t <= 12.0:
        pos = {rid: np.array(s, float) for rid, (s, _g) in _START_GOAL.items()}
        pos["r046"] = np.array([12.35, min(y0 + 0.45 * t, 11.7)])
        for ch in co.update(t, pos):
            if ch.robot == "r046" and co.jams.aside("r046") == "r009":
                way = co.jams._route_way("r046", pos["r046"])
                assert way is not None
                return pos["r046"], np.asarray(ch.path[-1]), way
        t += 0.5
    raise AssertionError("r046 was never sent to a pocket for r009")


def test_a_robot_driving_on_its_way_gets_no_pocket_behind_it_along_its_route():
    spot, pocket, way = _pocket_for_r009(JamParams(), 9.0)     # still driving when r009 is jammed
    assert float(np.dot(pocket - spot, way)) >= -1e-6, (spot, pocket, way)
    assert np.hypot(*(pocket - spot)) <= max(JamParams().pocket_radii) + 1e-9
    # main's rule (the option off) sends it back along its way, as in the run
    spot0, pocket0, way0 = _pocket_for_r009(JamParams(forward=False), 9.0)
    assert float(np.dot(pocket0 - spot0, way0)) < -0.3, (spot0, pocket0, way0)


def test_a_still_blocker_gets_the_same_pocket_either_way():
    on = _pocket_for_r009(JamParams(), 10.35)     # there at 3 s: still (``still_time``) at r009's jam
    off = _pocket_for_r009(JamParams(forward=False), 10.35)
    np.testing.assert_array_equal(on[1], off[1])
