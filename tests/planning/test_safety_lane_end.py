"""A walker turning round at its lane's end: the safety layer guards its return (`planning.track_turns`).

Cut from the walker run ``runw.py warehouse 1 0 1800`` (60 robots, 8 walkers at 0.5-1.5 m/s, coordination
off, main 5668d73; docs/obstacles.md "Walker contacts on the per-robot goal draw, traced", contact r036 x o8
at 448.75 s): at 446.0 s r036 stood at (34.01, 3.86), 0.6 m west of the east lane x = 34.6, with its goal
to the south-east, across the lane. Walker o8 (1.5 m/s) came south, 1.1 m to its north-east, towards the
lane's end at y = 2.0, 1.5 m before the south wall, where it turned round at 448.0 s. The constant-velocity
prediction had it walk on into the wall: the robot followed it towards the lane's end, and the walker's
return came at it faster than one tick's acceleration could take it out of the way.

The per-robot test (`planning.track_turns.image_pairs`) is cut from the graze the first form of the image
made (every robot paired with every image; ``runw.py narrow 1 1 1800`` with ``safety_track_turns`` on at
1c62679, contact r059 x o6 at 1487.2 s, docs/obstacles.md "(laneend2)"): r059 stood on the cross aisle
x = 8.95's line 0.3 m beyond its north end (y = 23.1), ahead of o6 coming north at 1.21 m/s 2.5 m behind.
The image, clipped at the north wall 1 m beyond the robot, walked south at it, and the layer drove the
robot south, towards o6, which reached its turn beside it.
"""

from __future__ import annotations

import numpy as np
import pytest

import planning.safety as safety
from bench.traffic import lifelong_map
from planning.control.batch import Tracks
from planning.control.field import StaticField, static_field
from planning.maps import load_map
from planning.scenario import ObstacleSpec, RobotSpec, Scenario
from planning.simulate import SIM_STATES, run_scenario
from planning.track_turns import IMAGE_SUFFIX, TURN_REACH, image_pairs, turn_images, with_turns
from planning.traffic.instances import WAREHOUSE

LANE = ((34.6, 2.0), (34.6, 23.0))   # the east lane, walked south first (bench.traffic's lanes)
START, GOAL = (34.007, 3.861), (36.5, 2.5)
WALKER = (34.6, 5.0)


@pytest.fixture(scope="module")
def grid():
    return load_map(str(WAREHOUSE))   # bench.traffic's warehouse (`lifelong_map("warehouse")`)


def _scene(grid, **params):
    walker = ObstacleSpec("o8", 0.3, start=WALKER, waypoints=LANE, speed=1.5, loop=True)
    robot = RobotSpec("r036", START, GOAL, 0.5, 0.25)
    res = run_scenario(Scenario("a lane's end", grid, 0.05, 14.0, "predictive", 20.0, params, (robot,),
                                (walker,)))
    log = res.log
    gap = np.hypot(*(log.track_pos[:, 0] - log.pos[:, 0]).T) - 0.55
    reached = np.flatnonzero(log.state[:, 0] == SIM_STATES.index("reached"))
    return res, gap, (float(log.t[reached[0]]) if len(reached) else None)


def test_a_robot_behind_a_walker_at_its_lanes_end_keeps_clear_of_its_return(grid):
    res, gap, t_goal = _scene(grid, safety_track_turns=True)
    assert gap.min() > 0.0, f"the walker touched the robot: {gap.min():.3f} m"
    assert res.robots[0].obstacle_collisions == 0 and res.robots[0].wall_collisions == 0
    assert gap.min() < 0.2                           # the walker did come back by it
    assert t_goal is not None and t_goal < 13.0      # and it crossed behind the return: 10.8 s


def test_with_the_constant_velocity_prediction_it_drives_into_the_return(grid):
    # main's prediction: the robot follows the walker towards the lane's end and is struck on its return
    res, gap, _ = _scene(grid, safety_track_turns=False)
    assert gap.min() < 0.0
    assert res.robots[0].obstacle_collisions > 0


