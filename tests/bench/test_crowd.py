"""`lodestar bench crowd` at a tiny size (no timing asserts), and the pieces its figures rest on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.crowd import grid_rectangles, unavoidable
from planning.grid import OccupancyGrid
from planning.simulate import SimLog
from service.cli import main


def test_tiny_run_reports_every_controller(capsys):
    assert main(["bench", "crowd", "--robots", "3", "--maps", "gen:2", "--obstacles", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["benchmark"] == "crowd" and out["machine"]["cpus"] >= 1
    rows = out["rows"]
    names = [r["controller"] for r in rows]
    assert names == ["lodestar", "layer-off", "rvo2"]
    for r in rows:
        assert r["map"] == "gen:2" and r["robots"] == 3
        if "note" in r:  # pyrvo did not import: said so in its row
            assert r["controller"] == "rvo2" and "pyrvo" in r["note"]
            continue
        assert 0 <= r["arrived_pct"] <= 100 and r["time_limit_s"] > 30
        for k in ("robots_wall", "robots_robot", "robots_obstacle", "robots_obstacle_unavoidable"):
            assert 0 <= r[k] <= 3
        assert r["step_ms_median"] > 0 and r["step_ms_p99"] >= r["step_ms_median"]
        if r["arrived_pct"] > 0:
            assert r["path_ratio"] > 0.8 and r["ttg_over_free"] > 0.5


def test_bad_sizes_are_one_line_errors(capsys):
    assert main(["bench", "crowd", "--robots", "0"]) == 2
    assert "--robots" in capsys.readouterr().err


def test_grid_rectangles_cover_exactly_the_blocked_cells():
    rng = np.random.default_rng(3)
    occ = rng.random((30, 40)) < 0.3
    occ[5:15, 10:20] = True
    g = OccupancyGrid(occ, resolution=0.5, origin=(1.0, -2.0))
    cover = np.zeros(occ.shape, int)
    for x0, y0, x1, y1 in grid_rectangles(g):
        i0, j0 = round((x0 - 1.0) / 0.5), round((y0 + 2.0) / 0.5)
        i1, j1 = round((x1 - 1.0) / 0.5), round((y1 + 2.0) / 0.5)
        cover[j0:j1, i0:i1] += 1
    assert (cover == occ).all()  # every blocked cell once, no free cell


def _log(robot, obstacle, t):
    n = len(t)
    return SimLog(t=t, robot_ids=["r"], robot_radius=np.array([0.2]), goal=np.array([[99.0, 0.0]]),
                  pos=np.asarray(robot, float)[:, None, :], cmd=np.full((n, 1, 2), np.nan),
                  att=np.full((n, 1, 2), np.nan), track_ids=["o"], track_radius=np.array([0.2]),
                  track_pos=np.asarray(obstacle, float)[:, None, :], track_start=np.zeros(1),
                  state=np.zeros((n, 1), np.int64))


def test_unavoidable_follows_the_evasion_bound():
    t = np.arange(4) * 1.0
    # a 2 m/s obstacle straight at a standing robot from 15 m: a 0.1 m/s robot could have missed by
    # 15 * 0.1 / 2 = 0.75 m > 0.4 m, so the contact was avoidable ...
    far = _log([[0, 0]] * 4, [[15, 0], [13, 0], [11, 0], [9, 0]], t)
    assert not unavoidable(far, 0, 0, 2, robot_speed=0.1)
    # ... but not from 7 m (judged from its first sample, since it drove straight: 0.35 m < 0.4 m),
    # unless the robot is faster (0.2 m/s: 0.7 m)
    near = _log([[0, 0]] * 4, [[7, 0], [5, 0], [3, 0], [1, 0]], t)
    assert unavoidable(near, 0, 0, 2, robot_speed=0.1)
    assert not unavoidable(near, 0, 0, 2, robot_speed=0.2)
    # an obstacle that turned onto the robot 3 m away: judged from the turn
    turn = _log([[0, 0]] * 4, [[3, 5], [3, 0], [1, 0], [-1, 0]], t)
    assert unavoidable(turn, 0, 0, 1, robot_speed=0.1)


@pytest.mark.parametrize("seed", [1, 2])
def test_generated_maps_are_usable(seed):
    from bench.crowd import load_world, make_tasks

    w = load_world(f"gen:{seed}", 1)
    robots = make_tasks(w, 20, seed, 0.5)
    assert len({r.start for r in robots}) == 20 and len(w.lanes) >= 2
