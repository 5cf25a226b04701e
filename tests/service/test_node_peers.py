"""Other workers' robots are seen where they are now, not where their owner last heard of them (issue 12).

Before `service.node_peers`, a worker used another worker's robot as its owner received its pose: in
``lodestar bench failover --routes cross --trace`` 0.10 s old, 0.10 m behind a 1 m/s robot (docs/sharding.md).
These tests run the owner's and the receiver's side through the real binary codec, one moving robot.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from _near_check import near_as_whole_search  # tests/service (on sys.path under pytest)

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


def _count_looks(monkeypatch) -> list:
    """Each call of the grid search by `NearPeers` (one per look at one worker's rows) appended to a list."""
    from service import node_peers

    calls: list = []
    real = node_peers.near_rows
    monkeypatch.setattr(node_peers, "near_rows", lambda *a: calls.append(1) or real(*a))
    return calls


def _scatter(rng: np.random.Generator, n_own: int, n_peer: int, size: float):
    """Own and other workers' robots uniform on a ``size`` m square, velocities up to 0.7 m/s a component:
    (own_xy, peer_xy, own_v, peer_v), in the order the draws were made before this helper."""
    own_xy = rng.uniform(0, size, (n_own, 2))
    peer_xy = rng.uniform(0, size, (n_peer, 2))
    return own_xy, peer_xy, rng.uniform(-0.7, 0.7, (n_own, 2)), rng.uniform(-0.7, 0.7, (n_peer, 2))


def test_near_peers_gives_what_the_whole_search_gives_tick_by_tick(monkeypatch) -> None:
    """`NearPeers` looks over all rows only at a new message (or every NEAR_HOLD_S); in between it ages and
    searches its candidates only. Robots moving at up to 1 m/s (turning, speeding up, crossing each other),
    messages every 0.1 s, ticks every 0.05 s: each tick's near peers (ids, order and rows) are exactly the
    whole search's."""
    from service.node_peers import NearPeers

    rng = np.random.default_rng(7)
    n_own, n_peer, vmax, reach = 60, 120, 1.0, 3.4
    own_xy, peer_xy, own_v, peer_v = _scatter(rng, n_own, n_peer, 40.0)
    near = NearPeers()
    calls = _count_looks(monkeypatch)
    peers: dict = {}
    seen = looks = 0
    for k in range(120):
        now = 100.0 + 0.05 * k
        turn = rng.uniform(-0.3, 0.3, (n_own, 2))  # velocity changes tick by tick, speeds capped at vmax
        own_v = np.clip(own_v + turn * 0.05, -vmax / np.sqrt(2), vmax / np.sqrt(2))
        peer_v = np.clip(peer_v + rng.uniform(-0.3, 0.3, (n_peer, 2)) * 0.05, -vmax / np.sqrt(2),
                         vmax / np.sqrt(2))
        own_xy = own_xy + own_v * 0.05
        peer_xy = peer_xy + peer_v * 0.05
        if k % 2 == 0:  # a message from each of two other workers every 0.1 s
            rows = np.column_stack([peer_xy, peer_v, np.full(n_peer, 0.2)])
            ids = [f"p{i}" for i in range(n_peer)]
            peers = {"w1": (ids[::2], rows[::2].copy(), now - 0.01), "w2": (ids[1::2], rows[1::2].copy(),
                                                                           now - 0.02)}
        poses = {f"o{i}": [*own_xy[i], 0.0, *own_v[i]] for i in range(n_own)}
        seen += near_as_whole_search(near, poses, poses, peers, now, 0.03, reach, vmax)
        looks = len(calls)
    assert seen > 100  # the robots did meet
    assert looks <= 2 * 61  # one look per message of each worker (and the first): not one per tick


def test_near_peers_looks_over_only_the_worker_whose_message_is_new(monkeypatch) -> None:
    """Two other workers publishing at ticks of either parity (as three workers do when they started at
    different ticks): each tick brings one new message, and only its rows are looked over (the old cache
    looked over every worker's rows at every new message: two looks a tick); the near peers are the whole
    search's at every tick."""
    from service.node_peers import NEAR_HOLD_S, NearPeers

    rng = np.random.default_rng(11)
    n_own, n_peer, vmax, reach = 50, 100, 1.0, 3.4
    own_xy, peer_xy, own_v, peer_v = _scatter(rng, n_own, n_peer, 30.0)
    ids = [f"p{i}" for i in range(n_peer)]
    near = NearPeers()
    calls = _count_looks(monkeypatch)
    peers: dict = {}
    seen = 0
    ticks = 80
    for k in range(ticks):
        now = 50.0 + 0.05 * k
        own_xy = own_xy + own_v * 0.05
        peer_xy = peer_xy + peer_v * 0.05
        rows = np.column_stack([peer_xy, peer_v, np.full(n_peer, 0.2)])
        w = "w1" if k % 2 == 0 else "w2"  # w1 at even ticks, w2 at odd ones, each every 0.1 s
        sl = slice(0, None, 2) if w == "w1" else slice(1, None, 2)
        peers = {**peers, w: (ids[sl], rows[sl].copy(), now - 0.005)}
        poses = {f"o{i}": [*own_xy[i], 0.0, *own_v[i]] for i in range(n_own)}
        seen += near_as_whole_search(near, poses, poses, peers, now, 0.0, reach, vmax)
    assert seen > 50
    assert NEAR_HOLD_S > 0.1  # a worker's look outlives the tick between its messages
    assert len(calls) <= ticks + 1  # one look a tick (the new message's worker), not two


def test_own_rows_are_each_robots_pose_radius_and_age_packed_as_row_by_row() -> None:
    """`own_rows` packs the fresh robots' poses in one call (lists, or a batch's array rows): the same
    doubles as row by row (the old loop), stale and pose-less robots left out (docs/sharding.md scale4)."""
    from planning.control.batch import rows_array

    rng = np.random.default_rng(4)
    batch = rng.normal(0, 3, (40, 5))
    robots = {}
    for k in range(120):
        pose = batch[k % 40] if k % 3 == 0 else rng.normal(0, 3, 5).tolist()
        if k % 17 == 0:
            pose = None
        robots[f"r{k}"] = SimpleNamespace(pose=pose, pose_rx=float(rng.uniform(0, 1)),
                                          radius=[0.2, 0.35, 1][k % 3])
    ids, rows = own_rows(robots, fresh_after=0.3, now=1.25)
    want = [(rid, r) for rid, r in robots.items() if r.pose is not None and r.pose_rx >= 0.3]
    ref = rows_array([(r.pose[0], r.pose[1], r.pose[3], r.pose[4], r.radius) for _, r in want], 5)
    ref = aged(ref, 1.25 - np.array([r.pose_rx for _, r in want]))
    assert ids == [rid for rid, _ in want] and 40 < len(ids) < 120
    assert rows.dtype == np.float64 and rows.tobytes() == ref.tobytes()
    none_ids, none_rows = own_rows(robots, fresh_after=5.0, now=1.25)
    assert none_ids == [] and none_rows.shape == (0, 5)
