"""Per-owner batched poses (clients/owner_batches.py): each worker gets only its robots; a kill loses none.

The split itself is checked without a network (`OwnerSplit`: one owner per robot, the rule of
`clients.ownership`, the grace copy to the previous owner after a join, the shared key while no worker is
known). The live test runs a router and worker ``wa`` in this process and worker ``wb`` as a
``lodestar controller`` process (`bench.failover.Worker`), both Zenoh clients on a free loopback port with
multicast off and the 1 s lease; a batched `SimFleet` of 10 robots drives with batched commands back. A spy
records every batch on ``lodestar/poses/**``: while both workers live, the batches on each worker's key hold
exactly that worker's robots and nothing goes to the shared key; after ``wb`` is killed (SIGKILL) every
robot is commanded by ``wa``. Bound on the longest command gap of ``wb``'s robots across the kill: 0.5 s
(the issue's kill goal) plus the longest gap the same run measured before the kill (this machine's jitter).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from prometheus_client import CollectorRegistry

from bench.failover import Worker
from clients import ownership
from clients import protocol as wire
from clients.owner_batches import OwnerSplit
from clients.sim_robot import SimFleet, SimRobot
from clients.zenoh_config import free_port, make_config
from planning.maps import grid_to_json
from service.node import ControllerNode, NodeOptions

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import small_grid, wait_for  # noqa: E402

pytestmark = pytest.mark.timeout(120)

IDS = [f"q{k:02d}" for k in range(10)]


def test_split_gives_each_robot_to_its_owner_and_the_old_owner_a_grace_copy():
    ids = [f"r{k}" for k in range(300)]
    split = OwnerSplit("east", ids, grace_s=0.25)
    assert split.plan([], now=0.0) == [(wire.poses_key("east"), pytest.approx(np.arange(300)))]
    two = dict(split.plan(["wa", "wb"], now=1.0))
    assert set(two) == {wire.owner_poses_key("east", "wa"), wire.owner_poses_key("east", "wb")}
    owners = ownership.owners(ids, ["wa", "wb"])
    for w in ("wa", "wb"):
        assert [ids[i] for i in two[wire.owner_poses_key("east", w)]] == [r for r in ids if owners[r] == w]
    # wc joins: its robots go to it, and to their previous owner too for the grace period
    three = dict(split.plan(["wa", "wb", "wc"], now=2.0))
    owners3 = ownership.owners(ids, ["wa", "wb", "wc"])
    moved = {r for r in ids if owners3[r] == "wc"}
    assert 60 < len(moved) < 140 and all(owners[r] == owners3[r] for r in ids if r not in moved)
    for w in ("wa", "wb"):
        got = {ids[i] for i in three[wire.owner_poses_key("east", w)]}
        assert got == {r for r in ids if owners3[r] == w or (r in moved and owners[r] == w)}
    assert [ids[i] for i in three[wire.owner_poses_key("east", "wc")]] == [r for r in ids if r in moved]
    later = dict(split.plan(["wa", "wb", "wc"], now=2.3))  # grace over: exactly one owner per robot
    assert sorted(np.concatenate(list(later.values())).tolist()) == list(range(300))
    # wb dies: no grace copy to a dead worker, its robots to their new owners at once
    left = dict(split.plan(["wa", "wc"], now=3.0))
    assert wire.owner_poses_key("east", "wb") not in left
    assert sorted(np.concatenate(list(left.values())).tolist()) == list(range(300))
    assert split.changes == 4
    grouped = OwnerSplit("east", ids, group="g")
    assert {k for k, _ in grouped.plan(["wa"], now=0.0)} == {"lodestar/poses/east/g/wa"}


def test_batch_keys_name_the_fleet_and_refuse_bad_ones():
    assert wire.owner_poses_key("f1", "w1") == "lodestar/poses/f1/w1"
    assert wire.owner_poses_key("f1", "w1", "g") == "lodestar/poses/f1/g/w1"
    assert wire.owner_poses_sub("w1") == "lodestar/poses/*/w1"
    assert wire.owner_poses_sub("w1", "g") == "lodestar/poses/*/g/w1"
    for key in ("lodestar/poses/f1", "lodestar/poses/f1/w1", "lodestar/poses/f1/g/w1"):
        assert wire.fleet_from_poses_key(key) == "f1"
    for bad in ("lodestar/pose/f1", "lodestar/poses/f1/a/b/c", "lodestar/poses/f 1/w1", "lodestar/poses/f1/",
                "lodestar/poses/f1/w.1"):
        with pytest.raises(wire.ProtocolError):
            wire.fleet_from_poses_key(bad)


class _Recorder:
    """A stand-in session: records every put per key, and which publishers were undeclared."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []
        self.undeclared: list[str] = []

    def declare_publisher(self, key: str) -> SimpleNamespace:
        return SimpleNamespace(put=lambda payload: self.sent.append((key, payload)),
                               undeclare=lambda: self.undeclared.append(key))

    def declare_subscriber(self, key: str, callback, **_kw) -> SimpleNamespace:
        return SimpleNamespace(undeclare=lambda: None)

    def liveliness(self) -> _Recorder:
        return self


