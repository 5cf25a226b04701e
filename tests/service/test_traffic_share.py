"""The group's traffic leader, its messages and its rebuild, without processes (service.traffic_share).

Two `NodeTraffic` instances stand for two workers; their messages go through the real encoder and decoder
(`encode`, `decode_leader`, `decode_turns`) by a fake share in place of Zenoh. The live loop across
processes is tests/integration/test_traffic_sharded.py.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from _waits import wait_for  # tests/_waits.py (tests/ on sys.path under pytest)

from clients import ownership
from clients.protocol import ProtocolError
from clients.protocol.keys import traffic_lead_key, traffic_turns_key
from planning.scenario import grid_from_rects
from service import traffic_share as share
from service.coordination import NodeTraffic, TrafficUpdate
from service.traffic_share import LeaderMsg, TurnsMsg, decode_leader, decode_turns, encode, leader, trim_route


def test_keys_and_the_leader_rule():
    assert traffic_lead_key("w1") == "lodestar/traffic/lead/w1"
    assert traffic_turns_key("w1", "east") == "lodestar/traffic/turns/east/w1"
    with pytest.raises(ProtocolError):
        traffic_lead_key("w/1")
    ws = ["w0", "w1", "w2"]
    assert leader(ws) == ownership.owner(share.LEADER_KEY, ws) == leader(reversed(ws))
    gone = leader(ws)
    assert leader([w for w in ws if w != gone]) != gone  # the leader's death moves the lead
    assert leader([]) is None


def test_trim_route_starts_where_the_robot_is():
    route = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    got = trim_route(route, (3.0, 0.2))
    assert np.allclose(got, [[3.0, 0.2], [3.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    got = trim_route(route, (4.1, 2.0))  # on the second leg: the first is behind it
    assert np.allclose(got, [[4.1, 2.0], [4.0, 2.0], [4.0, 4.0]])
    assert np.allclose(trim_route(route, (4.0, 4.0)), [[4.0, 4.0], [4.0, 4.0]])  # at the goal: two points


def test_messages_round_trip_and_damage_is_refused():
    rt = share.route_msg("r1", "m", 3, [[0.0, 0.0], [1.0, 2.0]], 0.5, 0.25, (0.1, 0.2), hold=True)
    msg = LeaderMsg("w1", "sync", routes=[rt], members=["w0", "w1"])
    assert decode_leader(encode(msg)) == msg
    turns = TurnsMsg("w0", [share.UpdateMsg("r1", "m", 3, [(0.0, 0.0), (1.0, 1.0)], True, [(0.0, 0.0, 0.5)],
                                            False)], {"r1": "r2"}, ["r1"])
    assert decode_turns(encode(turns)) == turns
    bad = [b"{", b'{"sender": "w/1", "kind": "goal"}', b'{"sender": "w1", "kind": "fly"}',
           encode(LeaderMsg("w1", "goal", routes=[share.route_msg("r1", "m", 1, [[0, 0]], 0.5, -1.0)])),
           encode(LeaderMsg("w1", "goal", routes=[rt.__class__("r1", "m", 1, [], 0.5, 0.25)])),
           b"x" * (share.MAX_TRAFFIC_BYTES + 1)]
    for payload in bad:
        with pytest.raises(ProtocolError):
            decode_leader(payload)


class _Wire:
    """Zenoh stand-in: messages encoded, decoded and delivered to the addressed NodeTraffic."""

    def __init__(self) -> None:
        self.nodes: dict[str, NodeTraffic] = {}
        self.sent: list[tuple[str, str]] = []

    def share(self, worker: str) -> _FakeShare:
        return _FakeShare(self, worker)


class _FakeShare:
    def __init__(self, wire: _Wire, worker: str) -> None:
        self.wire, self.worker, self.dropped = wire, worker, 0

    def to_leader(self, leader_id: str, msg: LeaderMsg) -> None:
        self.wire.sent.append(("lead", leader_id))
        self.wire.nodes[leader_id]._on_lead(decode_leader(encode(msg)))

    def to_worker(self, worker: str, msg: TurnsMsg) -> None:
        self.wire.sent.append(("turns", worker))
        self.wire.nodes[worker]._on_turns(decode_turns(encode(msg)))

    def close(self) -> None:
        pass


def _corridor():
    # 14 x 4 m, a corridor 0.9 m wide from x = 4 to 10 m (the Coordinator's own example)
    return grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])


def _wait(pred):
    return wait_for(pred, 10.0, 0.01)


def _group(wire: _Wire, workers: list[str]) -> dict[str, NodeTraffic]:
    out = {}
    for w in workers:
        nt = NodeTraffic()
        nt.worker = nt.leader = w
        nt._share = wire.share(w)
        wire.nodes[w] = nt
        out[w] = nt.start()
    return out


def _members(nts: dict[str, NodeTraffic], live: list[str]) -> None:
    """What `_poll` does on a membership change, for every live worker (robots: none with poses here)."""
    lead = leader(live)
    for w in live:
        nt = nts[w]
        nt.leader = lead
        nt._q.put(("members", frozenset(live), lead))
        routes = [msg for msg in nt._mine.values()]
        nt._to_leader(LeaderMsg(w, "sync", routes=routes, members=sorted(live)))


def _taken(nt: NodeTraffic, got: dict[str, TrafficUpdate]) -> None:
    for u in nt.take():
        got[u.robot] = u


def test_two_workers_share_one_corridor_and_a_new_leader_keeps_the_robot_inside():
    grid = _corridor()
    wire = _Wire()
    ws = ["wa", "wb"]
    nts = _group(wire, ws)
    try:
        lead = leader(ws)
        other = next(w for w in ws if w != lead)
        for nt in nts.values():
            nt._grids["m"] = grid  # every worker holds the map (the node would fetch it)
        _members(nts, ws)
        assert _wait(lambda: nts[lead]._collect_until is None and nts[lead].rebuilds == 1)
        # robot a (the leader's) goes east, robot b (the other worker's) goes west: head on
        kw = {"max_speed": 0.5, "radius": 0.25, "t": 0.0}
        nts[lead].submit_goal("m", grid, "a", 1, [[2.0, 2.0], [12.0, 2.0]], **kw)
        nts[other].submit_goal("m", grid, "b", 1, [[12.0, 2.0], [2.0, 2.0]], **kw)
        got: dict[str, dict[str, TrafficUpdate]] = {w: {} for w in ws}
        assert _wait(lambda: (_taken(nts[lead], got[lead]), _taken(nts[other], got[other])) and
                     "a" in got[lead] and "b" in got[other])
        a, b = got[lead]["a"], got[other]["b"]
        # the leader's own goal reached its queue first: a goes, b (the other worker's) holds for it
        assert not a.hold and b.hold, (a, b)
        assert ("lead", lead) in wire.sent and ("turns", other) in wire.sent
        assert _wait(lambda: (nts[other].take(), nts[other].waiting_for("b") == (True, "a"))[1])
        # a drives into the corridor (the leader hears where it is); then the leader dies with a inside
        inside = (7.0, 2.0)
        nts[lead]._q.put(("pos", time.monotonic(), {"a": inside}))
        assert _wait(lambda: nts[lead]._pos.get("a") == inside)
        nts[lead].close()
        survivor = nts[other]
        survivor.leader = other
        survivor._q.put(("members", frozenset([other]), other))
        # its sync: b as it was (holding), and a, just taken over, as a placeholder where it stands
        placeholder = share.route_msg("a", "m", -1, [inside, inside], 0.5, 0.25, inside)
        b_route = share.route_msg("b", "m", 1, survivor._mine["b"].route, 0.5, 0.25, (11.0, 2.6), hold=True)
        survivor._to_leader(LeaderMsg(other, "sync", routes=[b_route, placeholder], members=[other]))
        assert _wait(lambda: survivor.rebuilds >= 1 and survivor._collect_until is None)
        co = survivor._cos["m"]
        (passage,) = co.passages
        assert set(co.holders(passage)) == {"a"}  # the robot inside kept its turn through the failover
        assert co.waiting_for("b") == "a"
        got_b: dict[str, TrafficUpdate] = {}
        assert _wait(lambda: (_taken(survivor, got_b), "b" in got_b)[1])
        assert got_b["b"].hold and "a" not in got_b  # b told to hold again; a placeholder is told nothing
        # a's real route comes from its new owner (planned from inside): it keeps the passage, b still waits
        survivor.submit_goal("m", grid, "a", 1, [inside, [12.0, 2.0]], max_speed=0.5, radius=0.25, t=0.0)
        assert _wait(lambda: (_taken(survivor, got_b), "a" in got_b)[1])
        assert not got_b["a"].hold and set(co.holders(passage)) == {"a"} and co.waiting_for("b") == "a"
    finally:
        for nt in nts.values():
            nt.close()


def test_one_worker_sends_nothing():
    wire = _Wire()
    (nt,) = _group(wire, ["solo"]).values()
    try:
        grid = _corridor()
        nt.submit_goal("m", grid, "a", 1, [[2.0, 2.0], [12.0, 2.0]], max_speed=0.5, radius=0.25, t=0.0)
        got: dict[str, TrafficUpdate] = {}
        assert _wait(lambda: (_taken(nt, got), "a" in got)[1])
        assert not got["a"].hold and wire.sent == []
    finally:
        nt.close()
