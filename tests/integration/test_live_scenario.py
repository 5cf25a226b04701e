"""`lodestar scenario run FILE --live` (the real Zenoh loop, real time) agrees with the simulated-time run."""

from __future__ import annotations

import json
import subprocess

import pytest

from clients.live import TOLERANCES, compare
from clients.procs import lodestar_command
from planning.scenario import load_scenario
from planning.simulate import run_scenario

pytestmark = pytest.mark.timeout(120)

# A 1 m/s robot meets an oncoming 1 m/s obstacle 0.8 m to its side, next to a wall block: about 11.6 s.
# The block stays 2.5 m below the robot's line: with its top at 1.5 m (or 1 m, in some live runs) the
# elliptic escape pushes the robot into it, and a run that hits a wall diverges between live and sim.
SCENARIO = {
    "name": "live crossing",
    "map": {"width": 12, "height": 6, "resolution": 0.1, "rects": [[5, 0, 7, 0.5]]},
    "dt": 0.025, "duration": 30,
    "controller": {"mode": "elliptic", "rate_hz": 40},
    "robots": [{"id": "r1", "start": [1, 3], "goal": [11, 3], "max_speed": 1.0, "radius": 0.2}],
    "obstacles": [{"id": "o1", "radius": 0.2, "velocity": [-1.0, 0], "trigger": {"robot": "r1", "x_ge": 3},
                   "spawn": {"relative_to": "r1", "offset": [5, 0.8]}}],
}


def test_live_run_matches_the_simulated_run(tmp_path):
    path = tmp_path / "live-crossing.json"
    path.write_text(json.dumps(SCENARIO))
    sim_result = run_scenario(load_scenario(path))
    sim = sim_result.to_json()
    assert sim["robots"][0]["reached"] and not sim["robots"][0]["collided"]
    out = subprocess.run(lodestar_command("scenario", "run", str(path), "--live", "--json"),
                         capture_output=True, text=True, timeout=100)
    # same exit status as the simulated run: 0 when it reached without collision, else 1 (never 2)
    assert out.returncode == (0 if sim_result.success else 1), out.stdout + out.stderr
    live = json.loads(out.stdout)
    assert live["name"] == sim["name"] and live["mode"] == sim["mode"]
    assert set(live["robots"][0]) == set(sim["robots"][0])
    assert compare(sim, live) == [], (sim, live, TOLERANCES)
    # the live run is a real run, not a copy of the simulation
    assert live["robots"][0]["time_to_goal"] != sim["robots"][0]["time_to_goal"]


def test_compare_reports_each_disagreement():
    row = {"id": "r1", "reached": True, "collided": False, "time_to_goal": 10.0, "path_length": 10.0,
           "min_separation": 0.5, "min_clearance": 0.3, "response_time": 1.0, "avoidance_distance": 2.0}
    sim = {"robots": [row]}
    assert compare(sim, {"robots": [dict(row, time_to_goal=10.4)]}) == []
    problems = compare(sim, {"robots": [dict(row, collided=True, path_length=11.0, response_time=None)]})
    assert len(problems) == 3
    assert any("collided" in p for p in problems) and any("path_length" in p for p in problems)
    assert any("response_time" in p for p in problems)
