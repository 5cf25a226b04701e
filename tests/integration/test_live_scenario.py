"""The live loop (`clients.live.run_live`: real Zenoh, real time) agrees with the simulated-time run.

The live run measures its own punctuality (`clients.live.measured_slack`,
`clients.live.punctual`) and is replayed in simulated time under exactly the
timing it measured (`clients.live_replay.replay_timed`). The replay must
always agree: it checks the loop computes the law. The simulated-time run must
agree when the run was on schedule; a run off schedule is repeated once
(never a run that disagreed while on time). See docs/testing.md.
"""

from __future__ import annotations

import json
import subprocess
import warnings

import numpy as np
import pytest

from clients.live import TOLERANCES, compare, measured_slack, punctual, run_live
from clients.procs import lodestar_command
from planning.scenario import load_scenario
from planning.simulate import run_scenario

pytestmark = pytest.mark.timeout(150)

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


def _on_schedule(timing: dict) -> list[str]:
    """Why a run was off schedule (empty: on schedule).

    A robot or obstacle process held up (`punctual`), more than one controller period of
    measured slack, or a command answering a pose more than four periods old.
    """
    period = timing["periods"]["controller"]
    late = {rid: round(s, 3) for rid, s in timing["slack"].items() if s > period}
    why = [f"commands late by {late} s (more than one period, {period:g} s)"] if late else []
    if timing["pose_age_max"] > 4 * period:
        why.append(f"a command answered a pose {timing['pose_age_max']:.3f} s old (more than 4 periods)")
    return punctual(timing) + why


@pytest.mark.exclusive   # failed beside a second xdist worker at load 5 (min_clearance 0.33 vs 0.67 m)
def test_live_run_matches_the_simulated_run(tmp_path):
    """The live loop computes the simulated law, and on schedule it also matches the simulated run.

    1. Always (whatever the machine's load): the live run agrees with its replay under its own
       measured timing (`clients.live_replay.replay_timed`: the same robot model and controller at
       the live instants), within `TOLERANCES`, no robot position further than 0.25 m from its
       replay (measured: 1 mm to 6 cm at load 10-12). A wrong frame or parameter, a codec error or a
       stale track in the node fails this; a late scheduler does not.
    2. When the run was on schedule (`_on_schedule`): it agrees with the simulated-time run too.
       An evasion beside a wall is sensitive to late commands (measured: 0.05 s of slack and a few
       stale poses ended 0.55 m closer to the wall and 2 s later, and the replay ended there too), so
       a run off schedule is repeated once and then judged by 1 alone.
    """
    scenario = load_scenario(SCENARIO)
    sim_result = run_scenario(scenario)
    sim = sim_result.to_json()
    assert sim["robots"][0]["reached"] and not sim["robots"][0]["collided"]
    runs = []
    for attempt in range(2):  # a second run only after a run off schedule
        work = tmp_path / f"run{attempt}"
        work.mkdir()
        timing: dict = {}
        live_result = run_live(SCENARIO, workdir=work, timing=timing)
        law = compare(timing["replay"], live_result)
        assert law == [] and timing["replay_deviation_m"] <= TOLERANCES["path_length"][0], (
            law, timing["replay_deviation_m"], live_result.to_json(), timing["replay"].to_json())
        off = _on_schedule(timing)
        problems = compare(sim_result, live_result, slack=timing["slack"])
        runs.append((problems, off, timing["slack"], timing["pose_age_max"], timing["replay_deviation_m"]))
        if not off:
            break
        warnings.warn(f"live run {attempt + 1} was off schedule and is judged against its replay only: "
                      f"{off}; against the simulated run: {problems or 'agrees'}", stacklevel=1)
    if not off:
        assert problems == [], (runs, sim, live_result.to_json(), TOLERANCES)
    live = live_result.to_json()
    assert live["name"] == sim["name"] and live["mode"] == sim["mode"]
    assert set(live["robots"][0]) == set(sim["robots"][0])
    assert live_result.final_state == ["reached"] and live["robots"][0]["reached"]
    # the live run is a real run, not a copy of the simulation or of the replay
    assert live["robots"][0]["time_to_goal"] != sim["robots"][0]["time_to_goal"]
    assert timing["replay_deviation_m"] > 0
    assert timing["robot_gap_max"] > 0 and timing["obstacle_gap_max"] > 0


