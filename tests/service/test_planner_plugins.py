"""Global planners on ``POST /plan``: "anyangle", unknown names, and a plugin installed by entry point."""

from __future__ import annotations

import math
import os
import textwrap
from pathlib import Path

import httpx
import pytest
from _svc import SMALL_MAP

pytestmark = pytest.mark.anyio

#: 6 x 4 cells of 1 m: a wall in column 2, rows 0-2; the any-angle path from (0, 0) to (5, 0) goes over it.
WALL = {"resolution": 1.0, "origin": [0.0, 0.0], "rows": ["..@...", "..@...", "..@...", "......"]}


async def test_anyangle_is_never_longer_than_astar_pruned(api):
    body = {"map": WALL, "start": [0, 0], "goal": [5, 0]}
    a = (await api.post("/plan", json=body)).json()
    r = await api.post("/plan", json={**body, "planner": "anyangle"})
    assert r.status_code == 200, r.text
    b = r.json()
    assert b["planner"] == "anyangle" and a["planner"] == "astar"
    assert b["path"][0] == [0, 0] and b["path"][-1] == [5, 0]
    assert b["pruned_path"] == b["path"]
    assert b["length"] <= a["pruned_length"] + 1e-9
    segs = zip(b["path"], b["path"][1:], strict=False)
    assert b["length"] == pytest.approx(sum(math.dist(p, q) for p, q in segs))


async def test_anyangle_in_world_frame_keeps_the_exact_ends(api):
    r = await api.post("/plan", json={"map": {**WALL, "origin": [10.0, 0.0]}, "frame": "world",
                                      "start": [10.2, 0.3], "goal": [15.7, 0.6], "planner": "anyangle"})
    assert r.status_code == 200, r.text
    b = r.json()
    assert b["path"][0] == pytest.approx([10.2, 0.3]) and b["path"][-1] == pytest.approx([15.7, 0.6])


async def test_anyangle_errors_are_the_planner_codes(api):
    r = await api.post("/plan", json={"map": {**SMALL_MAP}, "start": [1, 1], "goal": [3, 2],
                                      "planner": "anyangle"})
    assert (r.status_code, r.json()["error"]) == (400, "START_OCCUPIED")


async def test_unknown_planner_is_a_400_naming_the_known_ones(api):
    r = await api.post("/plan", json={"map": SMALL_MAP, "start": [0, 0], "goal": [3, 2], "planner": "rrt*"})
    assert r.status_code == 400
    assert r.json()["error"] == "INVALID_REQUEST"
    assert "planner" in r.json()["detail"] and "'rrt*'" in r.json()["detail"]
    assert "astar, anyangle" in r.json()["detail"]


async def test_openapi_lists_the_planners(api):
    schema = (await api.get("/openapi.json")).json()
    prop = schema["components"]["schemas"]["PlanRequest"]["properties"]["planner"]
    assert prop["enum"][:2] == ["astar", "anyangle"] and prop["default"] == "astar"


def _install_plugin(root: Path) -> None:
    """A package ``tinyplanner`` and its ``*.dist-info`` (entry point group lodestar.planners) under root."""
    (root / "tinyplanner").mkdir(parents=True)
    (root / "tinyplanner" / "__init__.py").write_text(textwrap.dedent('''
        import numpy as np
        from planning.waypoints import WaypointPlan

        class Straight:
            """Start to goal in one leg, whatever the map (a test planner)."""

            def plan(self, grid, start, goal, *, robot_radius, allow_unknown=False):
                pts = np.array([start, goal], float)
                return WaypointPlan("OK", "", pts, float(np.hypot(*(pts[1] - pts[0]))), expansions=7)

        def make():
            return Straight()
    '''))
    info = root / "tinyplanner-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tinyplanner\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[lodestar.planners]\nstraight = tinyplanner:make\n")


def test_a_planner_plugin_installed_by_entry_point_answers_over_http(serve, tmp_path):
    site = tmp_path / "site"
    _install_plugin(site)
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p)
    s = serve(env={"PYTHONPATH": path})
    with httpx.Client(base_url=s.url, timeout=30) as c:
        r = c.post("/plan", json={"map": WALL, "start": [0, 0], "goal": [5, 0], "planner": "straight"})
        assert r.status_code == 200, r.text
        b = r.json()
        # straight through the wall: only the plugin answers that
        assert (b["planner"], b["path"], b["expansions"]) == ("straight", [[0, 0], [5, 0]], 7)
        assert b["length"] == pytest.approx(5.0)
        prop = c.get("/openapi.json").json()["components"]["schemas"]["PlanRequest"]["properties"]["planner"]
        assert prop["enum"] == ["astar", "anyangle", "straight"]
        r = c.post("/plan", json={"map": WALL, "start": [0, 0], "goal": [5, 0], "planner": "rrt"})
        assert r.status_code == 400 and "astar, anyangle, straight" in r.json()["detail"]
