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
    wakes = (0.5 * period, *_INTAKE_WAKES_BUSY_S) if busy else _INTAKE_WAKES_S
    to_tick, seen = period, []
    for _ in range(50):  # follow the thread's sleeps from one tick to the next
        d = intake_sleep(to_tick, period, busy)
        assert d >= 0.0002
        to_tick -= d
        seen.append(round(to_tick, 6))
        if to_tick < 0:
            break
    if busy:  # mid-period, every ms of the last 8, then parked in the tick
        assert seen == [round(w, 6) for w in wakes] + [-0.0002]
    else:  # one wake a period, 3 ms before the tick, then the same instant before the next one
        assert seen == [round(w, 6) for w in wakes] + [round(wakes[0] - period, 6)]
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


@pytest.mark.timeout(60)
def test_a_sample_left_in_its_ring_keeps_its_arrival_time():
    """The intake thread wakes once a period: a sample read from its ring 40 ms after it came keeps the time
    it came (the router's stamp); a stamp from before the previous pass over the rings (a router's clock
    off this host's) gives the read's time, as before."""
    from service.node_intake import arrival

    ep = f"tcp/127.0.0.1:{free_port()}"
    client = make_config("client", connect=[ep])
    with zenoh.open(make_config("router", listen=[ep])), zenoh.open(client) as a, zenoh.open(client) as b:
        sub = b.declare_subscriber("lodestar/test/*", zenoh.handlers.RingChannel(4))
        pub = a.declare_publisher("lodestar/test/x")
        deadline = time.monotonic() + 20.0
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "the subscriber never matched"
            time.sleep(0.01)
        lo = time.monotonic()
        pub.put(b"x")
        sent = time.monotonic()
        time.sleep(0.04)
        sample = None
        while sample is None and time.monotonic() < deadline:
            sample = sub.try_recv()
        rx = time.monotonic()
        assert sample is not None and sample.timestamp is not None  # the router stamped it
        got = arrival(sample, rx, lo)
        assert lo <= got <= rx
        # it came within the hop of the put (a loaded box: the hop can take a few ms), not when it was read
        assert got - sent < 0.5 * (rx - sent), (got - sent, rx - sent)
        assert arrival(sample, rx, rx - 0.001) == rx  # not after the previous pass: the clocks disagree
