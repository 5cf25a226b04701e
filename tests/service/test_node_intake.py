"""The controller node's intake (service/node_intake.py): the idle intake thread's few wakes a period, and
the tick's own drain at its start, which alone takes every kind of sample (docs/sharding.md, "Where a
worker's time goes")."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from prometheus_client import CollectorRegistry

from clients import protocol as wire
from clients.zenoh_config import free_port, make_config
from planning.grid import OccupancyGrid
from service.node import ControllerNode, NodeOptions
from service.node_intake import _INTAKE_FALLBACK_S, _INTAKE_WAKES_BUSY_S, _INTAKE_WAKES_S, intake_sleep


@pytest.mark.parametrize("busy", [False, True])
def test_the_idle_intake_wakes_at_its_instants_before_the_tick(busy):
    period = 0.05
    wakes = _INTAKE_WAKES_BUSY_S if busy else _INTAKE_WAKES_S
    to_tick, seen = period, []
    for _ in range(50):  # follow the thread's sleeps from one tick to the next
        d = intake_sleep(to_tick, period, busy)
        assert d >= 0.0002
        to_tick -= d
        seen.append(round(to_tick, 6))
        if to_tick < 0:
            break
    assert seen == [round(w, 6) for w in (0.5 * period, *wakes)] + [-0.0002]  # then parked in the tick
    assert intake_sleep(-0.01, period, busy) == _INTAKE_FALLBACK_S  # a tick behind its schedule
    assert intake_sleep(3.0, period, busy) == _INTAKE_FALLBACK_S  # no schedule yet


@pytest.mark.timeout(90)
def test_the_tick_alone_takes_goals_and_poses_without_the_intake_thread():
    """With the intake thread out of the way (a starved thread), the tick's own drain at its start takes the
    goal and the poses: the robot is planned and commanded, every command answering a pose it was sent."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    settings = SimpleNamespace(zenoh_listen=[ep], zenoh_connect=[], zenoh_config=None, default_map="small")
    grid = OccupancyGrid(np.zeros((16, 24), bool), resolution=0.25)
    node = ControllerNode(settings, None, options=NodeOptions(rate_hz=20.0, node_id="w0"),
                          grids={"small": grid}, registry=CollectorRegistry())
    node._intake_loop = lambda: None  # the thread starts and ends at once: only the tick drains the rings
    node.start()
    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            cmds = s.declare_subscriber(wire.cmd_key("r1"), zenoh.handlers.RingChannel(256))
            goal = s.declare_publisher(wire.goal_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
            pose = s.declare_publisher(wire.pose_key("r1"), congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 30.0
            while not (goal.matching_status.matching and pose.matching_status.matching):
                assert time.monotonic() < deadline, "the node's subscribers never matched"
                time.sleep(0.02)
            goal.put(wire.Goal(5.0, 1.0, goal_id="g1").encode())
            sent: set[float] = set()
            got = []
            while len(got) < 10 and time.monotonic() < deadline:
                t = time.time()
                sent.add(t)
                pose.put(wire.Pose(t, 1.0, 1.0, 0.0, 0.0, 0.0).encode())
                time.sleep(0.05)  # a robot's 20 Hz
                while (sample := cmds.try_recv()) is not None:
                    c = wire.Command.decode(sample.payload.to_bytes())
                    if c.pose_t is not None and (c.vx or c.vy):
                        got.append(c)
            assert len(got) >= 10, f"{len(got)} moving commands in 30 s (stats {node.stats.received})"
            assert all(c.pose_t in sent and c.worker == "w0" for c in got)
            assert node.stats.received["goal"] >= 1
    finally:
        node.close()
