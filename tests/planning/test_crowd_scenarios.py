"""Issue 9's simulated crowd scenarios: every robot arrives, none collides, nobody zigzags.

Each shipped ``scenarios/crowd-*.json`` runs in the simulator with its own
controller settings; the assertions read the recorded log: arrival, wall
clearance (`min_clearance`), robot-robot and robot-obstacle separation
(computed here from the positions, by kind), and the path ratio (driven
length over the planned length). ``wall-escape.json`` is the README's known
limit of the perpendicular escape next to a wall.

Run as a script to print the measurement table of docs/crowd-behaviour.md::

    PYTHONPATH=. python tests/planning/test_crowd_scenarios.py [--params safety=false] [NAME ...]
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from planning.metrics import _segment_min_dist
from planning.scenario import Scenario, load_scenario
from planning.simulate import ScenarioResult, plan_robot_path, run_scenario

DIR = Path(__file__).resolve().parents[2] / "scenarios"
CROWD = ["crowd-aisle-swap", "crowd-intersection", "crowd-circle-swap", "crowd-random-tasks",
         "crowd-diff-drive"]


def load(name: str, **params) -> Scenario:
    sc = load_scenario(DIR / f"{name}.json")
    return dataclasses.replace(sc, params={**sc.params, **params}) if params else sc


@dataclass(frozen=True)
class CrowdFigures:
    """What one run measured (distances [m], times [s])."""

    name: str
    robots: int
    arrived: int
    wall_hits: int          # robots whose disc overlapped a blocked cell
    robot_hits: int         # robots that overlapped another robot
    obstacle_hits: int      # robots that overlapped a scripted obstacle
    min_wall: float         # least clearance to a blocked cell (inf without walls)
    min_robot: float        # least robot-robot gap between discs
    min_obstacle: float     # least robot-obstacle gap (inf without obstacles)
    path_ratio: float       # mean over robots of driven length / planned length
    max_path_ratio: float
    mean_time: float        # mean time to goal of the robots that arrived
    wall_s: float           # wall-clock time of the run

    def row(self) -> str:
        return (f"| {self.name} | {self.arrived}/{self.robots} | {self.wall_hits} / {self.robot_hits} / "
                f"{self.obstacle_hits} | {self.min_wall:.3f} | {self.min_robot:.3f} | "
                f"{self.min_obstacle:.3f} | {self.path_ratio:.3f} ({self.max_path_ratio:.3f}) | "
                f"{self.mean_time:.1f} | {self.wall_s:.1f} |")


def _pair_gaps(pos: np.ndarray, rad_a: np.ndarray, other: np.ndarray, rad_b: np.ndarray,
               same: bool) -> np.ndarray:
    """Least gap [m] between each disc of ``pos`` (T, N, 2) and any disc of ``other`` (T, M, 2), per robot."""
    n, m = pos.shape[1], other.shape[1]
    if m == 0 or len(pos) < 2:
        return np.full(n, np.inf)
    rel = pos[:, :, None, :] - other[:, None, :, :]          # (T, N, M, 2)
    d = _segment_min_dist(rel[:-1], rel[1:])                  # swept between samples
    gap = d - rad_a[None, :, None] - rad_b[None, None, :]
    if same:
        gap[:, np.arange(n), np.arange(n)] = np.inf
    gap = np.where(np.isnan(gap), np.inf, gap)
    return gap.min(axis=(0, 2))


def figures(name: str, sc: Scenario, res: ScenarioResult, wall_s: float) -> CrowdFigures:
    log = res.log
    pos = log.pos
    # a robot parked on its goal is still an obstacle; freeze positions after arrival as the log does
    robot_gap = _pair_gaps(pos, log.robot_radius, pos, log.robot_radius, True)
    obs_gap = _pair_gaps(pos, log.robot_radius, log.track_pos, log.track_radius, False)
    walls = np.array([np.inf if r.min_clearance is None else r.min_clearance for r in res.robots])
    ratios = []
    params = sc.controller_params()
    for q, r in enumerate(res.robots):
        spec = sc.robots[q]  # the path planned at the start (log.paths holds the last one, after replans)
        wp = plan_robot_path(sc.grid, spec.start, spec.goal, spec.radius, params)
        planned = float(np.hypot(*np.diff(wp, axis=0).T).sum()) if len(wp) > 1 else 0.0
        if r.reached and planned > 0:
            ratios.append(r.path_length / planned)
    times = [r.time_to_goal for r in res.robots if r.reached]
    return CrowdFigures(
        name, len(res.robots),
        sum(r.reached for r in res.robots), int((walls < 0).sum()), int((robot_gap < 0).sum()),
        int((obs_gap < 0).sum()), float(walls.min()), float(robot_gap.min()), float(obs_gap.min()),
        float(np.mean(ratios)) if ratios else float("nan"), float(np.max(ratios)) if ratios else float("nan"),
        float(np.mean(times)) if times else float("nan"), wall_s)


def run(name: str, **params) -> CrowdFigures:
    """Run ``scenarios/NAME.json`` (controller ``params`` overriding the file's) and measure it."""
    t0 = time.perf_counter()
    sc = load(name, **params)
    res = run_scenario(sc)
    return figures(name, sc, res, time.perf_counter() - t0)


# --------------------------------------------------------------------------- tests


@pytest.mark.parametrize("name", CROWD)
def test_crowd_scenario_all_arrive_none_collides(name):
    f = run(name)
    assert f.arrived == f.robots, f
    assert f.wall_hits == f.robot_hits == f.obstacle_hits == 0, f
    assert f.min_wall > 0 and f.min_robot > 0 and f.min_obstacle > 0, f


def test_aisle_swap_keeps_to_a_side_without_zigzag():
    sc = load("crowd-aisle-swap")
    res = run_scenario(sc)
    f = figures("crowd-aisle-swap", sc, res, 0.0)
    assert f.path_ratio < 1.05 and f.max_path_ratio < 1.15, f
    # every eastbound robot passes every westbound robot of its aisle on its right (below it, -y)
    pos, ids = res.log.pos, res.log.robot_ids
    passes = 0
    for q, a in enumerate(ids):
        for k, b in enumerate(ids):
            if a[:2] != b[:2] or "w" not in a[2:] or "e" not in b[2:]:
                continue
            dx = pos[:, q, 0] - pos[:, k, 0]
            cross = np.flatnonzero((dx[:-1] < 0) & (dx[1:] >= 0))
            assert len(cross) == 1, (a, b)  # they meet once, no back and forth
            t = cross[0]
            assert pos[t, q, 1] < pos[t, k, 1] - 0.5, (a, b, pos[t, q], pos[t, k])
            passes += 1
    assert passes == 4 * 3 * 3


def test_escape_next_to_a_wall_does_not_hit_it():
    """README's known limit: 1 m/s robot, 1 m/s obstacle 0.8 m aside, wall block 1.5 m off the line."""
    for mode in ("elliptic", "predictive"):
        for safety in (False, True):  # the escape itself respects the wall; the layer is not needed
            sc = dataclasses.replace(load("wall-escape", safety=safety), mode=mode)
            r = run_scenario(sc).robots[0]
            assert r.reached and not r.collided, (mode, safety, r)
            assert r.min_clearance > 0.05, (mode, safety, r)


# --------------------------------------------------------------------------- the measurement table


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main(argv: list[str]) -> int:
    params: dict = {}
    names: list[str] = []
    it = iter(argv)
    for a in it:
        if a == "--params":
            k, v = next(it).split("=", 1)
            params[k] = _value(v)
        else:
            names.append(a)
    print("| scenario | arrived | hits wall / robot / obstacle | min wall | min robot | min obstacle "
          "| path ratio mean (max) | mean time [s] | run [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in names or [*CROWD, "wall-escape"]:
        print(run(name, **params).row(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
