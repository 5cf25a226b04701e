"""Fleet helpers without a network: task placement, goals files, outcomes, geometry, the HTTP client."""

from __future__ import annotations

import json
import math

import httpx
import numpy as np
import pytest

from clients.fleet import FleetResult, RobotOutcome, format_table, load_tasks, random_tasks
from clients.geometry import clearance, pair_separation, sample_free_points
from clients.http import ServiceClient, ServiceUnavailableError, error_from_body
from planning.errors import InvalidRequest, MapNotFound, NoValidPath
from planning.grid import OccupancyGrid
from planning.maps import grid_to_json


@pytest.fixture()
def room() -> OccupancyGrid:
    occ = np.zeros((40, 60), bool)          # 6 m x 4 m at 0.1 m
    occ[[0, -1], :] = True
    occ[:, [0, -1]] = True
    occ[5:30, 29:31] = True                 # a wall from y = 0.5 to 3 m at x = 2.9..3.1 m
    return OccupancyGrid(occ, 0.1, (0.0, 0.0))


def test_clearance_is_the_distance_to_the_nearest_blocked_square(room):
    got = clearance(room, np.array([[1.5, 2.0], [2.5, 1.0], [3.0, 1.0], [-1.0, 1.0]]))
    np.testing.assert_allclose(got, [1.4, 0.4, 0.0, 0.0], atol=1e-9)


def test_pair_separation_uses_both_radii_and_the_k_d_tree_path_agrees():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 20, (100, 2))
    r = rng.uniform(0.1, 0.3, 100)
    fast = pair_separation(xy, r, cutoff=30.0)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) - r[:, None] - r[None]
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(fast, d.min(axis=1))


def test_free_points_are_spaced_and_fit_the_robot(room):
    pts = sample_free_points(room, 6, radius=0.2, spacing=1.0, rng=np.random.default_rng(1))
    assert len(pts) == 6
    assert (clearance(room, pts) > 0.2).all()
    assert min(math.dist(a, b) for k, a in enumerate(pts) for b in pts[k + 1:]) >= 1.0
    with pytest.raises(InvalidRequest, match="could not place"):
        sample_free_points(room, 50, radius=0.2, spacing=2.0, rng=np.random.default_rng(1), max_tries=500)


def test_random_tasks_are_reachable_spaced_and_travel(room):
    tasks = random_tasks(room, 3, seed=2, radius=0.2, spacing=0.8, min_travel=2.0, wall_clearance=0.1)
    assert [t.robot.id for t in tasks] == ["robot1", "robot2", "robot3"]
    labels = room.components(0.25)
    for t in tasks:
        si, sj = room.world_to_cell(t.robot.x, t.robot.y)
        gi, gj = room.world_to_cell(*t.goal)
        assert labels[sj, si] == labels[gj, gi] != 0
        assert math.dist((t.robot.x, t.robot.y), t.goal) >= 2.0
    assert random_tasks(room, 3, seed=2, radius=0.2, spacing=0.8, min_travel=2.0, wall_clearance=0.1) == tasks
    with pytest.raises(InvalidRequest, match="--robots"):
        random_tasks(room, 0)


def test_goals_file_errors_name_the_entry(tmp_path):
    path = tmp_path / "goals.json"
    path.write_text(json.dumps({"robots": [
        {"id": "a", "start": [1, 1], "goal": [5, 3], "kinematics": "diff-drive"},
        {"id": "b", "start": [1, 2], "goal": [5, 2], "speed": 1}]}))
    with pytest.raises(InvalidRequest, match=r"robots\[1\]: unknown key 'speed'"):
        load_tasks(path)
    tasks = load_tasks(path, limit=1)
    assert tasks[0].robot.kinematics == "diff-drive" and tasks[0].goal == (5.0, 3.0)
    path.write_text(json.dumps([{"id": "a", "start": [1, 1], "goal": "there"}]))
    with pytest.raises(InvalidRequest, match=r"'goal' must be \[x, y\]"):
        load_tasks(path)
    with pytest.raises(InvalidRequest, match="cannot read goals file"):
        load_tasks(tmp_path / "missing.json")


def _outcome(rid: str, *, reached: bool, collided: bool) -> RobotOutcome:
    return RobotOutcome(rid, reached, collided, 3.0 if reached else None, 0.5, 0.2, 0.06, 4.0, "reached",
                        None, 12.0, 20.0, 0.01, (0.0, 0.0), (1.0, 1.0))


def test_result_json_and_exit_rule():
    ok = FleetResult((_outcome("a", reached=True, collided=False),), 5.0, 0, {}, {}, {})
    bad = FleetResult((_outcome("a", reached=True, collided=False),
                       _outcome("b", reached=True, collided=True)), 5.0, 0, {}, {}, {})
    assert ok.ok and not bad.ok
    doc = bad.to_json()
    assert set(doc["robots"][0]) >= {"id", "reached", "collided", "time_to_goal", "min_separation",
                                     "max_cmd_gap_s"}
    s = doc["summary"]
    assert s["reached"] == 2 and s["collided"] == 1 and s["ok"] is False
    json.dumps(doc)
    table = format_table(bad)
    assert "YES" in table and table.splitlines()[0].startswith("robot")


def test_http_client_translates_service_errors_and_reads_grids(room):
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append((request.method, request.url.path, request.url.params.get("include_grid")))
        if request.method == "POST" and request.url.path == "/maps":
            assert json.loads(request.content)["rows"]
            return httpx.Response(201, json={"map_id": "m1", "width": 60, "height": 40})
        if request.url.path == "/maps/m1":
            return httpx.Response(200, json={"map_id": "m1", "map": grid_to_json(room)})
        if request.url.path == "/plan":
            return httpx.Response(422, json={"error": "NO_VALID_PATH", "detail": "walled in"})
        return httpx.Response(404, json={"error": "MAP_NOT_FOUND", "detail": "no map"})

    with ServiceClient("http://lodestar.test", transport=httpx.MockTransport(handler)) as http:
        assert http.upload_map(room)["map_id"] == "m1"
        got = http.get_grid("m1")
        assert got.digest() == room.digest()
        with pytest.raises(NoValidPath, match="walled in"):
            http.plan("m1", (1, 1), (5, 3))
        with pytest.raises(MapNotFound):
            http.get_grid("m2")
    assert ("GET", "/maps/m1", "true") in seen
    assert error_from_body({"error": "SOMETHING_NEW", "detail": "x"}).code == "SOMETHING_NEW"


def test_http_client_reports_an_absent_service():
    with ServiceClient("http://127.0.0.1:9", timeout_s=0.5) as http:
        assert not http.healthy()
        with pytest.raises(ServiceUnavailableError, match="not healthy within"):
            http.wait_healthy(0.3)
