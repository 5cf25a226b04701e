"""Sub-period ticks (`NodeOptions.subticks`, service/node_tick.py; docs/sharding.md "Sub-period ticks").

- the step rule (`TickMixin._due`): a robot at the control rate, at any phase, is stepped at the first
  sub-tick after each pose; a faster one gets one command per control period in the long run;
- the node's tick driven in process (its own `_tick`, no Zenoh, commands caught at the publishers): with
  K = 1 every fresh robot is stepped every tick, a new pose or not (the tick as before); with K = 4 one
  command per pose, from the first sub-tick after its receipt, and a robot not stepped at a sub-tick is an
  obstacle to the one that is;
- live, on real Zenoh (127.0.0.1, free port, no scouting): a node at 20 Hz with K = 4 answers every pose
  from the first sub-tick that starts after the node received it, i.e. within one sub-period (12.5 ms) of
  its receipt, whatever the robot's phase; its commands answer each pose once.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from _subtick_node import in_process_node  # tests/service (on sys.path under pytest)
from prometheus_client import CollectorRegistry

from clients import protocol as wire
from clients.zenoh_config import free_port, make_config
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from service.node import ControllerNode, NodeOptions
from service.node_tick import STEP_TOLERANCE, TickMixin
from service.settings import Settings

PERIOD = 0.05


def test_the_option_comes_from_the_one_settings_definition(monkeypatch):
    assert NodeOptions.from_settings(Settings(subticks=4)).subticks == 4
    monkeypatch.setenv("LODESTAR_SUBTICKS", "2")
    assert NodeOptions.from_settings(Settings()).subticks == 2
    assert NodeOptions().subticks == 1
    for bad in (0, 9, 2.5, True):
        with pytest.raises(InvalidRequest, match="subticks must be an integer in 1..8"):
            NodeOptions(subticks=bad)


def _steps(pose_times: np.ndarray, k: int, duration: float) -> list[tuple[float, float]]:
    """(sub-tick start, pose receive time) of every step the rule makes for one robot."""
    r = SimpleNamespace(pose_rx=-np.inf, stepped_rx=-np.inf, step_tat=-np.inf)
    h = PERIOD / k
    out = []
    for j in range(int(duration / h)):
        now = j * h
        got = pose_times[pose_times <= now]
        if len(got):
            r.pose_rx = float(got.max())
        if TickMixin._due(r, now, PERIOD):
            r.stepped_rx, r.step_tat = r.pose_rx, max(r.step_tat, now) + PERIOD
            out.append((now, r.pose_rx))
    return out


@pytest.mark.parametrize("k", [2, 4, 8])
def test_a_robot_at_the_control_rate_is_stepped_at_the_first_sub_tick_after_each_pose(k):
    rng = np.random.default_rng(k)
    h = PERIOD / k
    for phase in rng.uniform(0.0, PERIOD, 20):
        poses = phase + PERIOD * np.arange(40) + rng.uniform(-0.002, 0.002, 40)  # 2 ms of clock jitter
        steps = _steps(poses, k, 2.0)
        assert [rx for _, rx in steps] == pytest.approx(poses[poses <= steps[-1][0]].tolist())  # each once
        waits = [now - rx for now, rx in steps]
        assert max(waits) < h + 1e-9  # the first sub-tick after it


def test_a_faster_robot_gets_one_command_per_control_period():
    poses = 0.003 + 0.02 * np.arange(200)  # 50 Hz against a 20 Hz control rate
    steps = _steps(poses, 4, 4.0)
    times = np.array([t for t, _ in steps])
    assert len(steps) <= 4.0 / PERIOD + 1
    assert np.diff(times).min() >= (1.0 - STEP_TOLERANCE) * PERIOD - 1e-9
    assert len(steps) >= 4.0 / PERIOD - 2  # and no fewer


def _in_process_node(k: int, robots: dict[str, tuple[float, float]]) -> tuple[ControllerNode, list]:
    """A node (not started: no session) with ``robots`` (id -> start) planned and served, each robot's goal
    6 m east of its start, its command publishers caught."""
    return in_process_node(k, robots, {r: (x + 6.0, y) for r, (x, y) in robots.items()})


def _drive(node: ControllerNode, k: int, phases: dict[str, float], periods: int) -> list[tuple[float, float]]:
    """Tick the node K times a period from 0 s; robot ``r`` sends a pose at ``phases[r] + j * PERIOD``
    (received at once). Returns each sub-tick's (start, peers in the controller)."""
    h = PERIOD / k
    sent = {r: 0 for r in phases}
    ticks = []
    for j in range(1, periods * k):
        now = j * h
        for r, ph in phases.items():
            t = ph + sent[r] * PERIOD
            if t <= now:
                sent[r] += 1
                node._inbox["pose"][wire.pose_key(r)] = (wire.Pose(t, 2.0 + 0.01 * sent[r], 5.0 if r == "a"
                                                                   else 6.0, 0.0, 0.1, 0.0).encode(), t)
        node._tick(now, PERIOD, now)
        mc = next(iter(node._maps.values()))
        ticks.append((now, set(mc.peers)))
    return ticks


