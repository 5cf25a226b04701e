"""After a resume, a woken worker withholds robots its interim owner still lists (node_tick._hold_handback).

The survivor of a hang gives a robot back only at its next tick after hearing the woken worker's token;
until its ``lodestar/peers`` message stops listing the robot the woken worker must not command it, or the
robot gets commands from two workers (issue 12: at most one tick).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from service.node_options import NodeStats
from service.node_tick import TickMixin


class _Shard:
    def __init__(self, others):
        self._others = frozenset(others)

    def others(self):
        return self._others


def _node(others, peers, since=10.0, until=11.5):
    return SimpleNamespace(_shard=_Shard(others), _peers=peers, _handback_since=since,
                           _handback_until=until, stats=NodeStats())


def _out(*ids):
    return {rid: ([0.1, 0.0, 0.1, 0.0], "navigating") for rid in ids}


def test_everything_waits_until_each_survivor_has_spoken_since_the_resume():
    node = _node({"w2"}, {"w2": (["r1"], np.zeros((1, 5)), 9.0)})   # w2's word predates the resume
    out = _out("r1", "r2")
    TickMixin._hold_handback(node, out, now=10.1)
    assert out == {} and node.stats.handback_held == 2 and node._handback_until == 11.5


def test_only_robots_a_survivor_still_lists_are_withheld_then_the_guard_ends():
    node = _node({"w2"}, {"w2": (["r1"], np.zeros((1, 5)), 10.05)})
    out = _out("r1", "r2")
    TickMixin._hold_handback(node, out, now=10.1)
    assert list(out) == ["r2"] and node._handback_until == 11.5
    node._peers["w2"] = ([], np.zeros((0, 5)), 10.15)                # w2 let go of r1
    out = _out("r1", "r2")
    TickMixin._hold_handback(node, out, now=10.2)
    assert list(out) == ["r1", "r2"] and node._handback_until == 0.0


def test_a_silent_survivor_is_waited_for_at_most_until_the_deadline():
    node = _node({"w2"}, {})
    out = _out("r1")
    TickMixin._hold_handback(node, out, now=11.6)
    assert list(out) == ["r1"] and node._handback_until == 0.0
