"""``POST /plan``, ``/prune``, ``/paths/validate``: results in the frame asked for, every planner error."""

from __future__ import annotations

import asyncio
import math

import pytest
from _oracle import assert_legal, crosses_a_blocked_cell, is_subsequence, polyline_length, turns
from _svc import DATA, SMALL_MAP, SPLIT_MAP, serpentine

from planning import grid_from_json, parse_movingai, plan

pytestmark = pytest.mark.anyio


async def _upload(api, m=SMALL_MAP) -> str:
    r = await api.post("/maps", json=m)
    assert r.status_code in (200, 201), r.text
    return r.json()["map_id"]


#: SMALL_MAP's two shortest paths from (0, 0) to (3, 2) around its wall (1, 1)-(2, 1), worked by hand: the
#: corner rule forbids the diagonals past the wall's ends, so either way is 5 straight moves and one turn,
#: and pruning keeps the corner (no line of sight from (0, 0) to any cell past it).
SMALL_ROUTES = {
    ((0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2)): [(0, 0), (3, 0), (3, 2)],
    ((0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (3, 2)): [(0, 0), (0, 2), (3, 2)],
}


async def test_plan_in_cell_frame_gives_the_worked_optimum(api):
    mid = await _upload(api)
    r = await api.post("/plan", json={"map_id": mid, "start": [0, 0], "goal": [3, 2]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "OK" and body["map_id"] == mid and body["frame"] == "cell"
    path = tuple(tuple(p) for p in body["path"])
    assert path in SMALL_ROUTES, path
    assert [tuple(p) for p in body["pruned_path"]] == SMALL_ROUTES[path]
    assert body["length"] == pytest.approx(5.0, abs=1e-12)
    assert body["pruned_length"] == pytest.approx(5.0, abs=1e-12)
    assert (body["turns"], body["pruned_turns"]) == (1, 1)
    # a pass-through of the planner's own counter (no outside value exists for it)
    assert body["expansions"] == plan(grid_from_json(SMALL_MAP), (0, 0), (3, 2)).expansions
    assert body["planning_time_ms"] >= 0


async def test_plan_in_world_frame_answers_cell_centres_in_metres(api):
    r = await api.post("/plan", json={"map": {**SMALL_MAP, "origin": [10.0, 20.0]}, "frame": "world",
                                      "start": [10.1, 20.2], "goal": [11.9, 21.4]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["map_id"] is None and body["frame"] == "world"
    assert body["path"][0] == pytest.approx([10.25, 20.25])
    assert body["path"][-1] == pytest.approx([11.75, 21.25])
    segs = zip(body["path"], body["path"][1:], strict=False)
    assert body["length"] == pytest.approx(sum(math.dist(a, b) for a, b in segs))
    assert body["length"] == pytest.approx(5 * 0.5, abs=1e-12)  # the worked 5-cell optimum at 0.5 m


async def test_plan_without_prune(api):
    r = await api.post("/plan", json={"map": SMALL_MAP, "start": [0, 0], "goal": [3, 0], "prune": False})
    body = r.json()
    assert body["pruned_path"] is None and body["pruned_length"] is None and body["pruned_turns"] is None


async def test_robot_radius_and_unknown_cells(api):
    rows = ["......", "......", "..??..", "......", "......"]
    m = {"resolution": 1.0, "origin": [0, 0], "rows": rows}
    r = await api.post("/plan", json={"map": m, "start": [0, 2], "goal": [5, 2]})
    assert r.status_code == 200 and [2, 2] not in r.json()["path"]
    r = await api.post("/plan", json={"map": m, "start": [0, 2], "goal": [5, 2], "allow_unknown": True})
    assert r.json()["length"] == pytest.approx(5.0)
    r = await api.post("/plan", json={"map": m, "start": [1, 2], "goal": [5, 2], "robot_radius": 1.0})
    assert r.status_code == 400 and r.json()["error"] == "START_OCCUPIED"


@pytest.mark.parametrize("body, status, code, needle", [
    ({"start": [-1, 0], "goal": [3, 2]}, 400, "START_OUTSIDE_MAP", "start"),
    ({"start": [0, 0], "goal": [4, 2]}, 400, "GOAL_OUTSIDE_MAP", "goal"),
    ({"start": [1, 1], "goal": [3, 2]}, 400, "START_OCCUPIED", "(1, 1)"),
    ({"start": [0, 0], "goal": [2, 1]}, 400, "GOAL_OCCUPIED", "(2, 1)"),
    ({"start": [0.25, 0.25], "goal": [9.0, 9.0], "frame": "world"}, 400, "GOAL_OUTSIDE_MAP", "goal"),
    ({"start": [1e308, 0.25], "goal": [0.25, 0.25], "frame": "world"}, 400, "START_OUTSIDE_MAP", "start"),
    ({"start": [0.25, 0.25], "goal": [0.25, -1e308], "frame": "world"}, 400, "GOAL_OUTSIDE_MAP", "goal"),
    ({"start": [1e300, 0], "goal": [3, 2]}, 400, "START_OUTSIDE_MAP", "start"),
    ({"start": [0.5, 0], "goal": [3, 2]}, 400, "INVALID_REQUEST", "integer"),
    ({"start": [0, 0]}, 400, "INVALID_REQUEST", "goal"),
    ({"start": [0, 0], "goal": [3, 2], "frame": "pixels"}, 400, "INVALID_REQUEST", "frame"),
    ({"start": [0, 0], "goal": [3, 2], "robot_radius": -1}, 400, "INVALID_REQUEST", "robot_radius"),
    ({"start": [0, 0], "goal": [3, 2], "speed": 3}, 400, "INVALID_REQUEST", "speed"),
])
async def test_plan_errors(api, body, status, code, needle):
    r = await api.post("/plan", json={"map": SMALL_MAP, **body})
    assert r.status_code == status, r.text
    assert r.json() == {"error": code, "detail": r.json()["detail"]}
    assert needle in r.json()["detail"]


async def test_timeout_is_408(api):
    m = serpentine()
    r = await api.post("/plan", json={"map": m, "start": [0, 0], "goal": [0, len(m["rows"]) - 1],
                                      "timeout_ms": 0.001})
    assert r.status_code == 408 and r.json()["error"] == "TIMEOUT" and "timeout_ms" in r.json()["detail"]


async def test_no_valid_path_is_422(api):
    r = await api.post("/plan", json={"map": SPLIT_MAP, "start": [0, 0], "goal": [4, 0]})
    assert r.status_code == 422 and r.json()["error"] == "NO_VALID_PATH"


@pytest.mark.parametrize("body, needle", [
    ({"start": [0, 0], "goal": [1, 1]}, "exactly one"),
    ({"map_id": "abc", "map": SMALL_MAP, "start": [0, 0], "goal": [1, 1]}, "exactly one"),
    ({"map_id": "not hex!", "start": [0, 0], "goal": [1, 1]}, "map_id"),
])
async def test_map_reference_errors(api, body, needle):
    r = await api.post("/plan", json=body)
    assert r.status_code == 400 and r.json()["error"] == "INVALID_REQUEST" and needle in r.json()["detail"]


async def test_malformed_json_and_non_finite_numbers(api):
    r = await api.post("/plan", content=b'{"map_id": ', headers={"content-type": "application/json"})
    assert r.status_code == 400 and r.json()["error"] == "INVALID_REQUEST"
    r = await api.post("/plan", content=b'{"map": {"rows": ["."]}, "start": [NaN, 0], "goal": [0, 0]}',
                       headers={"content-type": "application/json"})
    assert r.status_code == 400 and r.json()["error"] == "INVALID_REQUEST"


async def test_unknown_route_and_method_keep_the_error_shape(api):
    r = await api.get("/nowhere")
    assert r.status_code == 404 and r.json()["error"] == "INVALID_REQUEST"
    r = await api.put("/plan", json={})
    assert r.status_code == 405 and r.json()["error"] == "INVALID_REQUEST"


async def test_fifty_concurrent_plans_on_one_map(api):
    text = (DATA / "den312d.map").read_text()
    mid = (await api.post("/maps", files={"file": ("den312d.map", text, "text/plain")})).json()["map_id"]
    rows = [ln.split("\t") for ln in (DATA / "den312d.map.scen").read_text().splitlines()[1:] if ln.strip()]
    picked = rows[-50:]  # the longest scenarios
    grid = parse_movingai(text)

    async def one(row):
        sx, sy, gx, gy = (int(v) for v in row[4:8])
        r = await api.post("/plan", json={"map_id": mid, "start": [sx, sy], "goal": [gx, gy],
                                          "robot_radius": 0.0})
        return row, r

    results = await asyncio.gather(*(one(row) for row in picked))
    blocked = grid.blocked()
    for row, r in results:
        assert r.status_code == 200, r.text
        body = r.json()
        # the scenario file's optimum, and the path's own steps add up to it
        assert body["length"] == pytest.approx(float(row[8]), abs=1e-6)
        assert polyline_length(body["path"]) == pytest.approx(float(row[8]), abs=1e-6)
        assert_legal(blocked, body["path"])
        assert body["turns"] == turns(body["path"])
        # the pruned path: a subsequence with the same ends, its segments clear of blocked cells
        kept = body["pruned_path"]
        assert is_subsequence(kept, body["path"])
        assert kept[0] == body["path"][0] and kept[-1] == body["path"][-1]
        assert not any(crosses_a_blocked_cell(blocked, a, b) for a, b in zip(kept, kept[1:], strict=False))
        assert body["pruned_length"] == pytest.approx(polyline_length(kept), abs=1e-9)
        assert body["pruned_length"] <= body["length"] + 1e-9
        assert body["pruned_turns"] == turns(kept) <= body["turns"]


async def test_prune_endpoint(api):
    mid = await _upload(api)
    path = [[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2]]
    r = await api.post("/prune", json={"map_id": mid, "path": path})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["pruned_path"] == [[0, 0], [3, 0], [3, 2]]  # worked by hand: see SMALL_ROUTES
    assert body["length"] == pytest.approx(5.0) and body["pruned_length"] == pytest.approx(5.0)
    r = await api.post("/prune", json={"map_id": mid, "frame": "world",
                                       "path": [[0.2, 0.2], [1.1, 0.4], [1.9, 0.9], [1.8, 1.3]]})
    assert r.status_code == 200, r.text
    assert r.json()["path"][0] == [0.25, 0.25] and r.json()["pruned_path"][-1] == [1.75, 1.25]


@pytest.mark.parametrize("path, needle", [([[0, 0], [1, 1]], "occupied"), ([[0, 0], [9, 0]], "off the")])
async def test_prune_rejects_blocked_and_outside_waypoints(api, path, needle):
    r = await api.post("/prune", json={"map": SMALL_MAP, "path": path})
    assert r.status_code == 400 and r.json()["error"] == "INVALID_REQUEST" and needle in r.json()["detail"]


async def test_validate_endpoint(api):
    mid = await _upload(api)
    ok = await api.post("/paths/validate", json={"map_id": mid, "path": [[0, 0], [3, 0], [3, 2]]})
    assert ok.status_code == 200 and ok.json() == {"valid": True, "invalid_indices": []}
    # (0, 0) -> (3, 2) crosses the wall; (1, 1) is a wall; (7, 7) is off the map
    bad = await api.post("/paths/validate",
                         json={"map_id": mid, "path": [[0, 0], [3, 2], [1, 1], [0, 2], [7, 7]]})
    assert bad.json() == {"valid": False, "invalid_indices": [1, 2, 4]}
    inflated = await api.post("/paths/validate",
                              json={"map_id": mid, "path": [[0, 0], [3, 0]], "robot_radius": 0.5})
    assert inflated.json()["valid"] is False


async def test_healthz_answers_while_a_long_plan_runs(api):
    rows = ["".join("@" if (i * 7 + j * 13) % 29 == 0 else "." for i in range(1500)) for j in range(1500)]
    m = {"resolution": 0.05, "origin": [0, 0], "rows": rows}
    # a new robot radius on a 2.25 M-cell map: distance transform, labels and A*, all in a planning thread
    long_plan = asyncio.create_task(api.post("/plan", json={"map": m, "start": [1, 2], "goal": [1490, 1495],
                                                            "robot_radius": 0.07, "prune": False}))
    await asyncio.sleep(0.05)  # the plan is under way
    health = await api.get("/healthz")
    assert health.status_code == 200
    assert not long_plan.done()  # answered while the plan was still running
    r = await long_plan
    assert r.status_code == 200, r.text


async def test_world_coordinates_out_of_float_range_are_a_clear_error(api):
    m = {"resolution": 1e308, "origin": [1.7e308, 0.0], "rows": ["...."]}
    assert (await api.post("/plan", json={"map": m, "start": [0, 0], "goal": [3, 0]})).status_code == 200
    # cell (0, 0)'s centre, 1.7e308 + 0.5e308 m, is not a float
    r = await api.post("/plan", json={"map": m, "start": [1.75e308, 5e307], "goal": [1.79e308, 5e307],
                                      "frame": "world"})
    assert r.status_code == 400 and r.json()["error"] == "INVALID_MAP", r.text
