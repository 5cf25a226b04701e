"""The global-planner seam: registry, the two built-in planners, the clearance rule."""

from __future__ import annotations

import numpy as np
import pytest

from planning import OccupancyGrid, planners
from planning.errors import InvalidRequest
from planning.guidance import plan_waypoints, plan_with_clearance, segment_clear
from planning.planners import (
    AnyAnglePlanner,
    GlobalPlanner,
    get_planner,
    planner_names,
    register_planner,
)
from planning.waypoints import WaypointPlan


def _maze() -> OccupancyGrid:
    rng = np.random.default_rng(3)
    occ = rng.random((24, 30)) < 0.22
    occ[0, 0] = occ[-1, -1] = False
    return OccupancyGrid(occ, resolution=0.5, origin=(-2.0, 1.0))


def test_builtin_planners_are_registered_and_satisfy_the_protocol():
    names = planner_names()
    assert names[:2] == ["astar", "anyangle"]
    for name in names[:2]:
        assert isinstance(get_planner(name), GlobalPlanner)
    assert get_planner(None) is get_planner("astar")


def test_unknown_planner_names_itself_and_the_known_ones():
    with pytest.raises(InvalidRequest, match=r"unknown planner 'rrt' \(known: astar, anyangle"):
        plan_waypoints(_maze(), (0, 0), (1, 1), robot_radius=0.0, planner="rrt")


def test_anyangle_is_never_longer_than_astar_and_every_leg_is_clear():
    g = _maze()
    start = g.cells_to_world(np.array([[0, 0]]))[0] + 0.1
    goal = g.cells_to_world(np.array([[29, 23]]))[0] - 0.1
    a = plan_waypoints(g, start, goal, robot_radius=0.0, planner="astar")
    b = plan_waypoints(g, start, goal, robot_radius=0.0, planner="anyangle")
    assert a.ok and b.ok, (a.detail, b.detail)
    assert b.length <= a.length + 1e-9
    assert b.time_ms > 0 and a.expansions > 0
    for wp in (a, b):
        np.testing.assert_allclose(wp.waypoints[0], start)
        np.testing.assert_allclose(wp.waypoints[-1], goal)
        for p, q in zip(wp.waypoints[:-1], wp.waypoints[1:], strict=True):
            assert segment_clear(g, p, q)


@pytest.mark.parametrize(("start", "goal", "status"), [
    ((-5.0, 0.0), (1.0, 2.0), "START_OUTSIDE_MAP"),
    ((-1.75, 1.25), (99.0, 2.0), "GOAL_OUTSIDE_MAP"),
])
def test_anyangle_statuses_match_astar(start, goal, status):
    g = _maze()
    for name in ("astar", "anyangle"):
        assert plan_waypoints(g, start, goal, robot_radius=0.0, planner=name).status == status


def test_anyangle_occupied_and_unreachable():
    occ = np.zeros((3, 5), bool)
    occ[:, 2] = True
    g = OccupancyGrid(occ)
    assert plan_waypoints(g, (2.5, 1.5), (4.5, 1.5), robot_radius=0.0, planner="anyangle").status == \
        "START_OCCUPIED"
    assert plan_waypoints(g, (0.5, 1.5), (4.5, 1.5), robot_radius=0.0, planner="anyangle").status == \
        "NO_VALID_PATH"


def test_anyangle_refuses_a_component_over_its_limit():
    g = OccupancyGrid(np.zeros((20, 20), bool))
    with pytest.raises(InvalidRequest, match="max_vertices=100"):
        AnyAnglePlanner(max_vertices=100).plan(g, (0.5, 0.5), (19.5, 19.5), robot_radius=0.0)


def test_plan_with_clearance_falls_back_to_the_bare_radius_only_when_needed():
    occ = np.zeros((5, 9), bool)
    occ[[0, 1, 3, 4], 4] = True  # a one-cell door in column 4
    g = OccupancyGrid(occ)
    wide = plan_with_clearance(g, (0.5, 2.5), (8.5, 2.5), radius=0.4, clearance=0.7)
    bare = plan_waypoints(g, (0.5, 2.5), (8.5, 2.5), robot_radius=0.4)
    assert wide.ok and np.array_equal(wide.waypoints, bare.waypoints)
    free = OccupancyGrid(np.zeros((5, 9), bool))
    got = plan_with_clearance(free, (0.5, 2.5), (8.5, 2.5), radius=0.4, clearance=0.5)
    assert got.ok and np.array_equal(got.waypoints, plan_waypoints(free, (0.5, 2.5), (8.5, 2.5),
                                                                   robot_radius=0.9).waypoints)


def test_a_registered_planner_is_used_by_plan_waypoints_with_the_extra_discs_applied(request):
    seen = []

    class Straight:
        def plan(self, grid, start, goal, *, robot_radius, allow_unknown=False):
            seen.append(bool(grid.occupied.any()))
            pts = np.array([start, goal], float)
            return WaypointPlan("OK", "", pts, float(np.hypot(*(pts[1] - pts[0]))))

    register_planner("test-straight", Straight, replace=True)
    request.addfinalizer(lambda: (planners._FACTORIES.pop("test-straight", None),
                                  planners._INSTANCES.pop("test-straight", None)))
    g = OccupancyGrid(np.zeros((4, 4), bool))
    wp = plan_waypoints(g, (0.5, 0.5), (3.5, 3.5), robot_radius=0.0, planner="test-straight",
                        blocked_extra=np.array([[2.0, 2.0, 0.3]]))
    assert wp.ok and wp.length == pytest.approx(np.hypot(3, 3)) and seen == [True]
    with pytest.raises(ValueError, match="already registered"):
        register_planner("test-straight", Straight)
