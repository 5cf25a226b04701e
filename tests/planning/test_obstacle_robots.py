"""`Controller.set_obstacle_robots`: robots that are only obstacles (other workers' robots, a worker's resting
ones) keep their slots between steps, and the steps are bit for bit those of removing each one and adding it
again with `set_robot` (what the node did before) for the robots the step serves; the obstacle-only rows
themselves get nothing of their own (`RobotBatch.obstacle_only`: zero command, "idle", state not stored;
tests/planning/test_obstacle_only.py)."""

from __future__ import annotations

import numpy as np
import pytest

from planning.control.batch import RobotBatch
from planning.control.state import slot_specs
from planning.controller import Controller, ControllerParams, Tracks
from planning.errors import InvalidRequest

#: what a robot is (radius, speed, key, ...), stored per slot; the carried state and the flag differ by design
_ROBOT_COLS = [name for name in slot_specs(RobotBatch) if name != "obstacle_only"]


def _outputs(bulk: bool) -> tuple[list[bytes], list[bytes]]:
    rng = np.random.default_rng(11)
    c = Controller(ControllerParams(mode="elliptic"))
    own = [f"r{k}" for k in range(12)]
    start = rng.uniform(0, 8, (12, 2))
    for k, r in enumerate(own):
        c.set_robot(r, radius=0.2, max_speed=0.5)
        c.set_path(r, np.array([start[k], start[k] + [6.0, 1.0]]))
    others = [f"~p{k}" for k in range(20)]
    opos = rng.uniform(0, 8, (20, 2))
    have: set[str] = set()
    out = []
    slots = []  # each present obstacle robot's stored row, every column, after it was (re)listed
    xy = start.copy()
    for s in range(60):
        present = [p for k, p in enumerate(others) if rng.random() < 0.5]  # a set that changes every step
        radius = {p: 0.15 + 0.01 * int(p[2:]) + 0.02 * (s % 3) for p in present}
        fresh = [p for p in present if p not in have]
        if bulk:
            c.set_obstacle_robots(fresh, np.array([radius[p] for p in fresh]), 0.5)
        else:
            for p in have - set(present):
                c.remove_robot(p)
            for p in fresh:
                c.set_robot(p, radius=radius[p], max_speed=0.5)
        have = set(present)
        slots.append(b"".join(np.ascontiguousarray(col[c.slots.slot(p)]).tobytes()
                              for p in present for col in map(c.slots.cols.get, _ROBOT_COLS)))
        poses = {r: [*xy[k], 0.0, 0.0, 0.0] for k, r in enumerate(own)}
        poses.update({p: [*opos[int(p[2:])], 0.0, 0.1, 0.0] for p in present})
        res = c.step(0.05 * s, poses, Tracks.empty(), 0.05)
        k = len(own)  # the served robots' rows
        out.append(b"".join(np.ascontiguousarray(a[:k]).tobytes() for a in (
            res.cmd_xy, res.cmd_vw, res.anchor, res.f_rep, res.safety_changed))
                   + repr(res.state[:k]).encode())
        xy = xy + np.asarray(res.cmd_xy)[: len(own)] * 0.05
    return out, slots


def test_obstacle_robots_step_as_removed_and_added_ones():
    bulk, each = _outputs(True), _outputs(False)
    assert bulk[0] == each[0]  # the steps' outputs
    assert bulk[1] == each[1]  # and what the controller keeps for each obstacle robot


def test_bad_obstacle_robots_are_refused_by_name():
    c = Controller(ControllerParams())
    with pytest.raises(InvalidRequest, match="radius must be > 0 m"):
        c.set_obstacle_robots(["~a", "~b"], np.array([0.2, 0.0]), 0.5)
    with pytest.raises(InvalidRequest, match="max_speed must be > 0 m/s"):
        c.set_obstacle_robots(["~a"], np.array([0.2]), float("nan"))
    with pytest.raises(ValueError, match="1 radii for 2 robots"):
        c.set_obstacle_robots(["~a", "~b"], np.array([0.2]), 0.5)
    c.set_obstacle_robots([], np.zeros(0), 0.5)
    assert c.robot_ids == []