def test_cli_live_reaches_the_live_runner_and_refuses_parameter_overrides(tmp_path):
    """``lodestar scenario run --live`` goes through `run_live` (the run itself is tested above)."""
    path = tmp_path / "override.json"
    path.write_text(json.dumps({**SCENARIO, "controller": {**SCENARIO["controller"], "params": {"eta": 3}}}))
    out = subprocess.run(lodestar_command("scenario", "run", str(path), "--live", "--json"),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stdout == ""
    assert "--live runs the controller node with its default parameters" in out.stderr
    assert "overrides eta" in out.stderr


def test_compare_reports_each_disagreement():
    row = {"id": "r1", "reached": True, "collided": False, "time_to_goal": 10.0, "path_length": 10.0,
           "min_separation": 0.5, "min_clearance": 0.3, "response_time": 1.0, "avoidance_distance": 2.0}
    sim = {"robots": [row]}
    assert compare(sim, {"robots": [dict(row, time_to_goal=10.79)]}) == []   # 0.5 s + 3 % of 10 s
    assert len(compare(sim, {"robots": [dict(row, time_to_goal=10.81)]})) == 1
    problems = compare(sim, {"robots": [dict(row, collided=True, path_length=11.0, response_time=None)]})
    assert len(problems) == 3
    assert any("collided" in p for p in problems) and any("path_length" in p for p in problems)
    assert any("response_time" in p for p in problems)


def test_measured_delay_widens_only_the_time_tolerances_and_only_towards_later():
    row = {"id": "r1", "reached": True, "collided": False, "time_to_goal": 10.0, "path_length": 10.0,
           "min_separation": 0.5, "min_clearance": 0.3, "response_time": 1.0, "avoidance_distance": 2.0}
    sim = {"robots": [row]}
    late = {"robots": [dict(row, time_to_goal=11.5, response_time=2.0)]}
    assert len(compare(sim, late)) == 2
    assert compare(sim, late, slack={"r1": 1.0}) == []
    early = {"robots": [dict(row, time_to_goal=8.5)]}
    assert len(compare(sim, early, slack={"r1": 5.0})) == 1
    longer = {"robots": [dict(row, path_length=11.0)]}
    assert len(compare(sim, longer, slack={"r1": 5.0})) == 1


def _log_with_commands_at(times, *, dt=0.025, n=400):
    """A straight 1 m/s run sampled every ``dt`` with fresh commands at the samples nearest ``times``."""
    res = run_scenario(load_scenario(SCENARIO))
    lg = res.log
    cmd = np.full_like(lg.cmd, np.nan)
    for t in times:
        cmd[int(np.argmin(np.abs(lg.t - t))), 0] = (1.0, 0.0)
    return res, type(lg)(**{**lg.__dict__, "cmd": cmd})


def test_measured_slack_is_the_command_gaps_beyond_two_periods():
    scenario = load_scenario(SCENARIO)
    res, lg = _log_with_commands_at(np.arange(0.0, 20.0, 0.025))
    on_time = type(res)(**{**res.__dict__, "log": lg})
    assert measured_slack(scenario, on_time)["r1"] == pytest.approx(0.0, abs=1e-9)
    # a 1.5 s silence in the middle of the run: 1.5 s - 2 periods (0.05 s) lost
    ts = np.arange(0.0, 20.0, 0.025)
    _, lg = _log_with_commands_at(ts[(ts < 5.0) | (ts > 6.5 - 1e-9)])
    held = type(res)(**{**res.__dict__, "log": lg})
    assert measured_slack(scenario, held)["r1"] == pytest.approx(1.5 - 0.05, abs=0.026)


def test_punctual_names_a_held_up_process():
    assert punctual({"robot_gap_max": 0.05, "obstacle_gap_max": 0.05}) == []
    why = punctual({"robot_gap_max": 1.3, "obstacle_gap_max": 0.9})
    assert len(why) == 2 and "robots" in why[0] and "obstacle" in why[1]