def _thin_wall(res=0.1):
    """A field 10 m x 2 m with one blocked column of cells at x = 5.0-5.1 m and free floor either side."""
    W, H = 100, 20
    dist = np.tile(np.abs(np.arange(W) - 50) * res, (H, 1)).astype(float)
    return StaticField(dist, np.zeros((H, W, 2)), (0.0, 0.0), res)


def test_an_image_walks_back_from_the_turn_before_the_wall():
    field = _thin_wall()
    # heading +x at 1 m/s from x = 2.5: its disc (0.3 m) touches the wall's nearest cell row ~2.2 m on
    tr = Tracks([(2.5, 1.0), (2.5, 1.0), (2.5, 1.0)], [(1.0, 0.0), (-1.0, 0.0), (0.0, 0.0)], 0.3,
                ["e", "w", "still"], group=np.array([3, 4, 5]))
    out = with_turns(tr, field, 2.0, reach=1.0)
    assert out.ids == ["e", "w", "still", "e" + IMAGE_SUFFIX]   # only the one heading at a wall within reach
    assert out.group.tolist() == [3, 4, 5, 3] and out.radius[-1] == 0.3
    np.testing.assert_allclose(out.vel[-1], (-1.0, 0.0))       # walking back along the same line
    assert out.pos[-1, 1] == 1.0
    # the disc touches at x ~ 4.7 (hit ~ 2.2 m): the turn 1 m before it, the image as far beyond the turn
    # as the track is before it: 2.5 + 2 (2.2 - 1.0) = 4.9, within a cell
    assert 4.7 <= out.pos[-1, 0] <= 5.0
    # beyond reach + speed * horizon no image: 2.2 m > 0.1 + 1 * 2
    assert len(with_turns(tr, field, 2.0, reach=0.1)) == 3
    # within the reach of the wall it may turn now: the image starts at the track
    near = with_turns(tr, field, 2.0, reach=TURN_REACH + 1.0)
    np.testing.assert_allclose(near.pos[-1], (2.5, 1.0))


def test_the_image_is_clipped_at_the_wall_never_beyond_it():
    # the mirror of a turn 0.1 m before the wall would lie 2 (2.2 - 0.1) = 4.2 m on, behind the thin wall
    # in the free floor beyond (x ~ 6.7): clipped at the wall, where the track's disc touches it
    tr = Tracks([(2.5, 1.0)], [(1.0, 0.0)], 0.3, ["e"])
    out = with_turns(tr, _thin_wall(), 3.0, reach=0.1)
    assert len(out) == 2 and 4.6 <= out.pos[1, 0] <= 4.8


def test_the_east_lanes_walker_gets_its_image_at_the_lanes_end(grid):
    # o8 3.5 m north of the lane's end (y = 2.0), the south wall's cells from y = 0.3: the disc touches at
    # y ~ 0.65, the turn TURN_REACH before it (y ~ 2.15), the image as far beyond: y ~ 0.8, walking north
    out = with_turns(Tracks([(34.6, 3.5)], [(0.0, -1.5)], 0.3, ["o8"]), static_field(grid), 2.0)
    assert out.ids == ["o8", "o8" + IMAGE_SUFFIX]
    assert out.pos[1, 0] == pytest.approx(34.6) and 0.6 <= out.pos[1, 1] <= 1.0
    np.testing.assert_allclose(out.vel[1], (0.0, 1.5))


def test_no_wall_ahead_no_field_no_tracks_leave_the_tracks_as_they_are(grid):
    field = static_field(grid)
    tr = Tracks([(34.6, 12.0)], [(0.0, 1.0)], 0.3, ["o"])
    assert with_turns(tr, field, 2.0) is tr
    assert with_turns(tr, None, 2.0) is tr
    empty = Tracks.empty()
    assert with_turns(empty, field, 2.0) is empty


# ---- a robot ahead of the walker, between it and the wall: no image (cut from r059 x o6, narrow s1 c1)
NORTH_LANE = ((8.95, 23.1), (8.95, 1.85))    # o6's lane (the second round of lanes: walked north first)
R059, O6 = (8.998, 23.414), (8.95, 20.914)   # 1485.7 s: on the line, 0.3 m beyond its end; o6 2.5 m behind


