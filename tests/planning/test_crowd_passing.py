"""Robots meeting in two-way aisles and at rack ends (issue 10, docs/crowd.md): the ``sightline`` stage of
the control law (on by default), the ``give_way`` stage (off by default), and two robots passing head-on in
aisles 1.6-2 m wide (both defaults)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from planning.control.giveway import give_way, pushing
from planning.control.sightline import in_sight
from planning.controller import ControllerParams, ControllerState, RobotBatch, Tracks, static_field, step
from planning.maps import load_map
from planning.scenario import RobotSpec, Scenario, grid_from_rects
from planning.simulate import plan_robot_path, run_scenario
from service.data import path as bundled_path

DT = 0.05
P = ControllerParams(mode="predictive")
GIVE_WAY = dataclasses.replace(P, give_way=True)   # off by default (docs/crowd.md)


@pytest.fixture(scope="module")
def warehouse():
    return load_map(bundled_path("warehouse"))


def _batch(pos, paths, vel=None) -> RobotBatch:
    n = len(pos)
    K = max(len(w) for w in paths)
    wp = np.zeros((n, K, 2))
    rem = np.zeros((n, K))
    for q, w in enumerate(paths):
        w = np.asarray(w, float)
        wp[q, :len(w)], wp[q, len(w):] = w, w[-1]
        seg = np.hypot(*np.diff(w, axis=0).T)
        rem[q, :len(w)] = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    vel = np.zeros((n, 2)) if vel is None else np.asarray(vel, float)
    return RobotBatch(pos=np.asarray(pos, float), vel=vel, yaw=np.zeros(n), radius=np.full(n, 0.25),
                      max_speed=np.full(n, 0.5), diff_drive=np.zeros(n, bool), waypoints=wp,
                      n_waypoints=np.array([len(w) for w in paths]), remaining=rem, failed=np.zeros(n, bool),
                      key=np.arange(n, dtype=np.int64))


def _drive(params, field, pos, path, anchor: int, seconds: float) -> np.ndarray:
    """One robot alone, the control law in closed loop (it drives exactly its command): its positions."""
    batch = _batch([pos], [path])
    st = dataclasses.replace(ControllerState.initial(batch.pos, 0.0), anchor_index=np.array([anchor]))
    out = [batch.pos[0].copy()]
    for k in range(int(round(seconds / DT))):
        res = step(params, batch, st, Tracks.empty(), t=k * DT, dt=DT, field=field)
        st = res.state
        batch = dataclasses.replace(batch, pos=batch.pos + res.cmd_xy * DT, vel=res.cmd_xy)
        out.append(batch.pos[0].copy())
    return np.asarray(out)


def test_in_sight_is_false_through_a_wall_and_true_beside_it():
    f = static_field(grid_from_rects(10, 6, 0.1, (0, 0), [(4, 0, 5, 4)]))
    pos = np.array([[2.0, 2.0], [2.0, 5.0], [2.0, 4.4], [2.0, 4.2]])
    tgt = np.array([[7.0, 2.0], [7.0, 5.0], [7.0, 4.4], [7.0, 4.2]])
    # through the wall; 1 m above it; 0.4 m above it (clear of 0.05); 0.2 m above it, not clear of 0.25
    assert in_sight(f, pos, tgt, 0.05).tolist() == [False, True, True, True]
    assert in_sight(f, pos, tgt, 0.25).tolist() == [False, True, True, False]


# `lifelong_run(warehouse, 60, 1800, coordination=False, seed=2)` (bench/traffic.py), r018 from 171 s: it
# came down the cross aisle east of a rack row (x <= 33.7, y 6.7-7.6) on its A* path (34.7, 9.23) ->
# (34.05, 6.55) -> (30.75, 4.55) -> ..., was within switch_radius of the corner waypoint (its anchor moved on
# to (30.75, 4.55), behind the rack), was pushed back up round the rack end by a robot coming out of the
# aisle below and slid west along the rack top at y = 8.12 for 30 s, its attraction pointing into the rack.
RACK_END_START = (34.7, 9.23)
RACK_END_GOAL = (21.35, 0.85)
PUSHED_TO = (33.1, 8.12)


def test_a_robot_pushed_back_behind_a_rack_end_aims_back_along_its_path(warehouse):
    f = static_field(warehouse)
    path = plan_robot_path(warehouse, RACK_END_START, RACK_END_GOAL, 0.25, P)
    assert len(path) >= 3 and np.allclose(path[1], (34.05, 6.55), atol=0.3)
    batch = _batch([PUSHED_TO], [path])
    st = dataclasses.replace(ControllerState.initial(batch.pos, 0.0), anchor_index=np.array([2]))
    off = step(dataclasses.replace(P, sightline=False), batch, st, Tracks.empty(), t=0.0, dt=DT, field=f)
    on = step(P, batch, st, Tracks.empty(), t=0.0, dt=DT, field=f)
    pos = np.asarray([PUSHED_TO])
    a_off, a_on = off.f_att[0], on.f_att[0]
    # off: the attraction points at the anchor through the rack; on: at a point in sight, back up the path
    assert not in_sight(f, pos, pos + a_off / np.hypot(*a_off) * 3.0, 0.05)[0]
    assert a_on[0] > 0 and a_on[1] < np.hypot(*a_on)            # east (back towards the corner)
    assert on.state.anchor_index[0] == 2                          # the anchor itself is not changed


def test_the_rack_end_scene_stalls_without_the_stage_and_clears_with_it(warehouse):
    """The scene above in closed loop, 20 s: without ``sightline`` the robot slides along the rack and
    stops short of its corner (what the lifelong run showed); with it, it rounds the rack end."""
    f = static_field(warehouse)
    path = plan_robot_path(warehouse, RACK_END_START, RACK_END_GOAL, 0.25, P)
    off = _drive(dataclasses.replace(P, sightline=False), f, PUSHED_TO, path, 2, 20.0)
    on = _drive(P, f, PUSHED_TO, path, 2, 20.0)
    below = path[2]                                                # (30.75, 4.55), past the corner
    assert off[:, 1].min() > 7.6                                   # never below the rack's top
    assert np.hypot(*(on[-1] - below)) < 0.5 or on[-1][0] < below[0]   # round the corner and on
    clear = f.distance_at(on) - 0.05 - 0.25
    assert clear.min() > 0.0                                       # the disc never touched the rack


def test_pushing_is_a_robot_carried_backwards_against_its_attraction():
    pos = np.array([[0.0, 0.0], [0.55, 0.0], [0.0, 3.0], [0.55, 3.0], [0.0, 6.0], [0.55, 6.0]])
    rad = np.full(6, 0.25)
    u = np.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.0, 0.0]])
    vel = np.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.0, 0.0]])
    # pair 0-1: 1 wants -x but moves +x (carried); 2-3: 3 wants +x too (following); 4-5: 5 stands
    f_att = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    i, j = np.array([0, 2, 4, 1]), np.array([1, 3, 5, 0])
    got = pushing(pos, rad, u, vel, f_att, np.ones(6, bool), i, j, 0.3)
    assert got.tolist() == [True, False, False, False]


def test_give_way_turns_the_part_towards_the_pushed_robot_to_the_right():
    pos = np.array([[0.0, 0.0], [0.55, 0.0]])
    u = np.array([[0.4, -0.2], [0.4, 0.0]])                     # robot 0 drives on and a little right
    c = SimpleNamespace(p=GIVE_WAY, n=2, pos=pos, rad=np.full(2, 0.25), u=u.copy(), vel=u.copy(),
                        f_att=np.array([[1.0, 0.0], [-1.0, 0.0]]), active=np.ones(2, bool),
                        ii=np.array([0, 1]), jj=np.array([1, 0]) + 3, owner=np.array([-1, -1, -1, 0, 1]))
    give_way(c)
    assert c.giving_way.tolist() == [True, False]
    # the 0.4 m/s towards robot 1 (+x) now goes to robot 0's right of the line of centres (-y)
    assert np.allclose(c.u[0], [0.0, -0.6]) and np.allclose(c.u[1], u[1])
    off = SimpleNamespace(**{**vars(c), "p": P, "u": u.copy()})
    give_way(off)
    assert not off.giving_way.any() and np.array_equal(off.u, u)


@pytest.mark.parametrize("width", [1.6, 2.0])
def test_two_robots_head_on_in_a_two_way_aisle_pass_promptly_without_contact(width):
    """Two robots swap the ends of a 10 m aisle wide enough for two (1.6 and 2 m between the walls):
    both arrive within 10 % of the time the aisle takes alone at full speed (20 s), none touches."""
    L = 12.0
    grid = grid_from_rects(L, 6.0, 0.1, (0, 0), [(0, 0, L, 3 - width / 2), (0, 3 + width / 2, L, 6)])
    robots = (RobotSpec("east", (1.0, 3.0), (11.0, 3.0), 0.5, 0.25),
              RobotSpec("west", (11.0, 3.0), (1.0, 3.0), 0.5, 0.25))
    sc = Scenario("head-on", grid, DT, 40.0, "predictive", 20.0, {}, robots)
    res = run_scenario(sc, coordination=False)
    for m in res.robots:
        assert m.reached and not m.collided, (m.id, res.final_state)
        assert m.time_to_goal < 1.1 * 10.0 / 0.5
        assert m.min_separation > 0.0 and m.min_clearance > 0.0


def _drive_all(params, field, pos, paths, vel, seconds: float) -> np.ndarray:
    """Robots in closed loop (each drives exactly its command): positions (T, N, 2)."""
    batch = _batch(pos, paths, vel)
    st = ControllerState.initial(batch.pos, 0.0)
    out = [batch.pos.copy()]
    for k in range(int(round(seconds / DT))):
        res = step(params, batch, st, Tracks.empty(), t=k * DT, dt=DT, field=field)
        st = res.state
        batch = dataclasses.replace(batch, pos=batch.pos + res.cmd_xy * DT, vel=res.cmd_xy)
        out.append(batch.pos.copy())
    return np.asarray(out)


# `lifelong_run(warehouse, 60, 1800, coordination=False, seed=1)`, r025 from 1404 s: pushed out of its cross
# aisle into a 2 m two-way aisle, it stood in front of r050, which drove east side by side with r030 (on
# r050's right): the safety layer kept r025 moving east ahead of r050 at 0.5 m/s, 11 m down the aisle
# against its attraction. The scene in a straight 2 m aisle: robot 1 wants west and is being carried east.
AISLE_PUSH = ([(5.0, 3.35), (5.55, 3.35), (5.0, 2.75)],
              [[(5.0, 3.35), (18.0, 3.35)], [(5.55, 3.35), (1.0, 3.35)], [(5.0, 2.75), (18.0, 2.75)]],
              [(0.5, 0.0), (0.5, 0.0), (0.5, 0.0)])


def test_a_robot_carried_down_a_two_way_aisle_is_let_past():
    f = static_field(grid_from_rects(20, 6, 0.1, (0, 0), [(0, 0, 20, 2.0), (0, 4.0, 20, 6)]))
    off = _drive_all(P, f, *AISLE_PUSH, 20.0)
    on = _drive_all(GIVE_WAY, f, *AISLE_PUSH, 20.0)
    assert off[-1, 1, 0] > 12.0                     # without the stage: carried 7+ m the wrong way
    assert on[:, 1, 0].max() < 6.0                  # with it: let past at once ...
    assert on[-1, 1, 0] < 2.0                       # ... and at its goal's end of the aisle in 20 s
    assert on[-1, 0, 0] > 14.0 and on[-1, 2, 0] > 14.0
    for a, b in ((0, 1), (0, 2), (1, 2)):
        assert (np.hypot(*(on[:, a] - on[:, b]).T) - 0.5).min() > 0.0     # no contact
    assert (f.distance_at(on.reshape(-1, 2)) - 0.05 - 0.25).min() > 0.0    # nor with a wall
