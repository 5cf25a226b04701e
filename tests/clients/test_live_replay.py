"""`clients.live_replay.replay_timed` on a live log built from a simulated run.

The log is what a punctual live run would record: a robot tick every period,
a command answering each tick's pose one hop later. Cut before the robot
arrives, as a live run stops once the live robot arrived while a slightly
slower replay has not, the replay must settle past the log's end.
"""

from __future__ import annotations

import numpy as np
import pytest

from clients import protocol as P  # noqa: N812
from clients.live_replay import replay_timed
from planning.scenario import load_scenario
from planning.simulate import run_scenario

SCENARIO = {
    "name": "replay straight",
    "map": {"width": 12, "height": 6, "resolution": 0.1, "rects": []},
    "dt": 0.025, "duration": 30,
    "controller": {"mode": "elliptic", "rate_hz": 40},
    "robots": [{"id": "r1", "start": [1, 3], "goal": [11, 3], "max_speed": 1.0, "radius": 0.2}],
    "obstacles": [],
}
T_GO = 1000.0      # wall time [s] of script time 0
HOP = 0.004        # command arrival after the pose it answers [s]


def _live_log(cut_s: float):
    """(scenario, params, robots_out, obst_out, path_msgs) of a punctual live run cut at ``cut_s``."""
    scenario = load_scenario(SCENARIO)
    sim = run_scenario(scenario)
    lg = sim.log
    keep = lg.t <= cut_s
    t = lg.t[keep]
    walls = np.concatenate([[T_GO - scenario.dt], T_GO + t])
    pos = np.concatenate([lg.pos[:1], lg.pos[keep]])[:, 0]
    vel = np.gradient(pos, walls, axis=0)
    states = np.column_stack([pos, np.zeros(len(pos)), vel])
    commands = [(float(w) + HOP, 1.0, 0.0, 1.0, 0.0, float(w), "navigating", float(w)) for w in walls[1:]]
    robots_out = {"ids": ["r1"], "t": walls.tolist(), "states": states.tolist(), "commands": [commands]}
    obst_out = {"ids": [], "wall": [], "pos": [], "vel": []}
    path = P.PathMsg(t=T_GO - 0.5, map_id="m", waypoints=((1.0, 3.0), (11.0, 3.0)), length=10.0).encode()
    return scenario, scenario.controller_params(), robots_out, obst_out, {"r1": [path]}


def test_a_replay_cut_before_arrival_settles_at_the_goal():
    scenario, params, robots_out, obst_out, paths = _live_log(cut_s=9.5)
    goal = np.asarray(scenario.robots[0].goal)
    t, pos = replay_timed(scenario, params, robots_out, obst_out, T_GO, paths, cmd_timeout=0.5, first=0,
                          settle_s=0.0)
    assert np.hypot(*(pos[-1, 0] - goal)) > 0.5          # the live log ends short of the goal
    t_set, pos_set = replay_timed(scenario, params, robots_out, obst_out, T_GO, paths, cmd_timeout=0.5,
                                  first=0, settle_s=3.0)
    n = len(t)
    np.testing.assert_array_equal(t_set[:n], t)           # the live ticks replay as before
    np.testing.assert_array_equal(pos_set[:n], pos)
    assert np.hypot(*(pos_set[-1, 0] - goal)) <= params.goal_tolerance
    assert t_set[-1] < t[-1] + 3.0                        # it stopped once arrived, not at the bound
    assert np.diff(t_set[n - 1:]) == pytest.approx(scenario.dt)


def test_a_replay_that_arrived_within_the_log_adds_no_tick():
    scenario, params, robots_out, obst_out, paths = _live_log(cut_s=25.0)
    t, pos = replay_timed(scenario, params, robots_out, obst_out, T_GO, paths, cmd_timeout=0.5, first=0)
    assert len(t) == len(robots_out["t"])
    assert np.hypot(*(pos[-1, 0] - np.asarray(scenario.robots[0].goal))) <= params.goal_tolerance
