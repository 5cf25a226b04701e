"""plan(): status codes, budgets, frames, inflation, concurrency, warm-up (docs/architecture.md section 3)."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from _gridgraph import assert_legal_path, dijkstra_length, steps_length

import planning
from planning import InvalidRequest, OccupancyGrid, load_map, plan, prepare, warmup
from planning import astar as astar_module
from planning.movingai import hardest, load_scenarios

DATA = Path(__file__).resolve().parents[1] / "data" / "movingai"


@pytest.fixture(scope="module")
def maze():
    return load_map(DATA / "maze512-1-0.map")


@pytest.fixture(scope="module")
def maze_hardest(maze):
    return hardest(load_scenarios(DATA / "maze512-1-0.map.scen"), 1)[0]


@pytest.fixture
def walled():
    """7 x 5 map with a wall at column 3 open only at row 4 (top), and an island at (6, 0)."""
    occ = np.zeros((5, 7), bool)
    occ[0:4, 3] = True
    occ[0, 5] = True
    occ[1, 5:7] = True
    return OccupancyGrid(occ)


def test_open_grid_diagonal_then_straight():
    r = plan(OccupancyGrid(np.zeros((3, 4), bool)), (0, 0), (3, 2))
    assert r.ok and r.status == "OK"
    assert r.length == pytest.approx(2 * math.sqrt(2) + 1)
    assert r.path[0] == (0, 0) and r.path[-1] == (3, 2) and len(r.path) == 4


def test_around_a_wall_is_shortest(walled):
    r = plan(walled, (0, 0), (6, 3))
    assert r.status == "OK"
    assert_legal_path(walled.occupied, r.path, (0, 0), (6, 3))
    assert r.length == pytest.approx(dijkstra_length(walled.occupied, (0, 0), (6, 3)))
    assert r.length == pytest.approx(steps_length(r.path))


@pytest.mark.parametrize("start, goal, status", [
    ((-1, 0), (1, 1), "START_OUTSIDE_MAP"),
    ((0, 5), (1, 1), "START_OUTSIDE_MAP"),
    ((0, 0), (7, 0), "GOAL_OUTSIDE_MAP"),
    ((0, 0), (0.5, 1), "GOAL_OUTSIDE_MAP"),
    ((3, 0), (1, 1), "START_OCCUPIED"),
    ((0, 0), (3, 2), "GOAL_OCCUPIED"),
    ((0, 0), (6, 0), "NO_VALID_PATH"),
])
def test_status_codes(walled, start, goal, status):
    r = plan(walled, start, goal)
    assert r.status == status
    assert r.path == [] and r.length == 0.0 and not r.ok
    assert r.detail


def test_unreachable_goal_is_answered_without_search(walled, monkeypatch):
    def no_search(*args, **kwargs):
        raise AssertionError("searched although the components differ")

    monkeypatch.setattr(astar_module._jps, "search", no_search)
    r = plan(walled, (0, 0), (6, 0))
    assert r.status == "NO_VALID_PATH" and r.expansions == 0
    assert "component" in r.detail


def test_search_itself_reports_exhaustion(walled):
    # Bypass the component shortcut: the kernel must also end with "no path".
    prep = astar_module._prepared(walled, 0.0, False)
    W2 = walled.width + 2
    code, *_ = astar_module._search(prep, W2, 1 * W2 + 1, 1 * W2 + 7, jps=True, heur=0, deadline=None,
                                    max_expansions=None)
    assert code == astar_module._jps.EXHAUSTED


def test_start_equals_goal_is_a_one_point_path(walled):
    r = plan(walled, (1, 1), (1, 1))
    assert r.status == "OK" and r.path == [(1, 1)] and r.length == 0.0
    assert plan(walled, (3, 1), (3, 1)).status == "START_OCCUPIED"


def test_timeout_stops_the_search_early(maze, maze_hardest):
    s = maze_hardest
    full = plan(maze, s.start, s.goal)
    assert full.status == "OK"
    r = plan(maze, s.start, s.goal, timeout_ms=1e-3)
    assert r.status == "TIMEOUT" and r.path == []
    assert 0 < r.expansions < full.expansions
    assert plan(maze, s.start, s.goal, timeout_ms=1e6).length == pytest.approx(s.optimal, abs=1e-6)


def test_expansion_budget(maze, maze_hardest):
    s = maze_hardest
    full = plan(maze, s.start, s.goal)
    r = plan(maze, s.start, s.goal, max_expansions=10)
    assert r.status == "TIMEOUT" and r.expansions == 10
    ok = plan(maze, s.start, s.goal, max_expansions=full.expansions)
    assert ok.status == "OK" and ok.length == pytest.approx(full.length)
    assert plan(maze, s.start, s.goal, max_expansions=full.expansions - 1).status == "TIMEOUT"
    both = plan(maze, s.start, s.goal, max_expansions=50, timeout_ms=1e6)
    assert both.status == "TIMEOUT" and both.expansions == 50


def test_world_frame_with_resolution_and_origin():
    occ = np.zeros((6, 8), bool)
    occ[1:6, 4] = True
    g = OccupancyGrid(occ, resolution=0.25, origin=(-3.0, 2.0))
    start = g.cell_to_world(1, 4)
    goal = g.cell_to_world(7, 4)
    r = plan(g, start, goal, frame="world")
    c = plan(g, (1, 4), (7, 4))
    assert r.status == "OK" and r.frame == "world"
    assert r.path == c.path
    assert r.length == pytest.approx(c.length * 0.25)
    assert r.path[0] == (1, 4) and r.path[-1] == (7, 4)
    # any point inside the cell maps to it; outside the map is a status
    assert plan(g, (start[0] + 0.1, start[1] - 0.1), goal, frame="world").path[0] == (1, 4)
    assert plan(g, (-3.01, 2.5), goal, frame="world").status == "START_OUTSIDE_MAP"
    assert plan(g, start, (-1.0, 3.6), frame="world").status == "GOAL_OUTSIDE_MAP"


def test_robot_radius_inflates_the_map():
    occ = np.zeros((9, 9), bool)
    occ[4, :] = True
    occ[4, 4] = False  # a one-cell gap in a wall across the map
    g = OccupancyGrid(occ, resolution=0.1)
    assert plan(g, (4, 1), (4, 7)).status == "OK"
    # 0.05 m: the gap cell's centre is 0.1 m from the wall cells: still free
    assert plan(g, (4, 1), (4, 7), robot_radius=0.05).status == "OK"
    r = plan(g, (4, 1), (4, 7), robot_radius=0.1)
    assert r.status == "NO_VALID_PATH"
    # (2, 3) is 0.1 m from the wall cell (2, 4): blocked for a 0.1 m robot, free for a point
    assert plan(g, (2, 3), (4, 7), robot_radius=0.1).status == "START_OCCUPIED"
    assert plan(g, (4, 1), (2, 5), robot_radius=0.1).status == "GOAL_OCCUPIED"
    assert plan(g, (2, 3), (2, 5)).status == "OK"
    wide = np.zeros((9, 12), bool)
    wide[4, :9] = True
    g2 = OccupancyGrid(wide, resolution=0.1)
    r2 = plan(g2, (2, 1), (2, 7), robot_radius=0.1)
    assert r2.status == "OK"
    assert_legal_path(g2.inflated(0.1), r2.path, (2, 1), (2, 7))
    assert all(i >= 10 for i, j in r2.path if j == 4)


def test_unknown_cells_blocked_unless_allowed():
    occ = np.zeros((3, 5), bool)
    unk = np.zeros((3, 5), bool)
    unk[:, 2] = True
    g = OccupancyGrid(occ, unknown=unk)
    assert plan(g, (0, 1), (4, 1)).status == "NO_VALID_PATH"
    assert plan(g, (0, 1), (4, 1), allow_unknown=True).length == pytest.approx(4.0)


@pytest.mark.parametrize("kwargs, words", [
    ({"frame": "pixels"}, "frame"),
    ({"heuristic": "manhattan"}, "heuristic"),
    ({"method": "bfs"}, "method"),
    ({"robot_radius": -0.1}, "robot_radius"),
    ({"robot_radius": float("nan")}, "robot_radius"),
    ({"timeout_ms": 0}, "timeout_ms"),
    ({"max_expansions": 0}, "max_expansions"),
])
def test_bad_options_raise_invalid_request(walled, kwargs, words):
    with pytest.raises(InvalidRequest, match=words):
        plan(walled, (0, 0), (1, 1), **kwargs)


@pytest.mark.parametrize("method", ["jps", "astar"])
@pytest.mark.parametrize("heuristic", ["euclidean", "octile"])
def test_methods_and_heuristics_agree(maze, heuristic, method):
    for s in hardest(load_scenarios(DATA / "maze512-1-0.map.scen"), 3):
        r = plan(maze, s.start, s.goal, heuristic=heuristic, method=method)
        assert r.length == pytest.approx(s.optimal, abs=1e-6)


def test_concurrent_plans_match_serial_ones():
    rng = np.random.default_rng(7)
    g = OccupancyGrid(rng.random((120, 150)) < 0.25)
    prepare(g, landmarks=4)
    free = np.argwhere(~g.occupied)
    pairs = [(tuple(free[a][::-1]), tuple(free[b][::-1])) for a, b in rng.integers(0, len(free), (60, 2))]
    serial = [plan(g, s, t) for s, t in pairs]
    with ThreadPoolExecutor(4) as ex:
        par = list(ex.map(lambda st: plan(g, *st), pairs))
    assert [(r.status, round(r.length, 9)) for r in par] == [(r.status, round(r.length, 9)) for r in serial]
    for (s, t), r in zip(pairs, par, strict=True):
        if r.ok:
            assert_legal_path(g.occupied, r.path, s, t)


def test_prepare_is_cached_and_exact():
    rng = np.random.default_rng(4)  # seed 4: both corner pairs connected (seed 3 had no path at all)
    occ = rng.random((60, 80)) < 0.3
    occ[[0, 0, 59, 59], [0, 79, 0, 79]] = False
    g = OccupancyGrid(occ)
    before = [plan(g, (0, 0), (79, 59)), plan(g, (79, 0), (0, 59))]
    prepare(g, landmarks=6)
    alt = astar_module._prepared(g, 0.0, False).alt
    assert alt[0].shape[1] == 6
    prepare(g, landmarks=6)
    assert astar_module._prepared(g, 0.0, False).alt is alt  # already there: nothing recomputed
    after = [plan(g, (0, 0), (79, 59)), plan(g, (79, 0), (0, 59))]
    for (s, t), a, b in zip((((0, 0), (79, 59)), ((79, 0), (0, 59))), before, after, strict=True):
        # both ends are reachable on this seed: the scipy Dijkstra is the independent optimum
        ref = dijkstra_length(g.blocked(), s, t)
        assert math.isfinite(ref)
        assert a.status == b.status == "OK"
        assert a.length == pytest.approx(ref, abs=1e-9) and b.length == pytest.approx(ref, abs=1e-9)
        assert_legal_path(g.blocked(), b.path, s, t)


def test_warmup_compiles_every_search_kernel_in_a_fresh_interpreter():
    """Before warmup() a fresh process has no compiled kernel; after it, each has its signature."""
    import subprocess
    import sys

    assert planning.warmup is warmup
    code = ("from planning import _jps\n"
            "ks = (_jps.search, _jps.trace, _jps.pad_free, _jps.distances, _jps.pack_bits)\n"
            "print([len(k.signatures) for k in ks])\n"
            "from planning import warmup\n"
            "s = warmup()\n"
            "print([len(k.signatures) for k in ks], s > 0)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         check=True)
    assert out.stdout.split("\n")[:2] == ["[0, 0, 0, 0, 0]", "[1, 1, 1, 1, 1] True"], out
