"""planning.evasion's wall-aware parts: the room along a direction, the capped escape, keep-right."""

from __future__ import annotations

import numpy as np

from planning.controller import ControllerParams, static_field
from planning.evasion import keep_right, limit_escape, room_along
from planning.scenario import grid_from_rects

P = ControllerParams(mode="predictive")


def wall_field():
    """A 10 x 6 m map, resolution 0.1 m, with a wall filling y < 1."""
    return static_field(grid_from_rects(10, 6, 0.1, (0, 0), [(0, 0, 10, 1)]))


def test_room_along_stops_at_the_margin_and_never_overshoots():
    f = wall_field()
    pos = np.array([[5.0, 3.0], [5.0, 3.0], [5.0, 1.25], [5.0, 1.25]])
    dirs = np.array([[0.0, -1.0], [0.0, 1.0], [0.0, -1.0], [0.0, 1.0]])
    room = room_along(f, pos, dirs, np.full(4, 0.2), margin=0.1, reach=5.0)
    # down: 3 - 1 (wall top) - 0.2 (radius) - 0.1 (margin) = 1.7 m, up to a resolution
    assert 1.6 <= room[0] <= 1.7
    assert room[1] == 5.0            # nothing above within reach (the map's edge is not a wall here)
    assert room[2] == 0.0            # already within the margin, towards the wall
    assert room[3] > 1.0             # within the margin, but moving away from the wall


def test_limit_escape_caps_the_sideways_speed_by_the_braking_room():
    f = wall_field()
    pos = np.array([[5.0, 1.6], [5.0, 4.0]])
    f_att = np.array([[1.0, 0.0], [1.0, 0.0]])
    u = np.array([[0.5, -0.8], [0.5, -0.8]])      # both dodge down, towards the wall
    out = limit_escape(P, f, pos, np.full(2, 0.2), np.full(2, 1.0), u, f_att, np.array([True, True]))
    room = 1.6 - 1.0 - 0.2 - 0.1
    assert out[0, 0] == 0.5 and -out[0, 1] <= np.sqrt(P.max_accel * room) + 1e-9
    assert np.allclose(out[1], u[1])                # 2.7 m of room: the escape is not limited
    # no walls, or nobody avoiding: unchanged
    assert limit_escape(P, None, pos, np.full(2, 0.2), np.full(2, 1.0), u, f_att, np.ones(2, bool)) is u
    assert limit_escape(P, f, pos, np.full(2, 0.2), np.full(2, 1.0), u, f_att, np.zeros(2, bool)) is u


def _pair(y1: float, v2: tuple[float, float]):
    pos = np.array([[2.0, 3.0], [6.0, y1]])
    f_att = np.array([[1.0, 0.0], [-1.0, 0.0]])
    u = np.array([[0.8, 0.0], [-0.8, 0.0]])
    opos, ovel = pos.copy(), np.array([[0.8, 0.0], list(v2)])
    ii, jj = np.array([0, 1]), np.array([1, 0])
    return pos, f_att, u, opos, ovel, ii, jj


def test_keep_right_biases_a_head_on_pair_to_their_rights_within_the_speed_limit():
    pos, f_att, u, opos, ovel, ii, jj = _pair(3.0, (-0.8, 0.0))
    out = keep_right(P, None, pos, np.full(2, 0.2), np.full(2, 0.8), u, f_att, np.ones(2, bool), ii, jj,
                     opos, ovel, np.full(2, 0.2), np.ones(2, bool))
    assert out[0, 1] < 0 < out[1, 1]                       # robot 0 drives +x: its right is -y
    assert np.all(np.hypot(out[:, 0], out[:, 1]) <= 0.8 + 1e-9)


def test_keep_right_leaves_robots_already_passing_apart_or_not_oncoming_alone():
    r = np.full(2, 0.2)
    # already 1 m apart laterally, the other on robot 0's left: more than r + r + gap
    pos, f_att, u, opos, ovel, ii, jj = _pair(4.0, (-0.8, 0.0))
    out = keep_right(P, None, pos, r, np.full(2, 0.8), u, f_att, np.ones(2, bool), ii, jj, opos, ovel, r,
                     np.ones(2, bool))
    assert np.allclose(out, u)
    # the other robot drives away from robot 0 (not oncoming): robot 0 keeps its line
    pos, f_att, u, opos, ovel, ii, jj = _pair(3.0, (0.8, 0.0))
    out = keep_right(P, None, pos, r, np.full(2, 0.8), u, f_att, np.ones(2, bool), ii, jj, opos, ovel, r,
                     np.ones(2, bool))
    assert np.allclose(out[0], u[0])
    # tracks are not robots: no keep-right against them
    pos, f_att, u, opos, ovel, ii, jj = _pair(3.0, (-0.8, 0.0))
    out = keep_right(P, None, pos, r, np.full(2, 0.8), u, f_att, np.ones(2, bool), ii, jj, opos, ovel, r,
                     np.zeros(2, bool))
    assert np.allclose(out, u)


def test_keep_right_stops_short_of_the_wall_on_the_right():
    f = wall_field()
    pos, f_att, u, opos, ovel, ii, jj = _pair(3.0, (-0.8, 0.0))
    y = 1.0 + 0.2 + P.keep_right_gap                        # robot 0 at the margin of the wall on its right
    pos[:, 1] = opos[:, 1] = y
    out = keep_right(P, f, pos, np.full(2, 0.2), np.full(2, 0.8), u, f_att, np.ones(2, bool), ii, jj,
                     opos, ovel, np.full(2, 0.2), np.ones(2, bool))
    assert out[0, 1] >= -1e-9                               # no sideways push into the wall
    assert out[1, 1] > 0.1                                  # the other one, with room, keeps its right
