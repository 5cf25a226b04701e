"""Scenario files: validation with named keys, the map, scripted obstacle motion (planning/scenario.py)."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from planning.errors import InvalidRequest
from planning.guidance import plan_waypoints
from planning.scenario import ObstacleScript, load_scenario

SCENARIOS = sorted((Path(__file__).resolve().parents[2] / "scenarios").glob("*.json"))

BASE = {
    "name": "head-on 0.1:0.8",
    "map": {"width": 40, "height": 20, "resolution": 1.0, "origin": [0, 0], "rects": [[20, 0, 21, 5]]},
    "dt": 0.025,
    "duration": 600,
    "controller": {"mode": "elliptic", "rate_hz": 40, "params": {"eta": 5}},
    "robots": [
        {
            "id": "r1",
            "start": [2, 10],
            "goal": [38, 10],
            "max_speed": 0.1,
            "radius": 0.2,
            "kinematics": "holonomic",
        }
    ],
    "obstacles": [
        {
            "id": "o1",
            "radius": 0.2,
            "velocity": [-0.8, 0],
            "trigger": {"robot": "r1", "x_ge": 8},
            "spawn": {"relative_to": "r1", "offset": [15, 0.5]},
        }
    ],
}


def variant(**edits):
    d = copy.deepcopy(BASE)
    for path, value in edits.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if value is KeyError:
            del node[last]
        else:
            node[last] = value
    return d


def test_the_design_example_loads():
    sc = load_scenario(BASE)
    assert sc.grid.shape == (20, 40) and sc.grid.occupied[0:5, 20].all() and not sc.grid.occupied[5, 20]
    assert sc.mode == "elliptic" and sc.rate_hz == 40 and sc.controller_params().eta == 5
    o = sc.obstacles[0]
    assert o.relative_to == "r1" and o.offset == (15.0, 0.5) and o.trigger.x_ge == 8


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_shipped_scenario_is_runnable_as_described(path):
    """Each file loads, every robot starts and ends on a free cell with a global plan between them, and the
    Table 3 family states the protocol of scenarios/README.md (running them is the simulation tests' job)."""
    sc = load_scenario(path)
    assert sc.robots and sc.duration > 0 and 0 < sc.dt <= 1.0 / sc.rate_hz + 1e-12
    g = sc.grid
    for r in sc.robots:
        for what, (x, y) in (("start", r.start), ("goal", r.goal)):
            i, j = g.world_to_cell(x, y)
            assert 0 <= i < g.width and 0 <= j < g.height, (path.name, r.id, what)
            assert not g.blocked()[j, i], (path.name, r.id, what)
        wp = plan_waypoints(g, r.start, r.goal, robot_radius=r.radius)
        assert wp.ok, (path.name, r.id, wp)
    family = path.name.split("-")[0]
    if family in ("table3", "trap"):
        speed, obstacle_speed = (float(v) for v in path.stem.split("-")[1:3])
        (r,), (o,) = sc.robots, sc.obstacles
        assert (g.width * g.resolution, g.height * g.resolution) == (40, 20) and not g.occupied.any()
        assert (r.start, r.goal, r.radius, r.max_speed) == ((2, 10), (38, 10), 0.2, speed)
        assert o.radius == 0.2 and o.velocity == (-obstacle_speed, 0) and o.trigger.x_ge == 8
        assert o.relative_to == "r1" and o.offset == (15.0, 0.2 if family == "table3" else 0.0)


@pytest.mark.parametrize(
    "edits, message",
    [
        ({"obstacles__0__trigger__x_gee": 8}, "obstacles[0].trigger.x_gee: unknown key"),
        ({"robots__0__goal": KeyError}, "robots[0].goal: missing required key"),
        ({"robots__0__speed": 1}, "robots[0].speed: unknown key"),
        ({"name": KeyError}, "name: missing required key"),
        ({"map__width": -3}, "map.width: must be > 0"),
        ({"map__rects": [[1, 2, 3]]}, "map.rects[0]: must be [x0, y0, x1, y1]"),
        ({"robots__0__kinematics": "tank"}, "robots[0].kinematics: 'tank'"),
        ({"robots__0__start": [20.5, 2]}, "robots[0].start: [20.5, 2.0] is within the robot radius"),
        ({"robots__0__goal": [50, 10]}, "robots[0].goal: [50.0, 10.0] lies outside the map"),
        ({"obstacles__0__spawn__relative_to": "r9"}, "obstacles[0].spawn.relative_to: no robot 'r9'"),
        ({"obstacles__0__velocity": KeyError}, "obstacles[0].velocity: missing required key"),
        ({"obstacles__0__radius": "big"}, "obstacles[0].radius: must be a finite number"),
        ({"controller__mode": "magic"}, "controller.mode: 'magic' is not one of"),
        ({"controller__params": {"etaa": 1}}, "controller.params.etaa: unknown controller parameter"),
        ({"dt": 0}, "dt: must be > 0"),
    ],
)
def test_validation_names_the_bad_key(edits, message):
    with pytest.raises(InvalidRequest, match="^" + re.escape(message)):
        load_scenario(variant(**edits))


def test_bad_json_file_names_the_file(tmp_path):
    f = tmp_path / "broken.json"
    f.write_text('{"name": ')
    with pytest.raises(InvalidRequest, match="broken.json: not valid JSON"):
        load_scenario(f)
    with pytest.raises(InvalidRequest, match="cannot read scenario"):
        load_scenario(tmp_path / "missing.json")


def test_map_file_is_relative_to_the_scenario(tmp_path):
    (tmp_path / "m.json").write_text(
        json.dumps({"resolution": 0.5, "origin": [0, 0], "rows": ["....", "...."]})
    )
    d = {
        **BASE,
        "map_file": "m.json",
        "robots": [{"id": "r1", "start": [0.5, 0.5], "goal": [1.6, 0.6]}],
        "obstacles": [],
    }
    del d["map"]
    (tmp_path / "s.json").write_text(json.dumps(d))
    assert load_scenario(tmp_path / "s.json").grid.shape == (2, 4)


def test_spawned_obstacle_is_absent_until_its_trigger_then_moves_from_the_spawn_point():
    script = ObstacleScript(load_scenario(BASE))
    assert len(script.tracks_at(0.0, {"r1": (7.9, 10.0)})) == 0
    tr = script.tracks_at(60.0, {"r1": (8.0, 10.0)})
    np.testing.assert_allclose(tr.pos, [[23.0, 10.5]])
    np.testing.assert_allclose(tr.vel, [[-0.8, 0.0]])
    tr = script.tracks_at(70.0, {"r1": (2.0, 10.0)})  # latched: the robot going back does not matter
    np.testing.assert_allclose(tr.pos, [[15.0, 10.5]])
    assert script.start_time == {"o1": 60.0}


def test_obstacle_with_a_start_waits_there_until_a_time_trigger():
    d = variant(obstacles__0__trigger={"t_ge": 5.0})
    del d["obstacles"][0]["spawn"]
    d["obstacles"][0]["start"] = [30, 5]
    script = ObstacleScript(load_scenario(d))
    tr = script.tracks_at(1.0, {"r1": (2, 10)})
    np.testing.assert_allclose(tr.pos, [[30, 5]])
    np.testing.assert_allclose(tr.vel, [[0, 0]])
    script.tracks_at(5.0, {"r1": (2, 10)})
    np.testing.assert_allclose(script.tracks_at(7.5, {"r1": (2, 10)}).pos, [[28.0, 5.0]])


def test_waypoints_at_speed_stop_at_the_end_or_loop():
    d = copy.deepcopy(BASE)
    d["obstacles"] = [
        {"id": "p", "radius": 0.3, "waypoints": [[10, 10], [14, 10], [14, 13]], "speed": 2.0},
        {
            "id": "q",
            "radius": 0.3,
            "start": [0, 0],
            "waypoints": [[2, 0], [2, 2]],
            "speed": 1.0,
            "loop": True,
        },
    ]
    script = ObstacleScript(load_scenario(d))
    tr = script.tracks_at(1.0, {})
    np.testing.assert_allclose(tr.pos, [[12, 10], [1, 0]])
    tr = script.tracks_at(3.0, {})
    np.testing.assert_allclose(tr.pos, [[14, 12], [2, 1]])
    np.testing.assert_allclose(tr.vel, [[0, 2], [0, 1]])
    tr = script.tracks_at(10.0, {})
    np.testing.assert_allclose(tr.pos[0], [14, 13])  # stopped at its last waypoint
    assert not tr.vel[0].any()
    # q: 4 m from its start through both waypoints, then the cycle (2,2)->(2,0)->(2,2) of 4 m
    np.testing.assert_allclose(tr.pos[1], [2, 0])  # t = 10: 2 m into the cycle
    tr = script.tracks_at(11.0, {})
    np.testing.assert_allclose(tr.pos[1], [2, 1])
    np.testing.assert_allclose(tr.vel[1], [0, 1])
