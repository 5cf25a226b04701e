"""Resting robots at sub-period ticks are obstacles to the stepped ones (service/node_tick.py `_resting`;
docs/sharding.md "Resting robots: already obstacle-only").

Two robots of one worker drive head-on at each other in a closed loop, the node's own ``_tick`` driven in
process (no Zenoh, commands caught at the publishers), each robot moving at its latest command at 1 ms
resolution and sending its pose once a control period at its own phase:

- at K = 4 the two are at different sub-tick phases, so each is stepped while the other rests: the resting one
  enters the step as an obstacle-only robot (``~`` id, no path, as another worker's robot), both keep apart
  (their distance never below 2 r), and with `_resting` emptied they touch (the test can fail);
- at K = 1 both are stepped at every tick, no robot ever rests (no ``~`` id in any step) and they keep apart.
"""

from __future__ import annotations

import numpy as np
import pytest
from _subtick_node import in_process_node  # tests/service (on sys.path under pytest)

from clients import protocol as wire
from service import node_tick
from service.node import ControllerNode

PERIOD = 0.05
RADIUS = 0.2
SPEED = 0.5
#: integration step of the robots' motion between poses [s]
DT_SIM = 0.001
STARTS = {"a": (3.0, 10.0), "b": (11.0, 10.02)}  # 8 m apart, head-on (2 cm off the line)


def _node(k: int) -> tuple[ControllerNode, list]:
    """A node (not started) at K = ``k`` serving "a" and "b", each with its goal at the other's start."""
    return in_process_node(k, STARTS, {"a": STARTS["b"], "b": STARTS["a"]}, radius=RADIUS, max_speed=SPEED)


def _head_on(k: int, phases: dict[str, float], seconds: float) -> dict:
    """Drive the two robots for ``seconds``; robot ``r`` sends its pose at ``phases[r] + j * PERIOD``.

    Returns the smallest centre distance [m] over the run (sampled every `DT_SIM`), how far each got along
    x [m], the controller's ``~`` ids at each step that stepped a robot, and the commands."""
    node, log = _node(k)
    seen: list[tuple[set, set]] = []  # (own robots stepped, obstacle-only robots) per step

    def spy(mc):  # the map's controller is made when the first plan is applied (the first tick below)
        step = mc.step

        def stepped(t, poses, tracks, dt, pose_age=None, **kw):
            seen.append(({r for r in poses if r[0] != "~"}, {r for r in poses if r[0] == "~"}))
            return step(t, poses, tracks, dt, pose_age, **kw)

        mc.step = stepped

    wrapped: set[str] = set()

    def hook() -> None:
        for mid, mc in node._maps.items():
            if mid not in wrapped:
                wrapped.add(mid)
                spy(mc)

    node.tick_hook = hook
    xy = {r: np.array(p) for r, p in STARTS.items()}
    vel = {r: np.zeros(2) for r in STARTS}
    sent = dict.fromkeys(STARTS, 0)
    h = PERIOD / k
    ticks = [j * h for j in range(1, int(round(seconds / h)) + 1)]
    t, dmin, mark = 0.0, np.inf, 0
    for now in ticks:
        while t < now - 1e-12:  # the robots drive their commands until this sub-tick
            for r in xy:
                xy[r] = xy[r] + vel[r] * DT_SIM
            t += DT_SIM
            dmin = min(dmin, float(np.hypot(*(xy["a"] - xy["b"]))))
        for r, ph in phases.items():
            pt = ph + sent[r] * PERIOD
            if pt <= now + 1e-12:
                sent[r] += 1
                x, y = xy[r]
                vx, vy = vel[r]
                node._inbox["pose"][wire.pose_key(r)] = (wire.Pose(pt, float(x), float(y), 0.0, float(vx),
                                                                   float(vy)).encode(), pt)
        node._tick(now, PERIOD, now)
        for rid, c in log[mark:]:
            vel[rid] = np.array([c.vx, c.vy])
        mark = len(log)
    node.close()
    return {"dmin": dmin, "progress": {"a": xy["a"][0] - STARTS["a"][0], "b": STARTS["b"][0] - xy["b"][0]},
            "seen": seen, "commands": log}


@pytest.fixture(scope="module")
def k4_phases() -> dict[str, float]:
    return {"a": 0.004, "b": 0.029}  # in different sub-periods (K = 4: 12.5 ms each)


def test_k4_two_own_robots_at_different_phases_closing_head_on_keep_apart(k4_phases):
    run = _head_on(4, k4_phases, 16.0)
    assert run["dmin"] >= 2 * RADIUS, run["dmin"]
    assert min(run["progress"].values()) > 6.0, run["progress"]  # they passed each other (8 m apart)
    # each step answered one robot, with the other in it as an obstacle-only robot once they were near
    steps = [(own, obs) for own, obs in run["seen"] if own]
    assert all(len(own) == 1 for own, _ in steps)
    near = [(own, obs) for own, obs in steps if obs]
    assert len(near) >= 20
    assert all(obs == {"~" + ({"a", "b"} - own).pop()} for own, obs in near)


def test_k4_without_the_resting_rows_they_touch(k4_phases, monkeypatch):
    """The check above can fail: with `_resting` entering nobody, neither robot sees the other."""
    monkeypatch.setattr(node_tick, "_resting", lambda rest, *a: ([], np.zeros((0, 5))))
    run = _head_on(4, k4_phases, 16.0)
    assert run["dmin"] < 2 * RADIUS, run["dmin"]


def test_k1_both_stepped_every_tick_no_robot_rests_and_they_keep_apart():
    run = _head_on(1, {"a": 0.0, "b": 0.0}, 16.0)
    assert run["dmin"] >= 2 * RADIUS, run["dmin"]
    assert min(run["progress"].values()) > 6.0, run["progress"]
    assert all(own == {"a", "b"} and not obs for own, obs in run["seen"])