@pytest.fixture(scope="module")
def narrow():
    return lifelong_map("narrow 0.9 m aisles")[0]


def _ahead_scene(grid, goal):
    speed = float(np.linspace(0.5, 1.5, 8)[5])   # o6: the bench's sixth of eight walker speeds, 1.21 m/s
    walker = ObstacleSpec("o6", 0.3, start=O6, waypoints=NORTH_LANE, speed=speed, loop=True)
    robot = RobotSpec("r059", R059, goal, 0.5, 0.25)
    res = run_scenario(Scenario("ahead of a walker at its lane's end", grid, 0.05, 4.0, "predictive", 20.0,
                                {"safety_track_turns": True}, (robot,), (walker,)))
    gap = np.hypot(*(res.log.track_pos[:, 0] - res.log.pos[:, 0]).T) - 0.55
    return res, gap


@pytest.mark.parametrize("goal", [(5.0, 22.6), (6.0, 23.5), (3.0, 22.5)])
def test_a_robot_ahead_of_the_walker_is_not_pressed_into_it_by_the_image(narrow, goal):
    res, gap = _ahead_scene(narrow, goal)
    # the walker alone guards it: out of the line to the east, 0.40 m clear as the walker turns round
    assert gap.min() > 0.3, f"gap {gap.min():.3f} m"
    assert res.robots[0].obstacle_collisions == 0 and res.robots[0].wall_collisions == 0


def test_with_the_image_paired_with_every_robot_it_is_pressed_into_the_walker(narrow, monkeypatch):
    # session 15's image (every robot paired with it): clipped at the wall 1 m north of the robot and
    # walking back at it, it drove the robot south, towards the walker, which turned round beside it
    # (the layer without ``turn_src``: the images are tracks like any other, paired with every robot)
    real = safety.safe_commands
    monkeypatch.setattr(safety, "safe_commands", lambda *a: real(*a[:9]))
    res, gap = _ahead_scene(narrow, (5.0, 22.6))
    assert gap.min() < 0.0
    assert res.robots[0].obstacle_collisions > 0


def test_image_pairs_drops_the_robots_ahead_of_the_track_only():
    # a track at the origin walking +y towards a wall: robot 0 ahead of it, robot 1 behind, robot 2 abreast
    # (not ahead: it keeps the image); pairs (by robot): 0 -> track 0 and the image (track 1), 1 -> the
    # image and robot 0 (neighbour index m + 0), 2 -> the image
    pos = np.array([[0.3, 1.0], [0.2, -1.0], [0.6, 0.0]])
    tpos, tvel, m = np.array([[0.0, 0.0], [0.0, 3.0]]), np.array([[0.0, 1.2], [0.0, -1.2]]), 2
    start, jj = np.array([0, 2, 4, 5]), np.array([0, 1, 1, 2, 1])
    resp, tau = np.array([1.0, 1.0, 1.0, 0.5, 1.0]), np.array([2.0, 2.5, 2.5, 2.0, 3.0])
    st, j2, r2, t2, nmax = image_pairs(pos, start, jj, resp, tau, m, np.array([0]), tpos, tvel)
    assert st.tolist() == [0, 1, 3, 4] and j2.tolist() == [0, 1, 2, 1] and nmax == 2
    assert r2.tolist() == [1.0, 1.0, 0.5, 1.0] and t2.tolist() == [2.0, 2.5, 2.0, 3.0]


def test_turn_images_names_each_images_track(grid):
    tr = Tracks([(34.6, 12.0), (34.6, 3.5)], [(0.0, 1.0), (0.0, -1.5)], 0.3, ["mid", "o8"])
    out, src = turn_images(tr, static_field(grid), 2.0)
    assert out.ids == ["mid", "o8", "o8" + IMAGE_SUFFIX] and src.tolist() == [1]
    same, none = turn_images(tr, None, 2.0)
    assert same is tr and len(none) == 0
