"""The tick's poses in (`service.node_ingest.IngestMixin._ingest_poses`): a pose decoded by the intake and the
bytes of a key whose id is cached are taken inline (no `_decoded` call per pose, docs/sharding.md scale4);
a payload refused is still counted and leaves the robot's pose as it was."""

from __future__ import annotations

from clients import protocol as wire


def test_known_keys_are_decoded_inline_and_a_refused_pose_is_counted_and_ignored():
    from bench.tick_cost import _node

    node, pos, ids = _node(4, 1, [])
    rid = ids[0]
    key = wire.pose_key(rid)
    assert key in node._key_ids  # the set-up ticks took its poses: its id is cached
    calls = []
    real = node._decoded
    node._decoded = lambda *a: calls.append(a) or real(*a)
    good = wire.Pose(5.0, 1.5, 2.5, 0.1, 0.2, 0.3).encode()
    by_intake = ((ids[1], (5.0, 9.0, 9.0, 0.0, 0.0, 0.0)), 7.5)  # (id, fields) as the intake leaves them
    node._ingest_poses({key: (good, 7.0), wire.pose_key(ids[1]): by_intake}, {})
    r, r1 = node._robots[rid], node._robots[ids[1]]
    assert r.pose == [1.5, 2.5, 0.1, 0.2, 0.3] and r.pose_t == 5.0 and r.pose_rx == 7.0
    assert r1.pose == [9.0, 9.0, 0.0, 0.0, 0.0] and r1.pose_rx == 7.5  # decoded by the intake
    assert calls == []
    before = dict(node.stats.dropped)
    node._ingest_poses({key: (b'{"t": 6.0, "x": "no"}', 8.0)}, {})
    assert r.pose == [1.5, 2.5, 0.1, 0.2, 0.3] and r.pose_rx == 7.0  # unchanged
    assert sum(node.stats.dropped.values()) == sum(before.values()) + 1 and len(calls) == 1
    node.close()
