"""Line of sight (exact, corners included) and the pruning of A* paths."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from planning import InvalidRequest, OccupancyGrid, invalid_waypoints, line_of_sight, path_length, plan, prune
from planning.prune import PRUNE_METHODS

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def touches(a, b, cell) -> bool:
    """Exact test: does the segment between the centres of a and b meet the closed square of cell?"""
    x0, y0 = Fraction(2 * a[0] + 1, 2), Fraction(2 * a[1] + 1, 2)
    dx, dy = b[0] - a[0], b[1] - a[1]
    lo, hi = Fraction(0), Fraction(1)
    for p0, d, c in ((x0, dx, cell[0]), (y0, dy, cell[1])):
        if d == 0:
            if not c <= p0 <= c + 1:
                return False
            continue
        t0, t1 = (c - p0) / d, (c + 1 - p0) / d
        lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
    return lo <= hi


def reference_los(occ: np.ndarray, a, b) -> bool:
    jj, ii = np.nonzero(occ)
    return not any(touches(a, b, (int(i), int(j))) for i, j in zip(ii, jj, strict=True))


@st.composite
def grids(draw, max_side=12):
    h = draw(st.integers(1, max_side))
    w = draw(st.integers(1, max_side))
    density = draw(st.sampled_from([0.0, 0.1, 0.25, 0.4]))
    seed = draw(st.integers(0, 2**32 - 1))
    occ = np.random.default_rng(seed).random((h, w)) < density
    return OccupancyGrid(occ)


def cell(draw, g):
    return (draw(st.integers(0, g.width - 1)), draw(st.integers(0, g.height - 1)))


# -- line of sight -------------------------------------------------------------------


@SETTINGS
@given(data=st.data())
def test_line_of_sight_matches_exact_geometry(data):
    g = data.draw(grids())
    a, b = cell(data.draw, g), cell(data.draw, g)
    expected = reference_los(g.occupied, a, b)
    assert line_of_sight(g, a, b) is expected
    assert line_of_sight(g, b, a) is expected


def grid_with(w, h, blocked):
    occ = np.zeros((h, w), bool)
    for i, j in blocked:
        occ[j, i] = True
    return OccupancyGrid(occ)


@pytest.mark.parametrize(("blocked", "a", "b", "clear"), [
    # the diagonal (0,0)-(2,2) passes exactly through the corners (1,1) and (2,2):
    # each of the four cells around a corner is touched
    ([(1, 0)], (0, 0), (2, 2), False),
    ([(0, 1)], (0, 0), (2, 2), False),
    ([(2, 1)], (0, 0), (2, 2), False),
    ([(2, 0)], (0, 0), (2, 2), True),
    # (0,0)-(3,1) passes exactly through the corner point (2, 1)
    ([(2, 0)], (0, 0), (3, 1), False),
    ([(1, 1)], (0, 0), (3, 1), False),
    ([(2, 1)], (0, 0), (3, 1), False),
    ([(0, 1)], (0, 0), (3, 1), True),
    ([(3, 0)], (0, 0), (3, 1), True),
    # (0,0)-(2,1) crosses y = 1 at x = 1.5, the middle of an edge: (1,1) is entered, (0,1) not
    ([(1, 1)], (0, 0), (2, 1), False),
    ([(0, 1)], (0, 0), (2, 1), True),
    ([(2, 0)], (0, 0), (2, 1), True),
    # straight runs along a row only see that row
    ([(2, 1)], (0, 0), (4, 0), True),
    ([(2, 0)], (0, 0), (4, 0), False),
    # end cells count
    ([(0, 0)], (0, 0), (3, 0), False),
    ([(3, 0)], (0, 0), (3, 0), False),
    ([], (1, 1), (1, 1), True),
])
def test_line_of_sight_hand_cases(blocked, a, b, clear):
    g = grid_with(5, 4, blocked)
    assert line_of_sight(g, a, b) is clear
    assert reference_los(g.occupied, a, b) is clear


def test_line_of_sight_off_the_grid_is_false():
    g = grid_with(3, 3, [])
    assert not line_of_sight(g, (0, 0), (3, 0))
    assert not line_of_sight(g, (-1, 0), (2, 2))


def test_line_of_sight_uses_the_inflated_grid_and_unknown_cells():
    occ = np.zeros((5, 7), bool)
    occ[4, 3] = True  # top row; a radius of 2 cells reaches row 2 below it
    g = OccupancyGrid(occ, resolution=0.5)
    assert line_of_sight(g, (0, 2), (6, 2))
    assert not line_of_sight(g, (0, 2), (6, 2), robot_radius=1.0)
    unk = np.zeros((5, 7), bool)
    unk[2, 3] = True
    gu = OccupancyGrid(np.zeros((5, 7), bool), unknown=unk)
    assert not line_of_sight(gu, (0, 2), (6, 2))
    assert line_of_sight(gu, (0, 2), (6, 2), allow_unknown=True)


# -- pruning A* paths ----------------------------------------------------------------


def is_subsequence(sub, seq) -> bool:
    it = iter(seq)
    return all(any(c == s for s in it) for c in sub)


@SETTINGS
@given(data=st.data(), radius=st.sampled_from([0.0, 0.0, 1.0]))
def test_pruned_paths_are_valid_shorter_subsequences(data, radius):
    g = data.draw(grids(max_side=16))
    a, b = cell(data.draw, g), cell(data.draw, g)
    res = plan(g, a, b, robot_radius=radius)
    # an unreachable pair is no case for pruning: discarded (counted by hypothesis), never passed
    assume(res.ok)
    lengths = {}
    for method in PRUNE_METHODS:
        p = prune(g, res.path, radius, method=method)
        assert p[0] == res.path[0] and p[-1] == res.path[-1]
        assert is_subsequence(p, res.path)
        assert all(line_of_sight(g, u, v, robot_radius=radius) for u, v in zip(p, p[1:], strict=False))
        lengths[method] = path_length(p)
        assert lengths[method] <= res.length + 1e-9
    # "shortest" is the best sub-sequence, so no other method beats it
    assert lengths["shortest"] <= min(lengths.values()) + 1e-9


def test_prune_example_on_an_open_grid_and_around_a_wall():
    g = OccupancyGrid(np.zeros((4, 8), bool))
    res = plan(g, (0, 0), (7, 3))
    assert prune(g, res.path) == [(0, 0), (7, 3)]
    occ = np.zeros((5, 5), bool)
    occ[0:4, 2] = True  # wall in column 2, open at the top row
    g = OccupancyGrid(occ)
    res = plan(g, (0, 0), (4, 0))
    p = prune(g, res.path)
    assert p[0] == (0, 0) and p[-1] == (4, 0) and len(p) >= 3
    assert all(line_of_sight(g, u, v) for u, v in zip(p, p[1:], strict=False))


def test_greedy_stops_at_the_first_hidden_waypoint_and_farthest_does_not():
    # a detour over the blocked cell (3, 1): from (0,0), (3,2) is in sight, (4,2) and (5,1)
    # are hidden behind (3,1), the goal (6,0) is in sight again along row 0
    g = grid_with(7, 3, [(3, 1)])
    path = [(0, 0), (1, 1), (2, 2), (3, 2), (4, 2), (5, 1), (6, 0)]
    assert prune(g, path, method="greedy") == [(0, 0), (3, 2), (6, 0)]
    assert prune(g, path, method="farthest") == [(0, 0), (6, 0)]
    assert prune(g, path, method="shortest") == [(0, 0), (6, 0)]


def test_short_paths_are_returned_unchanged():
    g = grid_with(3, 3, [])
    assert prune(g, []) == []
    assert prune(g, [(1, 1)]) == [(1, 1)]
    assert prune(g, [(0, 0), (2, 2)]) == [(0, 0), (2, 2)]
    assert prune(g, np.array([[0, 0], [1, 1], [2, 2]])) == [(0, 0), (2, 2)]


def test_a_hidden_step_of_the_input_is_kept():
    g = grid_with(3, 3, [(1, 1)])
    path = [(0, 0), (2, 2), (2, 1)]  # the first step crosses the blocked cell
    for method in PRUNE_METHODS:
        assert prune(g, path, method=method) == path


@pytest.mark.parametrize(("path", "message"), [
    ([(0, 0), (3, 0)], r"path\[1\] = \(3, 0\) is outside the 3 x 3 map"),
    ([(0, 0), (-1, 0)], r"path\[1\] = \(-1, 0\) is outside"),
    ([(0, 0), (0.5, 0)], r"path\[1\] = \(0.5, 0.0\) is not an integer cell"),
    ([(0, 0, 0)], r"sequence of \(i, j\) cells, got shape \(1, 3\)"),
    ([("a", 0)], r"sequence of \(i, j\) cells"),
])
def test_prune_rejects_bad_paths(path, message):
    with pytest.raises(InvalidRequest, match=message):
        prune(grid_with(3, 3, []), path)


def test_prune_rejects_an_unknown_method():
    with pytest.raises(InvalidRequest, match="prune method must be one of greedy, farthest, shortest"):
        prune(grid_with(3, 3, []), [(0, 0), (1, 1), (2, 2)], method="theta")


def test_invalid_waypoints_matches_the_definition_on_random_paths():
    """Off-grid or blocked waypoints, and valid ones reached from a valid one by a hidden step."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        grid = OccupancyGrid(rng.random((9, 11)) < 0.25)
        path = [tuple(c) for c in rng.integers(-1, 12, size=(8, 2)).tolist()]
        blocked = grid.inflated(0.0)
        bad = [not grid.in_bounds(*c) or bool(blocked[c[1], c[0]]) for c in path]
        for k in range(1, len(path)):  # in order: a waypoint already invalid reports no further step
            bad[k] = bad[k] or (not bad[k - 1] and not line_of_sight(grid, path[k - 1], path[k]))
        expected = [k for k, b in enumerate(bad) if b]
        assert invalid_waypoints(grid, path) == expected
