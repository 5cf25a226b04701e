"""The controller: parameters, the pure step, the stateful wrapper (planning/controller.py; issue 4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planning.controller import (
    MODES,
    Controller,
    ControllerParams,
    ControllerState,
    RobotBatch,
    Tracks,
    _pairs,
    step,
)
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid


def pose(x, y, yaw=0.0, vx=0.0, vy=0.0):
    return np.array([x, y, yaw, vx, vy], float)


def one_robot(mode="guided", path=((0.0, 0.0), (10.0, 0.0)), grid=None, **params):
    c = Controller(ControllerParams(mode=mode, **params), grid)
    c.set_robot("r1", radius=0.2, max_speed=0.5)
    c.set_path("r1", np.array(path, float))
    return c


# -- parameters -------------------------------------------------------------------------------


def test_params_from_dict_names_an_unknown_key():
    with pytest.raises(InvalidRequest, match="^xii: unknown controller parameter"):
        ControllerParams.from_dict(mode="apf", xii=1.0)


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"eta": -1.0}, "eta"),
        ({"k1": float("nan")}, "k1"),
        ({"switch_radius": 0.0}, "switch_radius"),
        ({"replan": 1}, "replan"),
        ({"mode": "fancy"}, "mode"),
    ],
)
def test_params_reject_bad_values(kw, word):
    with pytest.raises(InvalidRequest, match=word):
        ControllerParams(**kw)


def test_every_parameter_is_documented_with_its_default():
    doc = ControllerParams.__doc__
    for f in dataclasses.fields(ControllerParams):
        assert f"{f.name} :" in doc, f.name
    assert set(MODES) == {"apf", "guided", "elliptic", "predictive"}


# -- anchors, goal, limits ------------------------------------------------------------------------


def test_anchor_switches_within_the_switch_radius():
    c = one_robot(path=((0, 0), (5, 0), (5, 5)), switch_radius=0.5)
    out = c.step(0.0, {"r1": pose(4.0, 0.0)}, Tracks.empty(), 0.05)
    np.testing.assert_allclose(out.anchor, [[5.0, 0.0]])  # 1 m from the corner: keeps it
    assert out.anchor_index.tolist() == [1]
    assert out.cmd_xy[0, 0] > 0 and abs(out.cmd_xy[0, 1]) < 1e-12
    out = c.step(0.05, {"r1": pose(4.6, 0.0)}, Tracks.empty(), 0.05)
    assert out.anchor_index.tolist() == [2]  # 0.4 m < switch_radius: on to (5, 5)
    assert out.cmd_xy[0, 1] > 0


def test_apf_mode_ignores_the_waypoints():
    c = one_robot(mode="apf", path=((0, 0), (0, 5), (5, 5)))
    out = c.step(0.0, {"r1": pose(0, 0)}, Tracks.empty(), 0.05)
    np.testing.assert_allclose(out.anchor, [[5.0, 5.0]])


def test_goal_reached_within_tolerance_and_latched():
    c = one_robot(goal_tolerance=0.1)
    out = c.step(0.0, {"r1": pose(9.95, 0.0)}, Tracks.empty(), 0.05)
    assert out.state == ["reached"] and not out.cmd_xy.any()
    out = c.step(0.1, {"r1": pose(9.5, 0.0)}, Tracks.empty(), 0.05)
    assert out.state == ["reached"]


def test_command_respects_max_speed_and_acceleration():
    c = one_robot(max_accel=1.0)
    out = c.step(0.0, {"r1": pose(0, 0)}, Tracks.empty(), 0.1)
    assert np.hypot(*out.cmd_xy[0]) == pytest.approx(0.1)  # 1 m/s^2 x 0.1 s from rest
    out = c.step(0.1, {"r1": pose(0, 0, 0, 0.5, 0)}, Tracks.empty(), 0.1)
    assert np.hypot(*out.cmd_xy[0]) == pytest.approx(0.5)  # cruising: max_speed


def test_diff_drive_gets_v_w_from_the_heading_controller():
    c = Controller(ControllerParams(mode="guided", k_heading=2.0, max_yaw_rate=1.5))
    c.set_robot("d", radius=0.2, max_speed=0.5, kinematics="diff-drive")
    c.set_path("d", np.array([[0.0, 0.0], [0.0, 10.0]]))
    out = c.step(0.0, {"d": pose(0, 0, yaw=0.0)}, Tracks.empty(), 0.05)
    v, w = out.cmd_vw[0]
    assert v == pytest.approx(0.0, abs=1e-9)  # 90 degrees off: no forward speed yet
    assert w == pytest.approx(1.5)  # k_heading * pi/2 = 3.1 capped at max_yaw_rate


def test_states_idle_failed_and_stuck():
    c = Controller(ControllerParams(mode="guided", stuck_time=10.0, stuck_distance=0.5))
    c.set_robot("idle", radius=0.2, max_speed=0.5)
    c.set_robot("failed", radius=0.2, max_speed=0.5)
    c.set_path("failed", np.zeros((0, 2)))
    c.set_robot("stuck", radius=0.2, max_speed=0.5)
    c.set_path("stuck", np.array([[0.0, 0.0], [10.0, 0.0]]))
    poses = {"idle": pose(0, 5), "failed": pose(0, 10), "stuck": pose(0, 0)}
    states = [c.step(t, poses, Tracks.empty(), 1.0).state for t in np.arange(0.0, 11.0, 1.0)]
    assert states[0] == ["idle", "failed", "navigating"]
    assert states[-1] == ["idle", "failed", "stuck"]  # < 0.5 m in 10 s
    poses["stuck"] = pose(1.0, 0.0)
    assert c.step(11.0, poses, Tracks.empty(), 1.0).state[2] == "navigating"


def test_unknown_robot_and_bad_kinematics_are_errors():
    c = one_robot()
    with pytest.raises(InvalidRequest, match="ghost"):
        c.step(0.0, {"ghost": pose(0, 0)}, Tracks.empty(), 0.05)
    with pytest.raises(InvalidRequest, match="kinematics"):
        c.set_robot("x", radius=0.2, max_speed=1.0, kinematics="legs")


# -- obstacles ----------------------------------------------------------------------------------


def test_robots_are_obstacles_to_each_other_and_skipped_without_a_pose():
    c = Controller(ControllerParams(mode="guided", safety=False))  # the paper's APF between robots
    for rid, (a, b) in {"a": ((0, 0), (10, 0)), "b": ((1.0, 0.2), (1.0, 5.0))}.items():
        c.set_robot(rid, radius=0.2, max_speed=0.5)
        c.set_path(rid, np.array([a, b], float))
    both = c.step(0.0, {"a": pose(0, 0), "b": pose(1.0, 0.2)}, Tracks.empty(), 0.05)
    assert both.f_rep[0, 0] < 0  # b in front of a pushes it back
    alone = c.step(0.05, {"a": pose(0, 0)}, Tracks.empty(), 0.05)
    assert alone.ids == ["a"] and not alone.f_rep.any()
    # with the safety layer on, robot pairs are its job: their APF terms get robot_repulsion
    for gain in (0.0, 0.5):
        on = Controller(ControllerParams(mode="guided", robot_repulsion=gain))
        for rid, (a, b) in {"a": ((0, 0), (10, 0)), "b": ((1.0, 0.2), (1.0, 5.0))}.items():
            on.set_robot(rid, radius=0.2, max_speed=0.5)
            on.set_path(rid, np.array([a, b], float))
        out = on.step(0.0, {"a": pose(0, 0), "b": pose(1.0, 0.2)}, Tracks.empty(), 0.05)
        np.testing.assert_allclose(out.f_rep[0], gain * both.f_rep[0])


def test_elliptic_reacts_to_a_fast_obstacle_that_guided_does_not_see_yet():
    tr = Tracks(np.array([[6.0, 0.2]]), np.array([[-1.25, 0.0]]), 0.2, ["o1"])
    g = one_robot(mode="guided").step(0.0, {"r1": pose(0, 0, 0, 0.5, 0)}, tr, 0.05)
    e = one_robot(mode="elliptic").step(0.0, {"r1": pose(0, 0, 0, 0.5, 0)}, tr, 0.05)
    assert not g.f_rep.any()  # 5.6 m clearance > b = 3 m
    assert e.f_rep[0, 0] < 0 and e.f_escape[0, 1] < 0  # pushed back and sideways, away from y = 0.2


def test_grouped_worlds_do_not_interact():
    c = Controller(ControllerParams(mode="elliptic"))
    for g in (0, 1):
        c.set_robot(f"r{g}", radius=0.2, max_speed=0.5, group=g)
        c.set_path(f"r{g}", np.array([[0.0, 0.0], [10.0, 0.0]]))
    tr = Tracks(np.array([[1.0, 0.0]]), np.zeros((1, 2)), 0.2, ["o"], group=np.array([1]))
    out = c.step(0.0, {"r0": pose(0, 0), "r1": pose(0, 0)}, tr, 0.05)
    assert not out.f_rep[0].any() and out.f_rep[1, 0] < 0


def _batch(n, rng):
    pos = rng.uniform(0, 30, (n, 2))
    goal = rng.uniform(0, 30, (n, 2))
    wp = np.stack([pos, goal], 1)
    return RobotBatch(
        pos=pos,
        vel=rng.normal(0, 0.3, (n, 2)),
        yaw=np.zeros(n),
        radius=np.full(n, 0.2),
        max_speed=np.full(n, 0.5),
        diff_drive=np.zeros(n, bool),
        waypoints=wp,
        n_waypoints=np.full(n, 2),
        remaining=np.zeros((n, 2)),
        failed=np.zeros(n, bool),
        key=np.arange(n, dtype=np.int64),
    )


@pytest.mark.parametrize("mode", MODES)
def test_culled_and_dense_steps_agree_and_inputs_are_untouched(mode):
    rng = np.random.default_rng(4)
    robots = _batch(120, rng)
    tracks = Tracks(
        rng.uniform(0, 30, (60, 2)), rng.normal(0, 1.0, (60, 2)), 0.25, [f"t{k}" for k in range(60)]
    )
    state = ControllerState.initial(robots.pos, 0.0)
    before = robots.pos.copy(), tracks.pos.copy(), state.anchor_index.copy()
    p = ControllerParams(mode=mode)
    a = step(p, robots, state, tracks, t=0.0, dt=0.05, cull=True)
    b = step(p, robots, state, tracks, t=0.0, dt=0.05, cull=False)
    np.testing.assert_allclose(a.cmd_xy, b.cmd_xy, atol=1e-12)
    np.testing.assert_allclose(a.f_rep, b.f_rep, atol=1e-9, rtol=1e-9)
    np.testing.assert_array_equal(robots.pos, before[0])
    np.testing.assert_array_equal(tracks.pos, before[1])
    np.testing.assert_array_equal(state.anchor_index, before[2])


def test_pairs_finds_exactly_the_pairs_in_reach():
    rng = np.random.default_rng(7)
    pos = rng.uniform(0, 50, (300, 2))
    centre = rng.uniform(-5, 55, (200, 2))
    reach = rng.uniform(0.5, 6.0, 200)
    owner = np.full(200, -1)
    owner[:10] = np.arange(10)
    ii, jj = _pairs(pos, centre, reach, owner, True)
    d = np.hypot(*(pos[:, None, :] - centre[None, :, :]).transpose(2, 0, 1))
    want = {(i, j) for i, j in zip(*np.nonzero(d <= reach[None, :]), strict=True) if owner[j] != i}
    assert set(zip(ii.tolist(), jj.tolist(), strict=True)) == want


def test_static_field_pushes_off_walls():
    occ = np.zeros((40, 40), bool)
    occ[:, 20:] = True  # wall at x >= 2 m
    grid = OccupancyGrid(occ, resolution=0.1)
    c = one_robot(mode="guided", path=((1.72, 0.5), (1.72, 3.5)), grid=grid)
    out = c.step(0.0, {"r1": pose(1.72, 2.0)}, Tracks.empty(), 0.05)
    assert out.f_static[0, 0] < 0 and abs(out.f_static[0, 1]) < 1e-6


def test_predictive_commits_to_a_side_and_keeps_it():
    c = one_robot(mode="predictive", path=((0.0, 0.0), (30.0, 0.0)))
    side = []
    x = 0.0
    for k in range(40):
        tr = Tracks(np.array([[12.0 - 1.0 * 0.1 * k, 0.0]]), np.array([[-1.0, 0.0]]), 0.2, ["o1"])
        out = c.step(0.1 * k, {"r1": pose(x, 0.0, 0, 0.3, 0)}, tr, 0.1)
        x += 0.03
        if out.threat[0]:
            side.append(np.sign(out.cmd_xy[0, 1]))
    assert side and side[0] == -1.0  # head-on: pass right (-y for a robot driving +x)
    assert all(s <= 0 for s in side)


def test_predictive_replans_around_a_parked_obstacle_when_stuck():
    occ = np.zeros((30, 60), bool)
    occ[:12, 30:50] = True
    occ[18:, 30:50] = True  # a corridor y in [1.2, 1.8] m between x = 3 and 5 m
    grid = OccupancyGrid(occ, resolution=0.1)
    c = Controller(ControllerParams(mode="predictive", stuck_time=2.0), grid)
    c.set_robot("r1", radius=0.2, max_speed=0.5)
    c.set_path("r1", np.array([[0.3, 1.5], [5.5, 1.5]]))
    parked = Tracks(np.array([[1.2, 1.5]]), np.zeros((1, 2)), 0.4, ["box"])
    states, replans = [], []
    for k in range(40):
        out = c.step(0.1 * k, {"r1": pose(0.3, 1.5)}, parked, 0.1)
        states.append(out.state[0])
        replans += out.replan
    assert "stuck" in states or replans == ["r1"]
    assert replans == ["r1"]
    new = c.path("r1")
    assert np.allclose(new[0], [0.3, 1.5]) and np.allclose(new[-1], [5.5, 1.5])
    # the new path keeps clear of the parked box
    seg = np.linspace(new[:-1], new[1:], 50).reshape(-1, 2)
    assert (np.hypot(*(seg - [1.2, 1.5]).T) > 0.4).all()
