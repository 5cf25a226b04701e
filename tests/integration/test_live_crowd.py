"""A crowd over Zenoh: 12 robots swap the ends of three two-way aisles, through a real controller node.

Router (this process), controller node and fleet are separate parts on 127.0.0.1 free ports: the
controller is a ``lodestar controller`` process, the fleet a ``lodestar fleet`` process whose ground
truth (clients.fleet) judges every robot's disc against the map (its edge included), the other robots
and any obstacle track. Half the robots of each aisle drive east, half west, so they meet head-on in
aisles 2.2 m wide: every robot must arrive and none may touch a rack, a wall or another robot (the
crowd-aisle-swap scenario of the safety layer, live).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from clients.procs import child_process, controller_command, lodestar_command
from clients.zenoh_config import free_port, make_config

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import wait_for_controller  # noqa: E402

pytestmark = pytest.mark.timeout(150)

RES = 0.1
W, H = 180, 82                                  # 18 m x 8.2 m
AISLES = ((0.1, 2.3), (2.9, 5.1), (5.7, 7.9))    # three two-way aisles 2.2 m wide (y ranges, m)
RACK_X = (3.5, 14.5)                            # racks between them, cross aisles at both ends


def _rows() -> list[str]:
    rows = []
    for j in range(H):
        y = (j + 0.5) * RES
        rack_y = (2.3 <= y < 2.9) or (5.1 <= y < 5.7)
        rows.append("".join(
            "@" if i in (0, W - 1) or j in (0, H - 1) or (rack_y and RACK_X[0] <= (i + 0.5) * RES < RACK_X[1])
            else "." for i in range(W)))
    return rows                                  # row j holds y in [j, j + 1) * RES


def _robots() -> list[dict]:
    """Per aisle a column of two robots at each end, on the aisle's centre line, bound for the other end.

    Each column keeps its order (its leader goes farthest), so no robot has to pass one already parked:
    the only meetings are the head-on ones between the columns, in the 11 m of racks.
    """
    robots = []
    for a, (y0, y1) in enumerate(AISLES):
        y = round(0.5 * (y0 + y1), 2)
        for k, (east, west) in enumerate(((1.0, 17.0), (3.0, 15.0))):   # 2 m apart in each column
            robots.append({"id": f"a{a}e{k}", "start": [east, y], "goal": [east + 14.0, y], "max_speed": 0.8})
            robots.append({"id": f"a{a}w{k}", "start": [west, y], "goal": [west - 14.0, y], "max_speed": 0.8})
    return robots


def test_twelve_robots_swap_two_way_aisles_without_collision(tmp_path):
    map_path = tmp_path / "aisles.json"
    map_path.write_text(json.dumps({"resolution": RES, "origin": [0.0, 0.0], "rows": _rows()}))
    goals = tmp_path / "goals.json"
    robots = _robots()
    goals.write_text(json.dumps({"robots": robots}))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("router", listen=[endpoint])) as session, \
            child_process(controller_command([endpoint], rate_hz=20, default_map=str(map_path),
                                             data_dir=tmp_path, duration=140)):
        wait_for_controller(session)
        out = subprocess.run(
            lodestar_command("fleet", "--connect", endpoint, "--goals", str(goals), "--map-file",
                             str(map_path), "--duration", "60", "--rate", "40", "--batched", "--json"),
            capture_output=True, text=True, timeout=100)
    assert out.stdout.strip(), out.stderr[-3000:]
    doc = json.loads(out.stdout)
    s = doc["summary"]
    assert len(doc["robots"]) == len(robots) >= 10
    assert s["collisions"] == {"wall": 0, "robot": 0, "obstacle": 0}, doc
    for r in doc["robots"]:
        assert r["reached"] and not r["collided"], r
        assert r["final_distance"] <= 0.3, r
        assert r["min_clearance"] > 0 and r["min_separation"] > 0, r
        assert r["path_length"] >= 14.0 - 0.3, r         # drove the length of its aisle
    assert s["reached"] == len(robots) and s["ok"] is True
    assert out.returncode == 0, out.stderr[-3000:]
