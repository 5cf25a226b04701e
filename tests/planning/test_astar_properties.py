"""Property tests: plan() against scipy's Dijkstra with the same move rules, on random small grids."""

from __future__ import annotations

import numpy as np
from _gridgraph import assert_legal_path, dijkstra_length, steps_length
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planning import OccupancyGrid, plan, prepare

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def problems(draw):
    h = draw(st.integers(1, 12))
    w = draw(st.integers(1, 12))
    density = draw(st.sampled_from([0.0, 0.1, 0.25, 0.4, 0.55]))
    bits = draw(st.lists(st.floats(0, 1, exclude_max=True), min_size=h * w, max_size=h * w))
    occ = np.array(bits).reshape(h, w) < density
    free = np.argwhere(~occ)
    if len(free) == 0:
        occ[0, 0] = False
        free = np.argwhere(~occ)
    a = draw(st.integers(0, len(free) - 1))
    b = draw(st.integers(0, len(free) - 1))
    return occ, (int(free[a][1]), int(free[a][0])), (int(free[b][1]), int(free[b][0]))


@SETTINGS
@given(problems(), st.sampled_from(["jps", "astar"]), st.sampled_from(["euclidean", "octile"]))
def test_length_equals_dijkstra_and_moves_are_legal(problem, method, heuristic):
    occ, start, goal = problem
    expected = dijkstra_length(occ, start, goal)
    r = plan(OccupancyGrid(occ), start, goal, method=method, heuristic=heuristic)
    if np.isinf(expected):
        assert r.status == "NO_VALID_PATH" and r.path == []
    else:
        assert r.status == "OK"
        assert abs(r.length - expected) < 1e-9
        assert abs(steps_length(r.path) - expected) < 1e-9
        assert_legal_path(occ, r.path, start, goal)


@SETTINGS
@given(problems())
def test_landmarks_keep_lengths_exact(problem):
    occ, start, goal = problem
    g = OccupancyGrid(occ)
    prepare(g, landmarks=3)
    expected = dijkstra_length(occ, start, goal)
    r = plan(g, start, goal)
    if np.isinf(expected):
        assert r.status == "NO_VALID_PATH"
    else:
        assert r.status == "OK" and abs(r.length - expected) < 1e-9
        assert_legal_path(occ, r.path, start, goal)