def test_a_sim_fleet_publishes_one_batch_per_owner_and_the_shared_one_without_workers():
    session = _Recorder()
    robots = [SimRobot(f"b{k}", float(k), 0.0) for k in range(40)]
    with SimFleet(session, robots, fleet="f1", batched_replies=True) as f:
        f.step(now=0.0, wall=7.0)  # no worker heard yet: the one shared batch
        assert [k for k, _ in session.sent] == [wire.poses_key("f1")]
        f.filter.worker_joined("wa")
        f.filter.worker_joined("wb")
        session.sent.clear()
        f.step(now=0.05, wall=7.05)
        got = {k: wire.BatchedPoses.decode(b) for k, b in session.sent}
        owners = ownership.owners(f.ids, ["wa", "wb"])
        assert {k: m.ids for k, m in got.items()} == {
            wire.owner_poses_key("f1", w): tuple(r for r in f.ids if owners[r] == w) for w in ("wa", "wb")}
        m = got[wire.owner_poses_key("f1", "wa")]
        assert m.reply == "batched" and m.t == 7.05
        np.testing.assert_array_equal(m.poses[:, 0], [float(r[1:]) for r in m.ids])  # each row its robot's
        f.filter.worker_left("wb")  # wb's publisher goes, wa gets every robot
        session.sent.clear()
        f.step(now=0.10, wall=7.10)
        assert [(k, wire.BatchedPoses.decode(b).ids) for k, b in session.sent] == \
            [(wire.owner_poses_key("f1", "wa"), f.ids)]
        assert wire.owner_poses_key("f1", "wb") in session.undeclared
    with SimFleet(session, robots, fleet="f2", per_owner_batches=False) as f:  # --shared-batch
        f.filter.worker_joined("wa")
        session.sent.clear()
        f.step(now=0.0, wall=8.0)
        assert [k for k, _ in session.sent] == [wire.poses_key("f2")]


