"""The scenario simulator and its metrics, and issue 4's regression goals on the shipped scenarios."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from planning.grid import OccupancyGrid
from planning.scenario import load_scenario
from planning.simulate import SimLog, compute_metrics, max_miss_distance, run_scenario, run_scenarios

DIR = Path(__file__).resolve().parents[2] / "scenarios"
PAIRS = ["table3-0.1-0.2", "table3-0.1-0.4", "table3-0.1-0.8", "table3-0.125-1.25"]
HEAD_ON = PAIRS + [
    "trap-0.1-0.2",
    "trap-0.1-0.4",
    "trap-0.1-0.8",
    "trap-0.125-1.25",
    "ratio-0.1-2",
    "ratio-0.05-1",
    "ratio-trap-0.1-2",
    "ratio-trap-0.05-1",
]
BEYOND = "beyond-bound-0.1-2.0"
#: docs/architecture.md section 7's per-robot keys (kept) and issue 9's additions
SECTION7_KEYS = {"id", "reached", "collided", "time_to_goal", "path_length", "min_separation",
                 "min_clearance", "response_time", "avoidance_distance"}
NEW_KEYS = {"collisions", "left_map", "planned_length", "path_ratio", "safety_steps"}


def load(name: str, **changes):
    sc = load_scenario(DIR / f"{name}.json")
    return dataclasses.replace(sc, **changes) if changes else sc


SMALL = {
    "name": "small",
    "map": {"width": 12, "height": 6, "resolution": 0.25, "rects": [[5, 0, 6, 2.5]]},
    "dt": 0.05,
    "duration": 60,
    "robots": [
        {"id": "r1", "start": [1, 3], "goal": [11, 3], "max_speed": 0.6},
        {"id": "r2", "start": [11, 3.4], "goal": [1, 3.4], "max_speed": 0.6, "kinematics": "diff-drive"},
    ],
    "obstacles": [
        {
            "id": "o1",
            "radius": 0.2,
            "velocity": [-1.0, 0],
            "trigger": {"robot": "r1", "x_ge": 2},
            "spawn": {"relative_to": "r1", "offset": [6, 0.1]},
        }
    ],
}


# -- metrics ---------------------------------------------------------------------------------------


def synthetic_log(grid_occ=None):
    t = np.arange(5) * 1.0
    pos = np.array([[[0, 0]], [[1, 0]], [[2, 0]], [[3, 0]], [[4, 0]]], float)
    # the obstacle jumps from one side of the robot's line to the other between samples 1 and 2
    trk = np.array([[[np.nan, np.nan]], [[1.5, 1.0]], [[1.5, -1.0]], [[1.5, -3.0]], [[1.5, -5.0]]])
    cmd = np.array([[[1, 0]], [[1, 0]], [[1, 0.2]], [[1, 0]], [[0, 0]]], float)
    att = np.array([[[1, 0]]] * 5, float)
    return SimLog(
        t=t,
        robot_ids=["r1"],
        robot_radius=np.array([0.2]),
        goal=np.array([[3.05, 0.0]]),
        pos=pos,
        cmd=cmd,
        att=att,
        track_ids=["o1"],
        track_radius=np.array([0.2]),
        track_pos=trk,
        track_start=np.array([1.0]),
        state=np.zeros((5, 1), np.int64),
    )


def test_metrics_of_a_recorded_run():
    occ = np.zeros((10, 10), bool)
    occ[0, :] = True  # a wall along the bottom row, y in [-5, -4]
    sc = dataclasses.replace(load_scenario(SMALL), grid=OccupancyGrid(occ, resolution=1.0, origin=(-3, -5)))
    (m,) = compute_metrics(sc, synthetic_log(), goal_tolerance=0.1)
    assert m.reached and m.time_to_goal == 3.0 and m.path_length == pytest.approx(3.0)
    # the obstacle crossed the robot between two samples: caught on the segment, not at the samples
    assert m.min_separation == pytest.approx(-0.4, abs=1e-9)
    assert m.collided
    assert m.min_clearance == pytest.approx(4.0 - 0.2)
    # first command > 5 degrees off the attraction: t = 2 (atan 0.2 = 11 deg), obstacle started at t = 1
    assert m.response_time == pytest.approx(1.0)
    assert m.avoidance_distance == pytest.approx(math.hypot(0.5, 1.0))


def test_collisions_by_kind_leaving_the_map_path_ratio_and_safety_steps():
    # r1 stands at (2, 2); r2 touches it twice (two separate contacts), then drives off the map's edge;
    # the obstacle passes through r1 once. Empty 10 x 4 m map: no blocked cell, so only the edge is a wall.
    empty = OccupancyGrid(np.zeros((4, 10), bool), resolution=1.0)
    sc = dataclasses.replace(load_scenario(SMALL), grid=empty)
    t = np.arange(7) * 1.0
    r1 = np.tile([2.0, 2.0], (7, 1))
    r2 = np.array([[5, 2], [2.3, 2], [5, 2], [7, 2], [2.3, 2], [7, 2], [9.9, 2]], float)
    trk = np.array([[np.nan, np.nan], [2, 3], [2, 2.1], [2, 1], [2, 0.5], [2, 0.5], [2, 0.5]])
    safety = np.zeros((7, 2), bool)
    safety[[2, 4], 0] = True
    log = SimLog(t=t, robot_ids=["r1", "r2"], robot_radius=np.array([0.2, 0.2]),
                 goal=np.array([[2.0, 2.0], [9.9, 2.0]]), pos=np.stack([r1, r2], 1),
                 cmd=np.full((7, 2, 2), np.nan), att=np.full((7, 2, 2), np.nan), track_ids=["o1"],
                 track_radius=np.array([0.2]), track_pos=trk[:, None, :], track_start=np.array([1.0]),
                 state=np.zeros((7, 2), np.int64), safety_changed=safety,
                 planned_length=np.array([np.nan, 5.0]))
    m1, m2 = compute_metrics(sc, log, goal_tolerance=0.05)
    assert (m1.wall_collisions, m1.robot_collisions, m1.obstacle_collisions) == (0, 2, 1)
    assert (m2.wall_collisions, m2.robot_collisions, m2.obstacle_collisions) == (1, 2, 0)
    assert m2.left_map and not m1.left_map and m1.collided and m2.collided
    assert m1.min_clearance is None  # no blocked cell: the edge is counted apart from min_clearance
    assert m2.reached and m2.path_length == pytest.approx(2.7 + 2.7 + 2 + 4.7 + 4.7 + 2.9)
    assert m2.path_ratio == pytest.approx(m2.path_length / 5.0)
    assert m1.path_ratio is None and m1.planned_length is None  # no path
    assert (m1.safety_steps, m2.safety_steps) == (2, 0)
    j = m2.to_json()
    assert j["collisions"] == {"wall": 1, "robot": 2, "obstacle": 0} and j["left_map"] is True
    # without the optional arrays (a live log): no safety info counts 0, the planned length from the paths
    bare = dataclasses.replace(log, safety_changed=None, planned_length=None,
                               paths=[np.zeros((0, 2)), np.array([[5.0, 2.0], [5.0, 4.0], [9.9, 4.0]])])
    b1, b2 = compute_metrics(sc, bare, goal_tolerance=0.05)
    assert (b1.safety_steps, b2.safety_steps) == (0, 0)
    assert b2.planned_length == pytest.approx(2.0 + 4.9)


def test_a_clean_run_counts_no_contacts_and_reports_its_path_ratio():
    res = run_scenario(load_scenario(SMALL))
    for m in res.robots:
        assert (m.wall_collisions, m.robot_collisions, m.obstacle_collisions) == (0, 0, 0) and not m.left_map
        assert m.planned_length == pytest.approx(10.0, abs=0.5)  # (1, 3) -> (11, 3) past the block
        # it stops within the 0.1 m goal tolerance: at least (10 - 0.1) / 10
        assert m.path_ratio == pytest.approx(m.path_length / m.planned_length) and m.path_ratio >= 0.99 - 1e-9
    assert len(res.step_cpu_ms) > 0 and (res.step_cpu_ms >= 0).all()


def test_runs_are_deterministic_and_batching_changes_nothing():
    sc = load_scenario(SMALL)
    a = run_scenario(sc).to_json()
    b = run_scenario(sc).to_json()
    assert a == b
    assert set(a) == {"name", "mode", "robots"}
    assert set(a["robots"][0]) == SECTION7_KEYS | NEW_KEYS
    # batching changes nothing: every metric, the final states and the whole recorded log, exactly
    other = dataclasses.replace(sc, name="other")
    alone = run_scenario(sc)
    batch = run_scenarios([sc, other])
    assert batch[0].robots == alone.robots and batch[0].to_json() == a
    assert batch[0].final_state == alone.final_state and batch[0].sim_time == alone.sim_time
    for f in dataclasses.fields(alone.log):
        x, y = getattr(batch[0].log, f.name), getattr(alone.log, f.name)
        if isinstance(y, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        elif f.name == "paths":
            assert len(x) == len(y) and all(np.array_equal(p, q) for p, q in zip(x, y, strict=True))
        else:
            assert x == y, f.name
    assert batch[1].robots == alone.robots and batch[1].name == "other"


def test_mode_override_and_diff_drive_robot_reach():
    res = run_scenario(load_scenario(SMALL), mode="predictive")
    assert res.mode == "predictive"
    assert res.success, res.to_json()


def test_evasion_bound():
    # head-on at D with a faster obstacle: D s / u
    assert max_miss_distance([-15.0, 0.0], [-2.0, 0.0], 0.1) == pytest.approx(15 * 0.1 / 2.0, rel=1e-5)
    # a robot faster than the obstacle can always keep its distance
    assert max_miss_distance([-1.0, 0.0], [-0.5, 0.0], 1.0) == pytest.approx(1.0)


# -- issue 4's regression goals ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_pairs():
    # the paper's modes as published: the safety layer off (issue 9); every encounter is over by t = 200 s
    scs = [load(n, duration=200.0) for n in PAIRS]
    scs = [dataclasses.replace(sc, params={**sc.params, "safety": False}) for sc in scs]
    return {
        mode: dict(zip(PAIRS, run_scenarios(scs, mode=mode), strict=True)) for mode in ("guided", "elliptic")
    }


def test_issue4_elliptic_never_collides_in_the_papers_pairs(paper_pairs):
    for name, res in paper_pairs["elliptic"].items():
        assert not res.robots[0].collided, (name, res.to_json())


def test_issue4_elliptic_responds_earlier_than_guided(paper_pairs):
    for name in PAIRS:
        e, g = paper_pairs["elliptic"][name].robots[0], paper_pairs["guided"][name].robots[0]
        assert e.response_time < g.response_time, name
        assert e.avoidance_distance > g.avoidance_distance, name


def test_issue4_guided_collides_where_the_paper_says_traditional_apf_fails(paper_pairs):
    assert paper_pairs["guided"]["table3-0.125-1.25"].robots[0].collided


@pytest.mark.parametrize("name", ["u-trap", "narrow-passage"])
def test_issue4_anchors_remove_the_local_minimum_where_apf_is_stuck(name):
    sc = load(name)
    apf = run_scenario(sc, mode="apf")
    assert not apf.robots[0].reached and apf.final_state == ["stuck"]
    for mode in ("guided", "elliptic"):
        res = run_scenario(sc, mode=mode)
        assert res.success, (mode, res.to_json())


def test_issue4_predictive_reaches_within_the_bound_and_fails_clearly_beyond_it():
    names = HEAD_ON + [BEYOND, "crossing", "multi-obstacle"]
    scs = [load(n) for n in names]
    for name, sc, res in zip(names, scs, run_scenarios(scs, mode="predictive"), strict=True):
        if sc.obstacles[0].relative_to is not None:
            r, o = sc.robots[0], sc.obstacles[0]
            feasible = (
                max_miss_distance(-np.asarray(o.offset), o.velocity, r.max_speed) >= r.radius + o.radius
            )
            assert feasible == (name != BEYOND), name
        if name == BEYOND:
            assert res.robots[0].collided and not res.success  # reported, not hidden
        else:
            assert res.success, (name, res.to_json())


def test_a_result_does_not_depend_on_the_scenarios_sharing_its_batch():
    """The safety layer's neighbour reach once took the batch's fastest robot: Table 3's 0.1:0.2 pair in
    apf mode with the layer on answered 31.9 s in the full table and 39.6 s alone."""
    import dataclasses
    from pathlib import Path

    from planning.scenario import load_scenario
    from planning.simulate import run_scenarios

    root = Path(__file__).resolve().parents[2] / "scenarios"
    slow, fast = (dataclasses.replace(load_scenario(root / f), mode="apf",
                                      params={**load_scenario(root / f).params, "safety": True})
                  for f in ("table3-0.1-0.2.json", "table3-0.125-1.25.json"))
    alone = run_scenarios([slow])[0].to_json()["robots"][0]
    shared = run_scenarios([fast, slow])[1].to_json()["robots"][0]
    assert alone == shared
