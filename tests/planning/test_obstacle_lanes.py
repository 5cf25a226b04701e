"""Moving obstacles among a lifelong fleet (issue 10, crowd safety): the local layer's lane rule, the
bench's obstacle model and its avoidable / unavoidable contact split (docs/obstacles.md)."""

from __future__ import annotations

import numpy as np
import pytest

from planning.control.forces import pair_forces
from planning.control.params import ControllerParams
from planning.metrics import SimLog
from planning.scenario import ObstacleSpec, RobotSpec, Scenario
from planning.simulate import run_scenarios

R_ROBOT, R_OBST = 0.25, 0.3


def _forces(rel, vel, lane_gap, elliptic=True):
    """(f_rep, f_esc) of one obstacle at the origin moving at ``vel`` on a robot at ``rel`` (elliptic)."""
    p = ControllerParams()
    f_rep, f_esc = np.zeros((1, 2)), np.zeros((1, 2))
    pair_forces(np.asarray([rel], float), np.asarray([R_ROBOT]), np.zeros((1, 2)), np.asarray([vel], float),
                np.asarray([R_OBST]), np.zeros(1, np.int64), np.zeros(1, np.int64), np.full(1, elliptic),
                p.b, p.k1, p.eta, p.rho_min, p.escape_gain, np.ones(1), f_rep, f_esc, lane_gap, 1)
    return f_rep[0], f_esc[0]


def test_beside_a_lane_the_repulsion_loses_its_forward_part_only():
    vel = (0.0, 0.5)
    # beside the lane, ahead of the obstacle: eq. 3-7 push it forward (+y) and sideways (-x)
    paper, esc = _forces((-0.9, 1.0), vel, -1.0)
    assert paper[1] > 0 and paper[0] < 0
    rule, esc2 = _forces((-0.9, 1.0), vel, 0.1)
    assert rule[1] == 0.0 and rule[0] == paper[0]      # the sideways part stays, the forward part goes
    assert np.array_equal(esc, esc2)                    # and so does the section 5.4 escape
    # in the lane (0.4 m off its line < 0.25 + 0.3 + 0.1): the paper's law, fleeing ahead included
    paper_in, _ = _forces((-0.4, 1.0), vel, -1.0)
    rule_in, _ = _forces((-0.4, 1.0), vel, 0.1)
    assert np.array_equal(paper_in, rule_in) and rule_in[1] > 0
    # behind the obstacle the repulsion points backwards: unchanged
    paper_b, _ = _forces((-0.7, -0.2), vel, -1.0)
    rule_b, _ = _forces((-0.7, -0.2), vel, 0.1)
    assert np.array_equal(paper_b, rule_b) and paper_b[1] < 0
    # the circle of apf / guided (no forward stretch): the paper's law
    assert np.array_equal(_forces((-0.9, 0.4), vel, -1.0, False)[0], _forces((-0.9, 0.4), vel, 0.1, False)[0])
    assert _forces((-0.9, 0.4), vel, -1.0, False)[0][1] > 0


def test_a_robot_beside_an_obstacles_lane_yields_instead_of_racing_it():
    """Cut from `lodestar bench traffic --only lifelong --robots 60 --duration 600 --obstacles 4 --maps
    warehouse` (seed 1, coordination on; docs/obstacles.md): r032 at 339 s, at the west wall of the
    bundled warehouse's end aisle, its goal south-east across the lane of an obstacle walking north at
    0.5 m/s 1.2 m beside it. Under eq. 7's forward-stretched range it raced the obstacle 18 m north
    (and another walker back south: r040 did so for 454 s with 8 obstacles); it must wait and cross
    behind it."""
    from bench.traffic import lifelong_map

    grid, _ = lifelong_map("warehouse")
    robot = RobotSpec("r032", (0.68, 5.35), (3.12, 4.78), 0.5, R_ROBOT)
    walker = ObstacleSpec("o3", R_OBST, start=(1.8, 3.5), waypoints=((1.8, 23.0), (1.8, 2.0)), speed=0.5,
                          loop=True)
    sc = Scenario("race", grid, 0.05, 40.0, "predictive", 20.0, {}, (robot,), (walker,))
    res = run_scenarios([sc])[0]
    m = res.robots[0]
    assert m.reached and m.time_to_goal < 20.0, m           # 11.2 s; before: not in 60 s
    assert m.wall_collisions == 0 and m.obstacle_collisions == 0, m
    assert res.log.pos[:, 0, 1].max() < 5.35 + 0.5           # it never ran north with the walker (18 m)


