"""Each worker's peers message carries, per other worker, the rows that may come within that worker's reach
(`service.node_peers.select_sections`, the ``LPR2`` trailer of `service.sharding.encode_peers`); the receiver's
controller takes those as its candidates without looking over every row (`section_rows`, `NearPeers`).

These run two workers' sides through the real codec, robots driving at up to 1 m/s and turning, some head
on from far apart: at every tick the near peers (ids, order, rows) are exactly the whole search's, most
ticks use the sender's pick, and the picks are a fraction of the rows.
"""

from __future__ import annotations

import numpy as np
import pytest

from clients.protocol import ProtocolError
from service.node_peers import SECTION_S, NearPeers, SentLog, others_rows, section_rows, select_sections
from service.node_tick import _near
from service.sharding import PeersSections, decode_peers, decode_peers_full, encode_peers

ROWS = np.array([[1.0, 2.0, 0.0, 0.0, 0.3], [3.0, 4.0, 0.1, 0.0, 0.3], [5.0, 6.0, 0.0, 0.0, 0.2]])


def test_sections_round_trip_and_lpr1_still_decodes() -> None:
    extra = PeersSections(3.4, 0.5, {"w1": (9.25, np.array([0, 2])), "w2": (1.0, np.zeros(0, np.int64))})
    t, ids, rows, got = decode_peers_full(encode_peers(1.5, ["a", "b", "c"], ROWS, extra))
    assert (t, ids) == (1.5, ["a", "b", "c"])
    np.testing.assert_array_equal(rows, ROWS)
    assert (got.reach, got.vmax) == (3.4, 0.5)
    assert got.sections["w1"][0] == 9.25 and got.sections["w1"][1].tolist() == [0, 2]
    assert got.sections["w2"][1].tolist() == []
    assert decode_peers(encode_peers(1.5, ["a", "b", "c"], ROWS, extra))[1] == ["a", "b", "c"]
    assert decode_peers_full(encode_peers(1.5, ["a", "b", "c"], ROWS))[3] is None  # LPR1


@pytest.mark.parametrize("idx", [[0, 3], [2, 1], [1, 1]])
def test_a_section_out_of_range_or_not_increasing_is_refused(idx: list[int]) -> None:
    msg = encode_peers(1.5, ["a", "b", "c"], ROWS, PeersSections(3.4, 0.5, {"w1": (1.0, np.array(idx))}))
    with pytest.raises(ProtocolError):
        decode_peers_full(msg)
    with pytest.raises(ProtocolError):
        decode_peers_full(msg[:-1])
    with pytest.raises(ProtocolError):
        decode_peers_full(msg + b"\0")


def test_a_pick_holds_only_for_the_robots_and_the_time_it_was_made_for() -> None:
    sent = SentLog()
    sent.add(7.0, ["a", "b"], now=100.0)
    section = (7.0, np.array([1]))
    poses = {"a": [0.0, 0.0], "b": [1.0, 0.0]}
    assert section_rows(section, sent, poses, 100.2, 0.05).tolist() == [1]
    assert section_rows(section, sent, poses, 100.0 + SECTION_S, 0.01) is None  # too old for its margin
    assert section_rows(section, sent, {**poses, "c": [2.0, 0.0]}, 100.1, 0.0) is None  # c was not in it
    assert section_rows((8.0, np.array([1])), sent, poses, 100.1, 0.0) is None  # a message not (or no more) kept
    assert section_rows(None, sent, poses, 100.1, 0.0) is None


def _drive(rng: np.random.Generator, xy: np.ndarray, v: np.ndarray, vmax: float, dt: float):
    v = v + rng.uniform(-0.4, 0.4, v.shape) * dt  # turning, speeding up and down
    speed = np.hypot(v[:, 0], v[:, 1])[:, None]
    v = np.where(speed > vmax, v * vmax / np.maximum(speed, 1e-9), v)
    return xy + v * dt, v


