"""The tick's command bytes (`service.node_tick.command_payload`): exactly what `clients.protocol.
encode_command` gives, horizon and non-finite rules included (docs/sharding.md, "Where a worker's time
goes")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clients import protocol as wire
from clients.protocol.errors import ProtocolError
from planning.vocabulary import RobotState
from service.node_tick import command_payload

SPECIAL = [0.0, -0.0, 1e-300, -2.5e-7, 1e17, math.nan, math.inf, -math.inf, -0.3]


def _checked(t, c, seq, pose_t, state, worker):
    return wire.encode_command(t, c[0], c[1], c[2], c[3], seq, pose_t, state, worker, *c[4:6])


def test_command_bytes_equal_the_checked_encoder_on_random_and_special_values():
    rng = np.random.default_rng(3)
    states = [*RobotState, "navigating", None]
    seen_horizon = seen_dropped = 0
    for k in range(4000):
        c = rng.normal(0, 0.5, 6).tolist()
        if k % 3:  # special values in the horizon and pose_t, finite velocities
            c[4] = SPECIAL[rng.integers(len(SPECIAL))]
            c[5] = SPECIAL[rng.integers(len(SPECIAL))]
        if k % 4 == 0:
            c = c[:4]  # no horizon: a zero command or a plugin controller's
        pose_t = SPECIAL[rng.integers(len(SPECIAL))] if k % 5 == 0 else 1.7e9 + rng.uniform(0, 1e3)
        if k % 11 == 0:
            pose_t = None  # no pose answered
        t = 1.7e9 + rng.uniform(0, 1e3)
        st = states[k % len(states)]
        worker = None if k % 7 == 0 else f"w{k % 3}"
        got = command_payload(t, c, k, pose_t, st, worker)
        assert got == _checked(t, c, k, pose_t, st, worker)
        cmd = wire.Command.decode(got)
        seen_horizon += cmd.hold_s is not None
        seen_dropped += len(c) > 4 and cmd.hold_s is None
    assert seen_horizon > 500 and seen_dropped > 500  # both branches of the horizon rule ran


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_velocity_that_is_not_finite_raises_as_the_checked_encoder_does(bad):
    for i in range(4):
        c = [0.1, 0.2, 0.0, 0.0, 0.3, 1.0]
        c[i] = bad
        with pytest.raises(ProtocolError) as e:
            command_payload(1.7e9, c, 1, 1.7e9, RobotState.NAVIGATING, "w0")
        with pytest.raises(ProtocolError) as e2:
            _checked(1.7e9, c, 1, 1.7e9, RobotState.NAVIGATING, "w0")
        assert e.value.reason == e2.value.reason == "not_finite"


class _Pub:
    def __init__(self, log: list) -> None:
        self.log = log

    def put(self, payload: bytes, **kw) -> None:
        self.log.append(payload)


def test_the_ticks_commands_are_command_payloads_bytes_and_the_common_case_skips_it(monkeypatch):
    """`TickMixin._send_commands` encodes the common command (a horizon, a float pose_t, every number finite)
    inline: the bytes are `command_payload`'s for every command, special values included, and only the
    others call it (on the old code every command did)."""
    from types import SimpleNamespace

    import service.node_tick as nt

    rng = np.random.default_rng(5)
    log: list[bytes] = []
    robots, out, want = {}, {}, []
    t_wall = 1.7e9 + 0.05
    common = 0
    for k in range(3000):
        c = rng.normal(0, 0.5, 6).tolist()
        c[4], c[5] = abs(c[4]), abs(c[5])
        if k % 3 == 0:  # special values anywhere in the horizon or the velocities
            c[rng.integers(6) if k % 2 else 4 + rng.integers(2)] = SPECIAL[rng.integers(len(SPECIAL))]
        if k % 13 == 0:
            c = c[:4]
        pose_t = 1.7e9 + rng.uniform(0, 1.0)
        if k % 7 == 0:
            pose_t = [None, math.nan, np.float64(1.7e9), 12, math.inf][k % 5]
        st = [RobotState.NAVIGATING, "navigating", RobotState.WAITING, None][k % 4]
        rid = f"r{k:05d}"
        robots[rid] = SimpleNamespace(fleet=None, seq=k, pose_t=pose_t, publisher=_Pub(log), status_state=st,
                                      status_at=1e18)
        out[rid] = (c, st)
        try:
            want.append(command_payload(t_wall, c, k + 1, pose_t, st, "w1"))
        except ProtocolError:
            continue  # refused: nothing is put, as before
        common += (len(c) == 6 and type(pose_t) is float and math.isfinite(sum(c) + pose_t)
                   and c[4] >= 0.0 and c[5] >= 0.0)
    calls = []
    real = nt.command_payload

    def counted(*a):
        calls.append(a)
        return real(*a)

    monkeypatch.setattr(nt, "command_payload", counted)
    warned = []
    node = SimpleNamespace(_robots=robots, _fleets={}, options=SimpleNamespace(status_period_s=1.0),
                           node_id="w1", _warn=lambda *a: warned.append(a), _publish_status=lambda *a: None,
                           stats=SimpleNamespace(commands=0),
                           _metrics=SimpleNamespace(commands=SimpleNamespace(inc=lambda n: None)))
    nt.TickMixin._send_commands(node, out, t_wall, 10.0)
    assert log == want  # every payload, in order
    assert common > 1500 and len(calls) == len(out) - common  # the common case never calls command_payload
    assert len(warned) == len(out) - len(want) > 100  # a velocity not finite: refused and warned, as before