def _log(robot_xy, track_xy, dt=0.05):
    T = len(robot_xy)
    return SimLog(np.arange(T) * dt, ["r"], np.asarray([R_ROBOT]), np.zeros((1, 2)),
                  np.asarray(robot_xy, float)[:, None, :], np.zeros((T, 1, 2)), np.zeros((T, 1, 2)), ["o"],
                  np.asarray([R_OBST]), np.asarray(track_xy, float)[:, None, :], np.zeros(1),
                  np.zeros((T, 1), np.int64))


def _split(log):
    from bench.traffic import _obstacle_contacts

    sc = Scenario("s", None, 0.05, 1.0, "predictive", 20.0, {},
                  (RobotSpec("r", (0.0, 0.0), (0.0, 0.0), 0.5, R_ROBOT),))
    got = _obstacle_contacts(sc, log)
    return got["obstacle_contacts"], got["obstacle_contacts_unavoidable"]


def test_contact_split_obstacle_into_a_still_robot_is_unavoidable_robot_into_obstacle_is_not():
    T = 60
    s = np.arange(T) * 0.05
    # a 1.5 m/s obstacle walks 3 m straight into a robot that stands: the kinematic bound says a
    # 0.5 m/s robot could have stepped aside in those 1.6 s, but the robot did nothing: unavoidable
    still = np.zeros((T, 2))
    walker = np.column_stack([3.0 - 1.5 * s, np.zeros(T)])
    assert _split(_log(still, walker)) == (0, 1)
    # a robot driving on at 0.5 m/s while an obstacle ahead turns round at it: the bound from the turn
    # says no escape, but the robot drove into it: avoidable
    robot = np.column_stack([0.5 * s, np.zeros(T)])
    turner = np.column_stack([np.where(s < 1.0, 1.0 + 0.3 * s, 1.3 - 1.5 * (s - 1.0)), np.zeros(T)])
    assert _split(_log(robot, turner)) == (1, 0)


def test_obstacle_model_speeds_both_ways_and_clear_starts():
    from bench.traffic import clear_start, lifelong_map, lifelong_obstacles

    _, lanes = lifelong_map("warehouse")
    obs = lifelong_obstacles(lanes, 8, (0.5, 1.5))
    assert [o.speed for o in obs] == pytest.approx(np.linspace(0.5, 1.5, 8))
    # every lane walked both ways: the second round runs each lane reversed
    assert all(obs[j].waypoints == obs[j + 4].waypoints[::-1] for j in range(4))
    with pytest.raises(ValueError, match="obstacle speed"):
        lifelong_obstacles(lanes, 2, (1.0, 0.5))
    # a robot standing on the lane's first point: the walker starts along its lane, clear of it,
    # and walks on to the lane's end first
    o = obs[0]
    moved = clear_start(o, np.asarray([o.waypoints[0]]))
    gap = np.hypot(*(np.asarray(moved.start) - np.asarray(o.waypoints[0])))
    assert R_ROBOT + R_OBST + 0.3 < gap < R_ROBOT + R_OBST + 0.3 + 0.11
    assert moved.waypoints == o.waypoints[::-1]
    assert clear_start(o, np.asarray([[30.0, 1.0]])) is o     # clear already: unchanged


@pytest.mark.parametrize("bad", ["x", "0", "1.5,0.5", "0.5,1,2", "-1"])
def test_bench_rejects_a_bad_obstacle_speed(bad, capsys):
    from bench.traffic import main

    with pytest.raises(SystemExit) as e:
        main(["--only", "lifelong", "--obstacles", "2", "--obstacle-speed", bad])
    assert e.value.code == 2 and "--obstacle-speed" in capsys.readouterr().err