def test_the_senders_picks_give_the_whole_search_at_every_tick() -> None:
    """Worker A (60 robots) and worker B (120), 100 m x 100 m, each publishing every 0.1 s at ticks of either
    parity with its pick for the other (against the other's last message), each message used from the tick
    after it arrived. Two robots of B start 14 m from two of A, head on at 1 m/s each: they are in no pick
    at first, enter reach after ~5 s, and are among A's near peers from the first tick they are within
    reach (the equality with the whole search at every tick)."""
    rng = np.random.default_rng(5)
    dt, vmax, reach, delay = 0.05, 1.0, 3.4, 0.03
    a_xy, b_xy = rng.uniform(0, 100, (60, 2)), rng.uniform(0, 100, (120, 2))
    a_v, b_v = rng.uniform(-0.7, 0.7, (60, 2)), rng.uniform(-0.7, 0.7, (120, 2))
    a_xy[:2], b_xy[:2] = [[10.0, 115.0], [10.0, 120.0]], [[24.0, 115.0], [24.0, 120.0]]  # north of the scatter
    a_v[:2], b_v[:2] = [0.98, 0.0], [-0.98, 0.0]
    a_ids, b_ids = [f"a{i}" for i in range(60)], [f"b{i}" for i in range(120)]
    sent_a = SentLog()
    msg_a = msg_b = None  # each side's last message as the other decoded it: (t, ids, rows, extra, arrival)
    near = NearPeers()
    used = seen = picked = rows_sent = 0
    first_seen: dict[str, int] = {}
    b0_picked: list[bool] = []
    for k in range(160):
        now = 10.0 + dt * k
        head_on = a_v[:2].copy(), b_v[:2].copy()
        a_xy, a_v = _drive(rng, a_xy, a_v, vmax, dt)
        b_xy, b_v = _drive(rng, b_xy, b_v, vmax, dt)
        a_v[:2], b_v[:2] = head_on  # the head-on robots keep their course
        if msg_b is not None:  # A's tick: B's last message; A's candidates are B's pick when it holds
            _, ids, rows, extra, rx = msg_b
            peers = {"B": (ids, rows, rx)}
            poses = {a_ids[i]: [*a_xy[i], 0.0, *a_v[i]] for i in range(60)}
            pick = section_rows(extra.sections.get("A"), sent_a, poses, now, delay)
            used += pick is not None
            got = _near(poses, *near.rows("m", peers, {}, now, delay, poses, reach, vmax, False, None,
                                          {"B": pick} if pick is not None else None), reach)
            want = _near(poses, *others_rows(peers, {}, now, delay), reach)
            assert got[0] == want[0]
            np.testing.assert_array_equal(got[1], want[1])
            seen += len(want[0])
            for rid in want[0]:
                first_seen.setdefault(rid, k)
        if k % 2 == 0:  # A publishes (its pick for B against B's last message)
            rows = np.column_stack([a_xy, a_v, np.full(60, 0.25)])
            basis = {"B": (msg_b[0], msg_b[2][:, :2], reach, vmax)} if msg_b else {}
            sent_a.add(now, a_ids, now)
            msg_a = (*decode_peers_full(encode_peers(now, a_ids, rows,
                                                     PeersSections(reach, vmax, select_sections(rows, basis)))),
                     now + 0.001)
        else:  # B publishes (its pick for A against A's last message)
            rows = np.column_stack([b_xy, b_v, np.full(120, 0.25)])
            basis = {"A": (msg_a[0], msg_a[2][:, :2], reach, vmax)} if msg_a else {}
            msg_b = (*decode_peers_full(encode_peers(now, b_ids, rows,
                                                     PeersSections(reach, vmax, select_sections(rows, basis)))),
                     now + 0.001)
            if "A" in msg_b[3].sections:
                sel = msg_b[3].sections["A"][1]
                picked += len(sel)
                rows_sent += len(b_ids)
                b0_picked.append(0 in sel.tolist())
    assert used >= 150  # the picks held at almost every tick
    assert seen > 50  # the robots did meet
    assert rows_sent and picked < 0.5 * rows_sent  # the picks are a fraction of B's rows
    assert not b0_picked[0] and b0_picked[-1]  # b0 was in no pick while far, in A's once near
    assert 90 <= first_seen["b0"] <= 120  # and near from when 14 m - 2 x 0.98 m/s x t fell below reach
