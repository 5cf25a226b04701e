"""Sharded controller workers in this process: ownership by rendezvous hashing, handover within a tick.

Three `ControllerNode` workers join a router on a free loopback port as Zenoh clients (multicast off);
the test publishes the poses of 12 standing robots and records every command it hears (arrival time and
``Command.worker``). Every wait is bounded and event-driven (liveliness samples, commands heard).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh
from prometheus_client import CollectorRegistry, generate_latest

from clients import ownership
from clients import protocol as wire
from clients.zenoh_config import free_port, make_config
from service.node import ControllerNode, NodeOptions
from service.sharding import Shard, alive_key, parse_alive_key, watch_key

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import small_grid, wait_for  # noqa: E402

pytestmark = pytest.mark.timeout(120)

ROBOTS = [f"s{k:02d}" for k in range(12)]
STARTS = {rid: (0.5 + 0.75 * (k % 3), 0.5 + 1.0 * (k // 3)) for k, rid in enumerate(ROBOTS)}


def test_keys_keep_groups_apart_and_the_default_group_keeps_the_old_key():
    assert alive_key("w1") == "lodestar/alive/controller/w1" == wire.alive_controller_key("w1")
    assert alive_key("w1", "east") == "lodestar/alive/controller/east/w1"
    assert watch_key() == "lodestar/alive/controller/*"
    assert watch_key("east") == "lodestar/alive/controller/east/*"
    assert parse_alive_key("lodestar/alive/controller/east/w1") == ("east", "w1")
    assert parse_alive_key("lodestar/alive/controller/w1") == ("", "w1")
    assert parse_alive_key("lodestar/alive/robot/r1") is None


def test_shard_owns_its_rendezvous_share_and_only_that():
    a, b = Shard("wa"), Shard("wb")
    for s in (a, b):
        s.join("wa")
        s.join("wb")
    robots = [f"r{k}" for k in range(200)]
    mine_a = {r for r in robots if a.owns(r)}
    mine_b = {r for r in robots if b.owns(r)}
    assert mine_a.isdisjoint(mine_b) and mine_a | mine_b == set(robots)
    assert 60 < len(mine_a) < 140
    assert all(ownership.owner(r, ["wa", "wb"]) == "wa" for r in mine_a)
    b.leave("wa")  # wa vanished: wb owns everything, and a version bump tells the tick to re-deal
    assert all(b.owns(r) for r in robots)
    east = Shard("wa", "east")  # the group is in the weight: another group deals the same robots otherwise
    east.join("wb")
    assert {r for r in robots if east.owns(r)} != mine_a


def test_pose_subscriptions_switch_between_the_wildcard_and_one_per_robot():
    """`PoseSubscriptions` on a real session (local delivery): the wildcard hears every robot; shared, only
    the robots added; a quiet robot's ring waits for the tick's sweep; removed ones are undeclared."""
    from service.node_intake import PoseSubscriptions

    heard: list[str] = []
    with zenoh.open(make_config("peer", listen=[f"tcp/127.0.0.1:{free_port()}"])) as s:
        subs = PoseSubscriptions(64)
        subs.open(s, lambda sample: heard.append(str(sample.key_expr).rsplit("/", 1)[-1]))

        def put_and_drain(robots: list[str]) -> list[str]:
            """Put each robot's pose, then a marker on the wildcard-or-added key "m": once the marker is
            heard, every earlier pose that was routed here has been heard too (one session, in order)."""
            heard.clear()
            for rid in [*robots, "m"]:
                s.put(wire.pose_key(rid), wire.encode_pose(time.time(), 0.0, 0.0, 0.0, 0.0, 0.0))
            end = time.monotonic() + 5.0
            while "m" not in heard and time.monotonic() < end:
                subs.drain(time.monotonic() + 1.0, force=True)
                time.sleep(0.005)
            assert "m" in heard
            return sorted(set(heard) - {"m"})

        assert put_and_drain(["a", "b"]) == ["a", "b"] and len(subs) == 0  # alone: the wildcard
        subs.share(True, ["a", "m"])
        assert subs.shared and len(subs) == 2
        assert put_and_drain(["a", "b"]) == ["a"]  # b is another worker's: never received
        subs.add("b")
        subs.quiet("b", True)  # b's poses come batched: the intake thread's sweeps skip its ring
        heard.clear()
        s.put(wire.pose_key("b"), wire.encode_pose(time.time(), 0.0, 0.0, 0.0, 0.0, 0.0))
        subs.drain(time.monotonic() + 2.0)
        assert heard == []
        subs.drain(time.monotonic() + 3.0, force=True)  # the tick's sweep takes it
        assert heard == ["b"]
        subs.remove("a")
        subs.housekeep()
        assert len(subs) == 2 and put_and_drain(["a", "b"]) == ["b"]
        subs.share(False, ())  # alone again: the wildcard, per-robot subscribers retired
        subs.housekeep()
        assert not subs.shared and len(subs) == 0
        assert put_and_drain(["a", "b"]) == ["a", "b"]
        subs.close()


class _Fleet:
    """Standing robots: poses at 20 Hz, goals at start and again when the membership changes (as robots
    do: a worker that joins hears the goals of the robots it takes); every command heard is recorded."""

    def __init__(self, session: zenoh.Session) -> None:
        self.s = session
        self.heard: list[tuple[float, str, str | None]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(wire.CMD_SUB, self._on_cmd)
        self.pubs = {rid: session.declare_publisher(wire.pose_key(rid)) for rid in ROBOTS}
        self.stop = threading.Event()
        self.resend = threading.Event()
        self.rounds = 0  # pose rounds published (every robot's pose once)
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        at = time.monotonic()
        rid = str(sample.key_expr).rsplit("/", 1)[-1]
        c = wire.Command.decode(sample.payload.to_bytes())
        with self.lock:
            self.heard.append((at, rid, c.worker))

    def send_goals(self) -> None:
        for rid in ROBOTS:
            x, y = STARTS[rid]
            self.s.put(wire.goal_key(rid), wire.Goal(5.0, y, radius=0.15).encode(),
                       congestion_control=zenoh.CongestionControl.BLOCK)

    def _run(self) -> None:
        while not self.stop.wait(0.05):
            if self.resend.is_set():
                self.resend.clear()
                self.send_goals()
            t = time.time()
            for rid, pub in self.pubs.items():
                x, y = STARTS[rid]
                pub.put(wire.encode_pose(t, x, y, 0.0, 0.0, 0.0))
            self.rounds += 1

    def commands(self, since: float = -1.0) -> list[tuple[float, str, str | None]]:
        with self.lock:
            return [h for h in self.heard if h[0] >= since]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.sub.undeclare()


def _worker(ep: str, wid: str, group: str = "", config: Path | None = None) -> ControllerNode:
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[ep], zenoh_config=config, default_map="small",
                               rate_hz=20.0)
    registry = CollectorRegistry()
    node = ControllerNode(settings, None, options=NodeOptions(node_id=wid, workers_group=group),
                          grids={"small": small_grid()}, registry=registry)
    node.test_registry = registry  # read back below
    return node.start()


def test_workers_share_robots_and_hand_over_within_one_tick(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    live: set[str] = set()
    joined: dict[str, float] = {}

    def on_alive(sample: zenoh.Sample) -> None:
        got = parse_alive_key(str(sample.key_expr))
        if got is None or got[0]:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            live.add(got[1])
            joined[got[1]] = time.monotonic()
        else:
            live.discard(got[1])
        if fleet is not None:
            fleet.resend.set()

    nodes: list[ControllerNode] = []
    with zenoh.open(make_config("router", listen=[ep], extra={"transport/link/tx/lease": 1000})) as router:
        watch = router.liveliness().declare_subscriber(watch_key(), on_alive, history=True)
        fleet = None
        try:
            # another fleet's worker: its own group (membership, ownership) and its own Zenoh namespace (it
            # never hears this fleet's goals and poses), as docs/sharding.md deploys separate fleets
            east = tmp_path / "east.json5"
            east.write_text('{"namespace": "east"}')
            nodes += [_worker(ep, "wa"), _worker(ep, "wb"), _worker(ep, "we", group="east", config=east)]
            assert wait_for(lambda: {"wa", "wb"} <= live, 20), live
            # and each has heard the other (its own liveliness callback may come a little after ours)
            assert wait_for(lambda: all(n.health()["workers"] == ["wa", "wb"] for n in nodes[:2]), 20)
            fleet = _Fleet(router)
            fleet.thread.start()
            fleet.send_goals()
            owner2 = {rid: ownership.owner(rid, ["wa", "wb"]) for rid in ROBOTS}
            assert set(owner2.values()) == {"wa", "wb"}  # both have a share of these 12

            def commanded(since: float, owners: dict[str, str]) -> bool:
                got = {(rid, w) for _, rid, w in fleet.commands(since)}
                return all((rid, w) in got for rid, w in owners.items())

            t1 = time.monotonic()
            assert wait_for(lambda: commanded(t1, owner2), 20)
            # every command names its worker, and only the owner commands a robot
            assert {(rid, w) for _, rid, w in fleet.commands(t1)} == set(owner2.items())

            # a third worker joins: the robots it owns now move to it, the old owner stops within one tick
            nodes.append(_worker(ep, "wc"))
            assert wait_for(lambda: "wc" in live, 20)
            owner3 = {rid: ownership.owner(rid, ["wa", "wb", "wc"]) for rid in ROBOTS}
            moved = {rid for rid in ROBOTS if owner3[rid] == "wc"}
            assert moved and all(owner3[r] == owner2[r] for r in ROBOTS if r not in moved)
            t2 = joined["wc"]
            assert wait_for(lambda: commanded(t2, {r: "wc" for r in moved}), 20)
            time.sleep(0.3)  # a few more ticks of everybody
            for rid in moved:
                got = [(at, w) for at, r, w in fleet.commands(t2 - 0.2) if r == rid]
                first_new = min(at for at, w in got if w == "wc")
                late_old = [at for at, w in got if w == owner2[rid] and at > first_new]
                assert len(late_old) <= 1, (rid, late_old, first_new)  # within one tick of the new owner
            assert all(w != "we" for _, _, w in fleet.commands())  # the other fleet's worker: never
            assert nodes[2].health()["workers"] == ["we"] and nodes[2].robot_states() == {}

            # wc leaves (closed): its robots go back to their owners under {wa, wb} at once
            t3 = time.monotonic()
            nodes[-1].close()
            assert wait_for(lambda: "wc" not in live, 10)
            assert wait_for(lambda: commanded(time.monotonic() - 0.1, {r: owner2[r] for r in moved}), 10)
            gap = min(at for at, r, w in fleet.commands(t3) if r in moved and w == owner2[r]) - t3
            assert gap < 1.0, gap
            # handed to wc, then taken back from the shelf (the goals each worker keeps of the others' robots)
            assert sum(n.stats.handovers["lost"] for n in nodes[:2]) >= len(moved)
            assert sum(n.stats.handovers["gained"] for n in nodes[:2]) >= len(moved)
            assert nodes[0].health()["workers"] == ["wa", "wb"]
            text = generate_latest(nodes[0].test_registry).decode()
            assert "lodestar_controller_workers 2.0" in text and 'handovers_total{direction="gained"}' in text
        finally:
            if fleet is not None:
                fleet.close()
            for n in nodes:
                n.close()
            watch.undeclare()


def test_peers_message_round_trips_and_refuses_damage():
    import numpy as np

    from clients.protocol import ProtocolError
    from service.sharding import decode_peers, encode_peers

    rows = np.array([[1.0, 2.0, 0.5, 0.0, 0.2], [3.0, 4.0, 0.0, -0.5, 0.25]])
    t, ids, got = decode_peers(encode_peers(12.5, ["r1", "r2"], rows))
    assert (t, ids) == (12.5, ["r1", "r2"]) and np.array_equal(got, rows)
    assert decode_peers(encode_peers(1.0, [], np.zeros((0, 5))))[1] == []
    good = encode_peers(1.0, ["r1"], rows[:1])
    bad_radius = encode_peers(1.0, ["r1"], np.array([[1.0, 2.0, 0.0, 0.0, 0.0]]))
    for damaged in (good[:-1], b"XXXX" + good[4:], bad_radius, good.replace(b"r1", b"r/")):
        with pytest.raises(ProtocolError):
            decode_peers(damaged)


def test_each_worker_receives_only_its_own_robots_poses_and_the_last_one_hears_all(tmp_path):
    """Per-owner pose subscriptions (service.node_intake.PoseSubscriptions): with two workers each holds one
    subscriber per own robot and the poses of the other's robots never reach it (over a window, the two
    workers together receive at most one copy of each pose sent, where one wildcard each received two); when
    one worker leaves, the other goes back to the wildcard and serves every robot."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    nodes: list[ControllerNode] = []
    with zenoh.open(make_config("router", listen=[ep], extra={"transport/link/tx/lease": 1000})) as router:
        fleet = None
        try:
            nodes += [_worker(ep, "wa"), _worker(ep, "wb")]
            assert wait_for(lambda: all(n.health()["workers"] == ["wa", "wb"] for n in nodes), 20)
            fleet = _Fleet(router)
            fleet.thread.start()
            fleet.send_goals()
            owners = {rid: ownership.owner(rid, ["wa", "wb"]) for rid in ROBOTS}
            mine = {w: {r for r, o in owners.items() if o == w} for w in ("wa", "wb")}
            assert mine["wa"] and mine["wb"]

            def commanded(since: float, want: dict[str, str]) -> bool:
                got = {(rid, w) for _, rid, w in fleet.commands(since)}
                return all((rid, w) in got for rid, w in want.items())

            assert wait_for(lambda: commanded(time.monotonic() - 0.1, owners), 20)
            for n in nodes:
                h = n.health()
                assert h["pose_subscribers"] == len(mine[n.node_id]) == len(n.robot_states()), h
            r0, got0 = fleet.rounds, [n.stats.received["pose"] for n in nodes]
            assert wait_for(lambda: fleet.rounds >= r0 + 20, 10)
            r1, got1 = fleet.rounds, [n.stats.received["pose"] for n in nodes]
            received = sum(b - a for a, b in zip(got0, got1, strict=True))
            # one copy per pose sent (two rounds of slack for the reads' timing), not two
            assert 0 < received <= len(ROBOTS) * (r1 - r0 + 2), (received, r1 - r0)
            assert all(n.stats.dropped_total("pose") == 0 for n in nodes)

            # wb leaves: wa is alone, hears every robot through the wildcard again and commands them all
            nodes[1].close()
            t = time.monotonic()
            assert wait_for(lambda: commanded(t, dict.fromkeys(ROBOTS, "wa")), 10)
            assert wait_for(lambda: nodes[0].health()["pose_subscribers"] == 0, 5)  # retired, undeclared
            assert nodes[0].stats.handovers["gained"] >= len(mine["wb"])
        finally:
            if fleet is not None:
                fleet.close()
            for n in nodes:
                n.close()
