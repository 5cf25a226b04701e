"""A robot parked at its goal beside another robot's path (issue 9: the last deadlocks of bench crowd)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planning.controller import ControllerParams, ControllerState, RobotBatch, Tracks, step
from planning.maps import load_map
from planning.parked import blocked_by_parked
from planning.scenario import RobotSpec, Scenario
from planning.simulate import run_scenario
from service.data import path as bundled_path


@pytest.fixture(scope="module")
def warehouse():
    return load_map(bundled_path("warehouse"))


def _scenario(grid, parked, start, goal, **params) -> Scenario:
    robots = (RobotSpec("parked", parked, parked), RobotSpec("passer", start, goal))
    return Scenario("parked", grid, 0.05, 45.0, "elliptic", 20.0, params, robots)


# `lodestar bench crowd --robots 100 --maps warehouse`, robot50 and robot27 (seed 1): robot27 parks at its
# goal 0.65 m off the bottom main aisle's rack row; robot50's A* path comes down the cross aisle and runs
# 0.35 m off the racks, through robot27. Before planning.parked robot50 stopped 1 cm from robot27 for good.
MAIN_AISLE = ((27.95, 4.85), (22.55, 8.05), (33.75, 4.55))


# The controller's own rule (planning.parked) is tested with fleet coordination off: on, the jam rule
# (planning.traffic.jams) moves the parked robot aside first (the last test).
def test_a_passer_gets_past_a_robot_parked_beside_its_path(warehouse):
    sc = _scenario(warehouse, *MAIN_AISLE)
    res = run_scenario(sc, coordination=False)
    parked, passer = res.robots
    assert passer.reached, res.final_state
    assert not parked.collided and not passer.collided
    assert passer.min_separation > 0.0 and passer.min_clearance > 0.0
    # it replanned after parked_time without progress (30.5 s), not after stuck_time (37.4 s)
    p = ControllerParams()
    late = run_scenario(_scenario(warehouse, *MAIN_AISLE, parked_time=p.stuck_time),
                        coordination=False).robots[1]
    assert late.reached and passer.time_to_goal < late.time_to_goal - 0.5 * (p.stuck_time - p.parked_time)


def test_the_deadlock_is_real_without_replanning(warehouse):
    """The same scene with replanning off: the passer never arrives (the test above can fail)."""
    res = run_scenario(_scenario(warehouse, *MAIN_AISLE, replan=False), coordination=False)
    assert not res.robots[1].reached
    assert res.final_state[1] == "stuck"


def test_with_coordination_the_jam_rule_moves_the_parked_robot_aside_even_without_replanning(warehouse):
    """Fleet coordination's jam rule (PIBT's priority: the parked robot yields to the jammed one) clears
    the scene above without the controller's replan, and the parked robot goes back to its goal."""
    res = run_scenario(_scenario(warehouse, *MAIN_AISLE, replan=False))
    parked, passer = res.robots
    assert passer.reached and not passer.collided and not parked.collided
    assert res.coordination is not None and res.coordination["asides"] >= 1
    assert parked.reached


def _batch(pos, goals, reached_first: bool) -> tuple[RobotBatch, ControllerState]:
    n = len(pos)
    wp = np.zeros((n, 2, 2))
    wp[:, 0], wp[:, 1] = pos, goals
    rem = np.zeros((n, 2))
    batch = RobotBatch(pos=np.asarray(pos, float), vel=np.zeros((n, 2)), yaw=np.zeros(n),
                       radius=np.full(n, 0.2), max_speed=np.full(n, 0.5), diff_drive=np.zeros(n, bool),
                       waypoints=wp,
                       n_waypoints=np.full(n, 2), remaining=rem, failed=np.zeros(n, bool),
                       key=np.arange(n, dtype=np.int64))
    st = ControllerState.initial(np.asarray(pos, float), 0.0)
    st = dataclasses.replace(st, reached=np.array([reached_first] + [False] * (n - 1)))
    return batch, st


@pytest.mark.parametrize(("mode", "safety", "replans"), [
    ("elliptic", True, True), ("guided", True, True), ("predictive", True, True),
    ("elliptic", False, False), ("guided", False, False), ("apf", True, False),
])
def test_who_replans_beside_a_parked_robot(mode, safety, replans):
    """With the layer on every mode with anchors asks after parked_time; the paper's modes (layer off) and
    apf (no anchors) do not, so Table 3 is untouched."""
    p = ControllerParams(mode=mode, safety=safety)
    batch, st = _batch([[0.0, 0.0], [-0.42, 0.0]], [[0.0, 0.0], [3.0, 0.0]], reached_first=True)
    res = step(p, batch, st, Tracks.empty(), t=p.parked_time + 0.01, dt=0.05)
    assert bool(res.want_replan[1]) is replans
    assert not res.want_replan[0]
    # not yet after less than parked_time, nor beside a robot that is navigating itself
    early = step(p, batch, st, Tracks.empty(), t=p.parked_time - 0.5, dt=0.05)
    assert not early.want_replan.any()
    batch2, st2 = _batch([[0.0, 0.0], [-0.42, 0.0]], [[-3.0, 0.0], [3.0, 0.0]], reached_first=False)
    busy = step(p, batch2, st2, Tracks.empty(), t=p.parked_time + 0.01, dt=0.05)
    assert not busy.want_replan.any()


def test_blocked_by_parked_counts_only_touching_parked_robots():
    pos = np.array([[0.0, 0.0], [0.45, 0.0], [0.0, 0.52], [3.0, 0.0]])
    rad = np.full(4, 0.2)
    active = np.array([True, False, True, True])
    owner = np.arange(4)
    ii, jj = np.divmod(np.arange(16), 4)
    keep = ii != jj
    out = blocked_by_parked(pos, rad, active, ii[keep], jj[keep], owner, 0.1)
    # robot 0 touches parked robot 1 (0.05 m gap); robot 2 is 0.12 m from robot 0, but robot 0 is navigating
    assert out.tolist() == [True, False, False, False]