def test_in_process_k1_steps_every_fresh_robot_every_tick():
    node, log = _in_process_node(1, {"a": (2.0, 5.0), "b": (2.0, 6.0)})
    # "b" sends a pose every third period only: K = 1 still commands it at every tick (its latest pose)
    h = PERIOD
    for j in range(1, 31):
        now = j * h
        node._inbox["pose"][wire.pose_key("a")] = (wire.Pose(now, 2.0, 5.0, 0.0, 0.1, 0.0).encode(), now)
        if j % 3 == 0:
            node._inbox["pose"][wire.pose_key("b")] = (wire.Pose(now, 2.0, 6.0, 0.0, 0.1, 0.0).encode(), now)
        node._tick(now, PERIOD, now)
    per = {r: [c for rid, c in log if rid == r] for r in ("a", "b")}
    assert len(per["a"]) == len(per["b"]) == 30
    assert len({c.pose_t for c in per["b"]}) == 11  # its first pose twice, then each new one three times
    assert {c.pose_t for c in per["a"]} == {j * h for j in range(1, 31)}
    assert all(r.stepped_rx == -np.inf and r.step_tat == -np.inf for r in node._robots.values())


def test_in_process_k4_one_command_per_pose_at_the_first_sub_tick_and_neighbours_as_obstacles():
    k = 4
    node, log = _in_process_node(k, {"a": (2.0, 5.0), "b": (2.0, 6.0)})  # 1 m apart: within the reach
    phases = {"a": 0.004, "b": 0.029}  # in different sub-periods of the period
    ticks = _drive(node, k, phases, 20)
    h = PERIOD / k
    starts = [t for t, _ in ticks]
    for r in phases:
        cmds = [c for rid, c in log if rid == r]
        stamps = [c.pose_t for c in cmds]
        assert len(stamps) == len(set(stamps)) >= 18, r  # one command per pose
        for c in cmds:  # from the first sub-tick after the pose (received when sent here)
            first = min(t for t in starts if t >= c.pose_t)
            assert c.t == pytest.approx(first) and c.t - c.pose_t < h + 1e-9, (r, c)
    # a sub-tick that steps one robot has the other as a peer (an obstacle), never itself
    stepped_at = {c.t: rid for rid, c in log}
    for now, peers in ticks:
        if now in stepped_at:
            other = "b" if stepped_at[now] == "a" else "a"
            assert peers == {"~" + other}, (now, peers)


@pytest.mark.timeout(120)
def test_live_k4_answers_each_pose_from_the_first_sub_tick_after_its_receipt():
    k = 4
    h = PERIOD / k
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = SimpleNamespace(zenoh_listen=[ep], zenoh_connect=[], zenoh_config=None, default_map="small")
    grid = OccupancyGrid(np.zeros((16, 40), bool), resolution=0.25)
    node = ControllerNode(settings, None, options=NodeOptions(rate_hz=1 / PERIOD, node_id="w0", subticks=k),
                          grids={"small": grid}, registry=CollectorRegistry())
    seen: list[tuple[float, float, float]] = []  # per sub-tick: its start, r1's pose t and receive time
    control = node._control

    def spy(now, dt, t_wall):
        r = node._robots.get("r1")
        if r is not None and r.pose is not None:
            seen.append((now, r.pose_t, r.pose_rx))
        control(now, dt, t_wall)

    node._control = spy
    node.start()
    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            cmds = s.declare_subscriber(wire.cmd_key("r1"), zenoh.handlers.RingChannel(1024))
            goal = s.declare_publisher(wire.goal_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
            pose = s.declare_publisher(wire.pose_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 60.0
            while not (goal.matching_status.matching and pose.matching_status.matching):
                assert time.monotonic() < deadline, "the node's subscribers never matched"
                time.sleep(0.02)
            goal.put(wire.Goal(8.0, 2.0, goal_id="g1").encode())
            got: list[wire.Command] = []
            sent: list[float] = []
            x = 1.0
            # a robot a little slower than the control rate: its phase walks through every sub-period
            while time.monotonic() < deadline and sum(1 for c in got if c.vx) < 40:
                sent.append(t := time.time())
                pose.put(wire.Pose(t, x, 2.0, 0.0, 0.0, 0.0).encode())
                x += 0.005
                time.sleep(PERIOD + 0.0031)
                while (sample := cmds.try_recv()) is not None:
                    got.append(wire.Command.decode(sample.payload.to_bytes()))
            time.sleep(0.1)
            while (sample := cmds.try_recv()) is not None:
                got.append(wire.Command.decode(sample.payload.to_bytes()))
    finally:
        node.close()
    moving = [c for c in got if c.vx]
    assert len(moving) >= 40, f"{len(moving)} moving commands (stats {node.stats.received})"
    stamps = [c.pose_t for c in got]
    assert len(stamps) == len(set(stamps)), "a pose answered twice"
    assert set(stamps) <= set(sent)
    # each pose: the sub-tick that first held it stepped it, and the sub-tick before did not hold it yet, so
    # it waited in the node less than the time between two sub-tick starts (a sub-period on schedule)
    first: dict[float, int] = {}
    for i, (_, pt, _) in enumerate(seen):
        first.setdefault(pt, i)
    starts = [now for now, _, _ in seen]
    waits = []
    for c in moving:
        i = first[c.pose_t]
        now, _, rx = seen[i]
        assert i > 0 and rx > starts[i - 1], "a pose held over a sub-tick without being stepped"
        waits.append(now - rx)
    gaps = np.diff(starts)
    assert max(waits) <= gaps.max() + 1e-6
    assert float(np.median(waits)) < h, (np.median(waits), h)  # measured: about half a sub-period
    # the node scheduled K sub-ticks a period: those run plus those skipped late, over the span they cover
    log = np.asarray(node.stats.tick_log, dtype=float)
    scheduled = len(log) + log[:, 3].sum()
    assert scheduled / (log[-1, 0] - log[0, 0]) == pytest.approx(k / PERIOD, rel=0.05)