class _Spy:
    """Every batch of poses heard on ``lodestar/poses/**``: (monotonic arrival, key, robot ids)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.heard: list[tuple[float, str, tuple[str, ...]]] = []
        self.sub = session.declare_subscriber(wire.POSES_ALL_SUB, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        b = wire.BatchedPoses.decode(sample.payload.to_bytes())
        with self.lock:
            self.heard.append((time.monotonic(), str(sample.key_expr), b.ids))

    def since(self, t: float) -> list[tuple[float, str, tuple[str, ...]]]:
        with self.lock:
            return [h for h in self.heard if h[0] >= t]


def _goals(session: zenoh.Session) -> None:
    for k, rid in enumerate(IDS):
        session.put(wire.goal_key(rid), wire.Goal(5.2, 0.4 + 0.3 * k, radius=0.1, max_speed=0.3).encode(),
                    congestion_control=zenoh.CongestionControl.BLOCK)


def test_each_worker_gets_only_its_share_and_a_killed_workers_robots_are_served_by_the_other(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    map_file = tmp_path / "small.json"
    map_file.write_text(json.dumps(grid_to_json(small_grid())))
    robots = [SimRobot(rid, 0.5, 0.4 + 0.3 * k, max_speed=0.3, radius=0.1) for k, rid in enumerate(IDS)]
    wa = wb = None
    stop = threading.Event()
    with zenoh.open(make_config("router", listen=[ep], extra={"transport/link/tx/lease": 1000})) as router:
        spy = _Spy(router)
        try:
            wb = Worker(ep, "wb", map_file, tmp_path / "data", rate=20.0)
            settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[ep], zenoh_config=None,
                                       default_map="small", rate_hz=20.0)
            wa = ControllerNode(settings, None, options=NodeOptions(node_id="wa"),
                                grids={"small": small_grid()}, registry=CollectorRegistry()).start()
            assert wb.wait_started(60), wb.text()
            assert wait_for(lambda: wa.health()["workers"] == ["wa", "wb"], 20), wa.health()
            fleet = SimFleet(router, robots, rate_hz=20.0, fleet="qf", batched_replies=True, record=False)
            with fleet:
                assert wait_for(lambda: fleet.filter.workers == {"wa", "wb"}, 10)
                th = threading.Thread(target=fleet.run, kwargs={"duration": 60.0, "stop": stop.is_set},
                                      daemon=True)
                th.start()
                for rid in IDS:
                    fleet.set_active(rid, True)
                _goals(router)
                owners = ownership.owners(IDS, ["wa", "wb"])
                mine_b = {r for r in IDS if owners[r] == "wb"}
                assert mine_b and len(mine_b) < len(IDS)
                assert wait_for(lambda: all(fleet.cmd_count[fleet.index[r]] > 0 for r in IDS), 30), \
                    (fleet.cmd_count, wb.text()[-2000:])
                t1 = time.monotonic()
                assert wait_for(lambda: time.monotonic() > t1 + 1.0, 2)  # a second of both serving
                # each worker's key carried exactly its robots; the shared key, nothing
                by_key: dict[str, set[tuple[str, ...]]] = {}
                for _, key, ids in spy.since(t1):
                    by_key.setdefault(key, set()).add(ids)
                keys = {wire.owner_poses_key("qf", "wa"), wire.owner_poses_key("qf", "wb")}
                assert set(by_key) == keys, by_key
                for w in ("wa", "wb"):
                    assert by_key[wire.owner_poses_key("qf", w)] == {tuple(r for r in IDS if owners[r] == w)}
                assert set(wa.robot_states()) == {r for r in IDS if owners[r] == "wa"}
                assert wa.stats.handovers["gained"] == 0
                commanded = {rid: fleet.filter.commanded_by(rid) for rid in IDS}
                assert commanded == {rid: [owners[rid]] for rid in IDS}, commanded
                jitter = max(fleet.current_gap(r, after_first=True) for r in IDS)

                # kill wb: its robots' poses go to wa, which takes them over from its shelf
                t_kill = time.monotonic()
                wb.signal(signal.SIGKILL)
                assert wait_for(lambda: fleet.filter.workers == {"wa"}, 5)
                assert wait_for(lambda: set(wa.robot_states()) == set(IDS), 5), wa.robot_states()
                counts = fleet.cmd_count.copy()
                assert wait_for(lambda: all(fleet.cmd_count[fleet.index[r]] > counts[fleet.index[r]] + 5
                                            for r in IDS), 5), fleet.cmd_count
                late = spy.since(time.monotonic())
                assert wait_for(lambda: len(spy.since(t_kill)) > len(late), 2)
                after = [ids for at, key, ids in spy.since(t_kill + 0.2)]
                assert after and all(ids == tuple(IDS) for ids in after), after[-3:]
                assert all(fleet.filter.commanded_by(r)[-1] == "wa" for r in IDS)
                gap = max(fleet.current_gap(r, after_first=True) for r in mine_b)
                assert gap <= 0.5 + jitter, (gap, jitter)
                stop.set()
                th.join(5)
        finally:
            stop.set()
            spy.sub.undeclare()
            if wa is not None:
                wa.close()
            if wb is not None:
                wb.stop()
    assert wb.proc.returncode == -signal.SIGKILL
