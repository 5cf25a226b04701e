"""Fleet helpers without a network: task placement, goals files, outcomes, geometry, the HTTP client."""

from __future__ import annotations

import json
import math

import httpx
import numpy as np
import pytest

from clients.fleet import FleetOptions, FleetResult, FleetRun, RobotOutcome, format_table
from clients.fleet_tasks import FleetTask, GoalSampler, load_tasks, random_tasks
from clients.geometry import clearance, pair_separation, sample_free_points
from clients.http import ServiceClient, ServiceUnavailableError, error_from_body
from clients.sim_robot import SimRobot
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
    with pytest.raises(InvalidRequest, match=r"goals.json: robots\[1\]\.speed: unknown key"):
        load_tasks(path)
    tasks = load_tasks(path, limit=1)
    assert tasks[0].robot.kinematics == "diff-drive" and tasks[0].goal == (5.0, 3.0)
    path.write_text(json.dumps([{"id": "a", "start": [1, 1], "goal": "there"}]))
    with pytest.raises(InvalidRequest, match=r"robots\[0\]\.goal: must be \[x, y\] \(two finite numbers\)"):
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


def test_lifelong_summary_counts_tasks_per_minute_and_collisions_by_kind():
    a = RobotOutcome("a", True, False, 3.0, 0.5, 0.2, 0.06, 4.0, "reached", None, 12.0, 20.0, 0.01,
                     (0.0, 0.0), (1.0, 1.0), tasks_done=4, mean_task_time=7.5)
    b = RobotOutcome("b", True, True, 3.0, -0.1, -0.05, 0.06, 4.0, "reached", None, 12.0, 20.0, 0.01,
                     (0.0, 0.0), (1.0, 1.0), tasks_done=2, mean_task_time=9.0,
                     collisions={"wall": 1, "robot": 0, "obstacle": 2})
    res = FleetResult((a, b), 30.0, 0, {}, {}, {}, task_mode="lifelong",
                      collisions={"wall": 1, "robot": 0, "obstacle": 2})
    s = res.summary()
    assert s["tasks"] == "lifelong" and s["tasks_done"] == 6 and s["tasks_per_minute"] == 12.0
    assert s["collisions"] == {"wall": 1, "robot": 0, "obstacle": 2} and s["min_clearance"] == -0.05
    assert [r["tasks_done"] for r in res.to_json()["robots"]] == [4, 2]
    table = format_table(res)
    assert table.splitlines()[0].split()[:4] == ["robot", "tasks", "reached", "task"]
    assert "YES 1/0/2" in table and "6 tasks done in 30.0 s (12.0 per minute)" in table


def test_ground_truth_counts_each_onset_of_contact_by_kind(room):
    """Kinds: a blocked cell or the map's edge is 'wall', a pair of robots 'robot'; each onset counts once."""
    tasks = [FleetTask(SimRobot("a", 1.0, 1.0), (1.0, 2.0)), FleetTask(SimRobot("b", 1.0, 3.0), (2.0, 3.0))]
    run = FleetRun(None, tasks, grid=room, map_id=None, options=FleetOptions(duration=1.0))
    run.prev_pos = np.array([[1.0, 1.0], [1.0, 3.0]])
    steps = [[[1.0, 1.0], [1.0, 3.0]],       # apart, clear of walls
             [[2.0, 2.0], [2.3, 2.0]],       # a and b overlap
             [[2.0, 2.0], [2.35, 2.0]],      # still: the same contact
             [[2.0, 2.0], [3.0, 2.0]],       # b inside the wall at x = 2.9..3.1
             [[2.0, 2.0], [2.2, 2.0]],       # a and b overlap again
             [[-0.5, 2.0], [5.0, 2.0]]]      # a leaves the map
    for k, pos in enumerate(steps):
        run.tick = k
        run._ground_truth(np.array(pos), now=float(k))
    assert run.pair_hits == 2
    assert run.hits.tolist() == [[1, 2, 0], [1, 2, 0]]   # a: the map's edge; b: the wall
    assert run.collided.all()
    assert run.min_sep.min() == pytest.approx(0.2 - 0.4)


def test_goal_sampler_draws_reachable_spaced_goals_in_range(room):
    sampler = GoalSampler(room, radius=0.2, wall_clearance=0.2, spacing=1.0, min_travel=2.0, max_travel=4.0,
                          seed=3)
    labels = room.components(0.25)
    others = np.array([[4.5, 2.0], [4.5, 3.0]])
    for _ in range(20):
        g = sampler.sample((1.0, 2.0), others)
        assert 2.0 <= math.dist(g, (1.0, 2.0)) <= 4.0
        assert min(math.dist(g, o) for o in others) >= 1.0
        assert clearance(room, np.array([g]))[0] > 0.4 - 1e-9
        i, j = room.world_to_cell(*g)
        assert labels[j, i] == labels[*room.world_to_cell(1.0, 2.0)[::-1]] != 0
    again = GoalSampler(room, radius=0.2, wall_clearance=0.2, spacing=1.0, min_travel=2.0, max_travel=4.0,
                        seed=3)
    first = GoalSampler(room, radius=0.2, wall_clearance=0.2, spacing=1.0, min_travel=2.0, max_travel=4.0,
                        seed=3).sample((1.0, 2.0), others)
    assert again.sample((1.0, 2.0), others) == first
    # out of range everywhere: the closest candidate to the range
    far = GoalSampler(room, radius=0.2, spacing=0.0, min_travel=50.0, seed=0).sample((1.0, 2.0))
    assert math.dist(far, (1.0, 2.0)) > 4.5
    with pytest.raises(InvalidRequest, match="no free place"):
        GoalSampler(room, radius=3.0)


def test_lifelong_options_need_a_sampler():
    with pytest.raises(InvalidRequest, match="lifelong tasks need the map"):
        FleetOptions(duration=5.0, task_mode="lifelong")
    with pytest.raises(InvalidRequest, match="tasks must be one of once, lifelong"):
        FleetOptions(duration=5.0, task_mode="forever")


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
