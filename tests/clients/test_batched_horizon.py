"""The validity horizon on batched command replies (`clients.protocol.BatchedCommands` ``hold_s``, ``brake``).

The wire (JSON and binary, rows without a horizon, the old format kept when no row has one, refusals); a
batched `clients.sim_robot.SimFleet` without a network fed real encoded batches, driven straight at a
wall by commands bounded with `planning.safety.wall_speed` while its worker stalls once in the middle of a
tick (as tests/clients/test_command_horizon.py does for per-robot commands: the old rule, held 0.15 s from
arrival whatever the batch said, enters the wall); the bench loop's reply handling
(`bench.zenoh_loop.apply_reply`, `held_velocity`); and the controller node's batched reply over Zenoh.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from _wall_drive import STEP, drive_at_wall  # tests/clients (on sys.path under pytest)
from prometheus_client import CollectorRegistry

from bench.zenoh_loop import apply_reply, held_velocity
from clients import protocol as P  # noqa: N812
from clients.command_filter import STALE_DECEL, STALE_HOLD_S, command_hold
from clients.sim_robot import SimFleet, SimRobot
from clients.zenoh_config import free_port, make_config
from planning.grid import OccupancyGrid
from planning.safety import command_horizon
from service.node import ControllerNode, NodeOptions

NAN = math.nan


# ------------------------------------------------------------------------------------------------ the wire

@pytest.mark.parametrize("binary", [False, True])
def test_rows_carry_their_horizon_and_rows_without_one_stay_without(binary):
    m = P.BatchedCommands(2.0, 7, ("a", "b", "c"), np.array([[0.3, 0, 0, 0], [0, 0, 0, 0], [0, 0.1, 0, 0]]),
                          np.array([1.9, 1.95, 1.9]), ("navigating", "planning", "navigating"),
                          np.array([0.08, NAN, 0.125]), np.array([0.4, NAN, 0.26]))
    raw = m.encode(binary=binary)
    assert raw[:4] == (b"LSC2" if binary else b'{"t"')
    back = P.BatchedCommands.decode(raw)
    np.testing.assert_array_equal(back.hold_s, m.hold_s)
    np.testing.assert_array_equal(back.brake, m.brake)
    assert back.ids == m.ids and back.seq == 7 and back.states == m.states
    # no row with a horizon: the format before the addition (older decoders read it), None back
    old = P.encode_batched_commands(2.0, 8, ["a"], [[0.0] * 4], [1.9], ["planning"], binary=binary,
                                    hold_s=[NAN], brake=[NAN])
    assert old == P.encode_batched_commands(2.0, 8, ["a"], [[0.0] * 4], [1.9], ["planning"], binary=binary)
    assert (old[:4] == b"LSC1") if binary else b"hold_s" not in old
    assert P.BatchedCommands.decode(old).hold_s is None


@pytest.mark.parametrize(("payload", "reason"), [
    (b'{"t":1,"seq":1,"ids":["a"],"cmds":[[0,0,0,0]],"pose_t":[0],"states":["idle"],"hold_s":[0.1]}',
     "bad_value"),                                                         # hold_s without brake
    (b'{"t":1,"seq":1,"ids":["a"],"cmds":[[0,0,0,0]],"pose_t":[0],"states":["idle"],"hold_s":[0.1],'
     b'"brake":[null]}', "bad_value"),                                     # a row with one of the two
    (b'{"t":1,"seq":1,"ids":["a"],"cmds":[[0,0,0,0]],"pose_t":[0],"states":["idle"],"hold_s":[-0.1],'
     b'"brake":[1]}', "out_of_range"),
    (b'{"t":1,"seq":1,"ids":["a","b"],"cmds":[[0,0,0,0],[0,0,0,0]],"pose_t":[0,0],"states":["idle","idle"],'
     b'"hold_s":[0.1],"brake":[1]}', "bad_shape"),
])
def test_bad_horizons_are_refused(payload, reason):
    with pytest.raises(P.ProtocolError) as e:
        P.BatchedCommands.decode(payload)
    assert e.value.reason == reason
    # and never written
    with pytest.raises(P.ProtocolError):
        P.encode_batched_commands(0.0, 1, ["a"], [[0.0] * 4], [0.0], ["idle"], hold_s=[math.inf], brake=[1.0])
    with pytest.raises(P.ProtocolError):
        P.encode_batched_commands(0.0, 1, ["a"], [[0.0] * 4], [0.0], ["idle"], hold_s=[0.1], brake=[NAN],
                                  binary=True)


# ------------------------------------------------------------------- a batched fleet against the wall

def _drive_at_wall(fleet: SimFleet, **kw) -> float:
    """Robot r1's commands come batched with a second robot's planning row (zero command, no horizon),
    binary."""
    def encode(t, cmd, seq, pose_t, hold_s, brake):
        return P.encode_batched_commands(t, seq, ["r1", "r2"], [[cmd, 0.0, 0.0, 0.0], [0.0] * 4],
                                         [pose_t, pose_t], ["navigating", "planning"], binary=True,
                                         hold_s=[hold_s, NAN], brake=[brake, NAN])
    return drive_at_wall(fleet, encode, P.cmds_key("f"), t_end=4.0, **kw)


def _fleet(**kw) -> SimFleet:
    return SimFleet(None, [SimRobot("r1", 0.0, 0.0, max_speed=1.0), SimRobot("r2", 0.0, 5.0, max_speed=1.0)],
                    rate_hz=1 / STEP, cmd_timeout=0.5, follow_owner=False, record=False, fleet="f",
                    batched_replies=True, stale_hold_s=STALE_HOLD_S, **kw)


def test_a_batched_fleet_brakes_at_its_rows_horizon_when_its_worker_stalls():
    # stalls starting at the robot's last approach (about 2.5 s in), at every phase of a tick
    stalls = np.arange(2.35, 2.6, 0.02)
    fleets = [_fleet() for _ in stalls]
    least_new = min(_drive_at_wall(f, max_accel=3.0, stall_at=s, stall_for=0.6)
                    for f, s in zip(fleets, stalls, strict=True))
    least_old = min(_drive_at_wall(_fleet(use_horizon=False), max_accel=3.0, stall_at=s, stall_for=0.6)
                    for s in stalls)
    assert least_new >= -1e-3, least_new        # within a robot cycle's travel of the rule's bound
    # the old rule (held 0.15 s from arrival, then 1 m/s^2, whatever the batch said) enters the wall: 99 mm
    assert least_old < -5e-2, (least_old, least_new)
    for f in fleets:
        assert f.horizon_counts["with_horizon"] > 50 and f.horizon_counts["late_on_arrival"] > 0
        # the planning row without a horizon is held as before (stale_hold_s, the robot's own braking)
        assert (float(f.cmd_hold[1]), float(f.cmd_decel[1])) == (STALE_HOLD_S, STALE_DECEL)


# ------------------------------------------------------------------------------ the bench loop's robots

def test_the_bench_loop_holds_each_row_to_its_horizon_then_brakes():
    index = {"a": 0, "b": 1, "c": 2}
    vel, heard, horizon = np.zeros((3, 2)), np.zeros(3, bool), np.full((3, 3), NAN)
    raw = P.encode_batched_commands(5.0, 1, ["a", "b"], [[1.0, 0, 0, 0], [0, 0.5, 0, 0]], [10.0, 10.0],
                                    ["navigating", "navigating"], binary=True, hold_s=[0.1, NAN],
                                    brake=[2.0, NAN])
    assert apply_reply(raw, -1, index, vel, heard, horizon, 10.05) == 5.0
    assert heard.tolist() == [True, True, False]
    h, d = command_hold(10.05, 10.0, 0.1, 2.0)
    np.testing.assert_allclose(horizon[0], [10.05, float(h), float(d)])
    assert math.isnan(horizon[1, 1])
    np.testing.assert_allclose(held_velocity(vel, horizon, 10.08), vel)       # within its horizon
    # 0.15 s past arrival: 0.1 s past the horizon at 2 m/s^2 -> 0.8 m/s; row b (no horizon) unchanged
    np.testing.assert_allclose(held_velocity(vel, horizon, 10.2), [[0.8, 0], [0, 0.5], [0, 0]])
    # a per-robot command with one, and a batch without: back to the old rule for its rows
    c = P.encode_command(6.0, 0.0, 1.0, 0.0, 0.0, 1, 10.3, "navigating", "w0", 0.1, 1.0)
    apply_reply(c, 2, index, vel, heard, horizon, 10.3)
    np.testing.assert_allclose(held_velocity(vel, horizon, 10.9)[2], [0, 0.5])
    apply_reply(P.encode_batched_commands(7.0, 2, ["a"], [[1.0, 0, 0, 0]], [10.3], ["navigating"]), -1, index,
                vel, heard, horizon, 10.3)
    np.testing.assert_allclose(held_velocity(vel, horizon, 11.0)[0], [1.0, 0])


# ------------------------------------------------------------------------------ the node's batched reply

@pytest.mark.timeout(60)
def test_the_node_s_batched_reply_carries_the_horizon_of_each_commanded_row():
    ep = f"tcp/127.0.0.1:{free_port()}"
    occ = np.zeros((16, 24), bool)
    occ[0:10, 12] = True
    settings = SimpleNamespace(zenoh_listen=[ep], zenoh_connect=[], zenoh_config=None, default_map="small",
                               rate_hz=20.0)
    node = ControllerNode(settings, None, options=NodeOptions(rate_hz=20.0, node_id="w0"),
                          grids={"small": OccupancyGrid(occ, resolution=0.25)}, registry=CollectorRegistry())
    node.start()
    got: list[P.BatchedCommands] = []
    moving = threading.Event()
    ids = ("b1", "b2")

    def on_cmds(smp: zenoh.Sample) -> None:
        m = P.BatchedCommands.decode(smp.payload.to_bytes())
        got.append(m)
        if m.hold_s is not None and set(m.ids) == set(ids) and np.isfinite(m.hold_s).all():
            moving.set()

    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            sub = s.declare_subscriber(P.cmds_key("f1"), on_cmds)
            for k, rid in enumerate(ids):
                pub = s.declare_publisher(P.goal_key(rid), congestion_control=zenoh.CongestionControl.BLOCK)
                end = time.monotonic() + 10
                while not pub.matching_status.matching and time.monotonic() < end:
                    time.sleep(0.02)
                pub.put(P.Goal(5.0, 0.5 + k, radius=0.15).encode())
                pub.undeclare()
            pub = s.declare_publisher(P.poses_key("f1"))
            end = time.monotonic() + 30
            n = 0
            while not moving.is_set() and time.monotonic() < end:   # poses until both rows come with one
                n += 1
                rows = np.array([[1.0, 0.5 + k, 0.0, 0.0, 0.0] for k in range(2)])
                pub.put(P.BatchedPoses(time.time(), ids, rows, "batched").encode(binary=n % 2 == 0))
                moving.wait(0.05)
            sub.undeclare()
    finally:
        node.close()
    assert moving.is_set(), got[-3:]
    full = [m for m in got if m.hold_s is not None and np.isfinite(m.hold_s).all()]
    max_accel = node._params.max_accel
    for m in full:
        # hold_s: a tick plus the pose's age (the node's budget), braking as `command_horizon` says for it
        assert (m.hold_s >= 0.05 - 1e-9).all() and (m.hold_s <= 0.05 + 1.0 + 1e-9).all(), m.hold_s
        np.testing.assert_allclose(m.brake, command_horizon(0.05, max_accel, m.hold_s - 0.05)[1], rtol=1e-9)
    # rows of robots still planning (zero commands) carry none
    assert all(math.isnan(h) for m in got if m.hold_s is not None
               for h, st in zip(m.hold_s.tolist(), m.states, strict=True) if st == "planning")


@pytest.mark.parametrize("ids", [["a", "b c"], ["a", ""], ["x" * 65], ["é"], ["ok", "b\n"]])
def test_binary_ids_checked_in_one_pass_still_name_the_bad_one(ids):
    # the id block is checked by one regex over the joined ids (clients.protocol.batches._IDS_RE); a bad one
    # falls back to the per-id check, which names it
    raw = "\n".join(ids).encode()
    n = len(raw.split(b"\n"))
    payload = (b"LSP1" + struct.pack("<dIB", 1.0, n, 1) + struct.pack("<I", len(raw)) + raw
               + np.zeros((n, 5)).tobytes())
    with pytest.raises(P.ProtocolError) as e:
        P.BatchedPoses.decode(payload)
    assert e.value.reason == "bad_id" and "bad robot id" in str(e.value)
    good = tuple(f"r-{k}_{'z' * 60}" for k in range(3))
    back = P.BatchedPoses.decode(P.BatchedPoses(1.0, good, np.zeros((3, 5)), "batched").encode(binary=True))
    assert back.ids == good
