"""One command's validity horizon in Python floats (`clients.command_filter.command_hold_one`), issue 12.

The fleet emulator of the scale bench (`bench.fleet_emulator`, through `bench.zenoh_loop.apply_reply`)
applies every per-robot command as it comes: 500 robots a process at 20 Hz. `command_hold` on one command's
scalars is a dozen 0-d numpy calls (~20 us a command, 0.4 CPU s/s a process with the rest of `apply_reply`:
the bench's own load, on the 2 cores the workers it measures need). `command_hold_one` is the same rule in
floats: its values must be `command_hold`'s bit for bit, NaN, infinities, signed zeros and ties included,
and `apply_reply` must fill each robot's ``[arrival, hold, decel]`` row with them without the numpy rule.
"""

from __future__ import annotations

import itertools
import math
import struct

import numpy as np
import pytest

import bench.zenoh_loop as loop
import clients.command_filter as cf
from clients import protocol as P  # noqa: N812
from clients.command_filter import STALE_DECEL, STALE_HOLD_S, command_hold, command_hold_one

INF, NAN = math.inf, math.nan


def _bits(x: float) -> bytes:
    return struct.pack("<d", float(x))  # NaN's payload and the sign of zero included


SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.26, 1e-300, -1e-300, 1e308, -1e308, INF, -INF, NAN]


@pytest.mark.parametrize("default_hold_s, decel", [(STALE_HOLD_S, STALE_DECEL), (0.0, 0.0), (-0.0, -0.0),
                                                    (0.3, 0.26), (0.15, NAN)])
def test_one_command_s_hold_is_the_vectorised_rule_s_bit_for_bit(default_hold_s, decel):
    rng = np.random.default_rng(12)
    stamps = [1.8e9 + 0.05 * k + rng.uniform(-0.01, 0.01) for k in range(3)]  # wall-clock stamps as sent
    cases = list(itertools.product([stamps[0], 10.1, 0.0, -0.0, INF, NAN], [stamps[1], 10.0, 0.0, NAN, INF],
                                   [0.125, 0.0, -0.0, 1e-3, INF, NAN], SPECIAL))
    cases += [tuple(rng.choice(SPECIAL + stamps, 4)) for _ in range(2000)]
    cases += [(float(r), float(p), float(h), float(b)) for r, p, h, b in
              rng.uniform(-5.0, 5.0, (2000, 4)) * [1.0, 1.0, 0.1, 1.0] + [1.8e9, 1.8e9, 0.1, 0.5]]
    cases += [(10.1, 10.0, 0.125, decel)]  # a brake equal to the robot's own deceleration
    for received, pose_t, hold_s, brake in cases:
        with np.errstate(over="ignore", invalid="ignore"):  # inf - inf, 1e308 + 1e308: numpy warns
            want = command_hold(received, pose_t, hold_s, brake, default_hold_s=default_hold_s, decel=decel)
        got = command_hold_one(received, pose_t, hold_s, brake, default_hold_s=default_hold_s, decel=decel)
        assert all(type(g) is float for g in got)
        assert [_bits(g) for g in got] == [_bits(w) for w in want], (received, pose_t, hold_s, brake)


def test_a_tie_with_the_robot_s_deceleration_keeps_numpy_s_operand():
    # np.maximum(-0.0, 0.0) is 0.0 and np.maximum(0.0, -0.0) is -0.0: on a tie it takes its second operand
    for brake, decel in [(-0.0, 0.0), (0.0, -0.0)]:
        _, want = command_hold(10.1, 10.0, 0.1, brake, decel=decel)
        _, got = command_hold_one(10.1, 10.0, 0.1, brake, decel=decel)
        assert _bits(got) == _bits(want) == _bits(decel)


def _commands(n: int) -> list[bytes]:
    rng = np.random.default_rng(3)
    t0 = 1.8e9
    out = []
    for k in range(n):
        horizon = {} if k % 5 == 0 else {"hold_s": float(rng.uniform(0.0, 0.3)),
                                         "brake": float(rng.choice([0.0, 0.26, 1.0, 2.5]))}
        out.append(P.Command(t0 + 0.05 * k, float(rng.normal(0, 0.3)), float(rng.normal(0, 0.3)), 0.0, 0.0,
                             k + 1, pose_t=t0 + 0.05 * k - float(rng.uniform(0.0, 0.05)), state="navigating",
                             worker="w0", **horizon).encode())
    return out


def test_the_emulator_applies_a_command_without_the_numpy_rule_and_to_the_same_bits(monkeypatch):
    payloads = _commands(40)
    m = len(payloads)
    # the rows the vectorised rule gives, as apply_reply filled them before (command_hold on each command)
    want = np.full((m, 3), np.nan)
    for j, b in enumerate(payloads):
        c = P.Command.decode(b)
        at = c.t + 0.004 * j
        if c.hold_s is not None and c.brake is not None and c.pose_t is not None:
            hold, decel = command_hold(at, c.pose_t, c.hold_s, c.brake)
        else:
            hold, decel = NAN, NAN
        want[j] = (at, hold, decel)

    def numpy_rule(*a, **kw):
        raise AssertionError("one command went through the vectorised command_hold")

    monkeypatch.setattr(cf, "command_hold", numpy_rule)
    monkeypatch.setattr(loop, "command_hold", numpy_rule, raising=False)
    vel, heard, horizon = np.zeros((m, 2)), np.zeros(m, bool), np.full((m, 3), np.nan)
    for j, b in enumerate(payloads):
        c = P.Command.decode(b)
        assert loop.apply_reply(b, j, {}, vel, heard, horizon, c.t + 0.004 * j) == c.t
        assert tuple(vel[j]) == (c.vx, c.vy)
    assert heard.all()
    assert horizon.tobytes() == want.tobytes()
    assert np.isnan(horizon[::5, 1:]).all() and np.isfinite(horizon[1::5]).all()  # rows without a horizon
