"""Other workers' robots are seen where they are now, not where their owner last heard of them (issue 12).

Before `service.node_peers`, a worker used another worker's robot as its owner received its pose: in
``lodestar bench failover --routes cross --trace`` 0.10 s old, 0.10 m behind a 1 m/s robot (docs/sharding.md).
These tests run the owner's and the receiver's side through the real binary codec, one moving robot.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planning.control.latency import MAX_HORIZON_S
from service.node_peers import aged, others_rows, own_rows
from service.sharding import decode_peers, encode_peers

V = np.array([1.0, -0.5])  # the robot's velocity [m/s]


def _truth(t: float) -> np.ndarray:
    return np.array([2.0, 3.0]) + V * t


def test_a_peer_is_seen_where_it_is_at_the_receivers_tick() -> None:
    # the owner received the pose at t = 0 and publishes at the end of its tick, 0.03 s later
    robot = SimpleNamespace(pose=[*_truth(0.0), 0.0, *V], pose_rx=0.0, radius=0.25)
    ids, rows = own_rows({"r1": robot}, fresh_after=-0.5, now=0.03)
    msg = encode_peers(100.0, ids, rows)
    _, got_ids, got_rows = decode_peers(msg)
    # the message arrives at 0.031 (receiver's clock); the receiver ticks at 0.08
    got = others_rows({"w0": (got_ids, got_rows, 0.031)}, own=set(), now=0.08)
    assert got[0] == ["r1"]
    err = float(np.hypot(*(got[1][0, :2] - _truth(0.08 - 0.001))))  # the transport hop is not counted
    assert err < 1e-9
    np.testing.assert_allclose(got[1][0, 2:], [*V, 0.25])
    # without ``now``, as received: where the robot was when the message left (0.05 s x 1.12 m/s behind)
    raw = others_rows({"w0": (got_ids, got_rows, 0.031)}, own=set())
    assert float(np.hypot(*(raw[1][0, :2] - _truth(0.08)))) == pytest.approx(0.05 * np.hypot(*V), abs=1e-9)


def test_the_receivers_prediction_horizon_is_added() -> None:
    rows = np.array([[*_truth(0.0), *V, 0.2]])
    got = others_rows({"w0": (["r1"], rows, 1.0)}, own=set(), now=1.02, delay_s=0.04)
    np.testing.assert_allclose(got[1][0, :2], _truth(0.06))


def test_own_robots_and_stale_poses_are_left_out() -> None:
    fresh = SimpleNamespace(pose=[0.0, 0.0, 0.0, 0.0, 0.0], pose_rx=9.9, radius=0.2)
    stale = SimpleNamespace(pose=[1.0, 1.0, 0.0, 0.0, 0.0], pose_rx=9.0, radius=0.2)
    none = SimpleNamespace(pose=None, pose_rx=9.9, radius=0.2)
    ids, rows = own_rows({"a": fresh, "b": stale, "c": none}, fresh_after=9.5, now=10.0)
    assert ids == ["a"] and rows.shape == (1, 5)
    peers = {"w0": (["a", "x"], np.array([[0, 0, 0, 0, 0.2], [1, 1, 0, 0, 0.2]], float), 10.0)}
    got = others_rows(peers, own={"a"}, now=10.01)
    assert got[0] == ["x"] and got[1].shape == (1, 5)
    assert others_rows({}, own=set(), now=1.0)[1].shape == (0, 5)


def test_an_old_message_is_advanced_by_the_cap_only() -> None:
    rows = np.array([[0.0, 0.0, 1.0, 0.0, 0.2]])
    np.testing.assert_allclose(aged(rows, 5.0)[0, :2], [MAX_HORIZON_S, 0.0])
    np.testing.assert_allclose(aged(rows, -1.0)[0, :2], [0.0, 0.0])


def test_own_robots_waiting_for_a_plan_stay_obstacles() -> None:
    """A robot taken over (its plan pending) or failed is in no controller otherwise (issue 12)."""
    from service.node_peers import waiting_rows

    def robot(state: str, rx: float = 9.9, map_id: str = "m") -> SimpleNamespace:
        return SimpleNamespace(pose=[1.0, 2.0, 0.0, 0.5, 0.0], pose_rx=rx, radius=0.25, state=state,
                               map_id=map_id)

    robots = {"a": robot("planning"), "b": robot("navigating"), "c": robot("failed", map_id="n"),
              "d": robot("planning", rx=9.0)}
    got = waiting_rows(robots, 9.5, ("planning", "failed"), now=10.0)
    assert set(got) == {"m", "n"} and got["m"][0] == ["a"] and got["n"][0] == ["c"]
    np.testing.assert_allclose(got["m"][1], [[1.0, 2.0, 0.5, 0.0, 0.25]])
    pred = waiting_rows(robots, 9.5, ("planning",), now=10.0, horizon_s=0.04)
    np.testing.assert_allclose(pred["m"][1][0, :2], [1.0 + 0.5 * 0.14, 2.0])
