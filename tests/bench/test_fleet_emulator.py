"""The multi-process fleet emulator (`bench.fleet_emulator`): its split rule, its merge, and a real run.

The real run: a router on a free loopback port, one controller worker and 2 spawned emulator processes of 20
robots each on one key per robot (`bench.scale.run_scale`); every robot must be commanded and answered. No
timing is asserted.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench import fleet_emulator as fe
from bench.scale import run_scale


def test_shard_is_a_stable_partition():
    parts = [fe.shard(10, k, 3) for k in range(3)]
    assert [p.tolist() for p in parts] == [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]]
    assert sorted(np.concatenate(parts).tolist()) == list(range(10))
    # a robot's process depends only on its index and K, not on the fleet size
    assert fe.shard(13, 1, 3).tolist()[:3] == parts[1].tolist()
    with pytest.raises(ValueError, match="not one of 0..2"):
        fe.shard(10, 3, 3)


def test_auto_processes():
    assert fe.auto_processes(5000, 20.0, "batched-bin") == 1
    assert fe.auto_processes(100, 20.0, "per-robot", cpus=2) == 1
    assert fe.auto_processes(5000, 20.0, "per-robot", cpus=2) == 2
    assert fe.auto_processes(5000, 20.0, "per-robot", cpus=64) == 4
    assert fe.auto_processes(1000, 20.0, "per-robot", cpus=64) == 1


def _part(lat, sent, got, expected, cpu_rate, robots):
    return {"sent": sent, "answered": len(lat), "lat": lat, "robots": robots, "served": robots, "got": got,
            "expected": expected, "cpu": [(0.0, 0.0), (10.0, 10.0 * cpu_rate)], "rounds": 40,
            "late": [0.001], "pub_s": [0.002]}


def test_merge_pools_samples_and_sums_cpu():
    slow = [0.1] * 10 + [0.5]          # one process's p99 is high ...
    fast = [0.01] * 989                # ... the other's many samples are low
    m = fe.merge([_part(slow, 12, 11, 12, 0.5, 3), _part(fast, 1000, 989, 990, 0.25, 4)], (2.0, 4.0), 20.0)
    assert m["sent"] == 1012 and m["answered"] == 1000
    assert len(m["lat"]) == 1000
    # the percentile of the union, not the mean of the processes' percentiles
    assert np.percentile(m["lat"], 99) == pytest.approx(0.1)
    assert np.mean([np.percentile(slow, 99), np.percentile(fast, 99)]) > 0.2
    assert m["delivered"] == pytest.approx(1000 / 1002)
    assert m["cpu_per_s"] == pytest.approx(0.75)
    assert [p["robots"] for p in m["per_process"]] == [3, 4]
    assert m["per_process"][0]["published"] == pytest.approx(1.0)
    # CPU per message: 0.5 s/s over the 2 s window for 12 poses sent and 11 commands received
    assert m["per_process"][0]["us_per_msg"] == pytest.approx(1e6 * 1.0 / 23, abs=0.01)
    assert (m["per_process"][1]["poses"], m["per_process"][1]["cmds"]) == (1000, 989)


@pytest.mark.timeout(150)
def test_two_processes_every_robot_answered():
    row = run_scale(40, 1, "per-robot", warmup=0.3, duration=0.8, emulators=2)
    assert "error" not in row, row
    assert row["emulators"] == 2
    per = row["emulator_processes"]
    assert [p["robots"] for p in per] == [20, 20]
    assert row["served"] == 1.0, row              # every robot of both processes was commanded
    assert row["answered"] > 0.5 and row["delivered"] > 0.9, row
    assert all(p["published"] > 0 and p["cpu_per_s"] > 0 for p in per), per
    assert row["fleet_cpu_per_s"] == pytest.approx(sum(p["cpu_per_s"] for p in per), abs=0.01)
    assert row["lat_p99_ms"] is not None and row["lat_p99_ms"] > 0


def test_a_latency_is_split_at_the_answering_ticks_start():
    """`bench.zenoh_loop.answer_stats`: each answered pose's latency = (command t - pose t) + (arrival -
    command t), the tick's scheduled start being the command's ``t``; a pose that missed a tick waits the
    extra period before it, not after."""
    from bench.zenoh_loop import answer_stats
    from clients import protocol as wire

    raw = [(10.020, 0, wire.encode_command(10.010, 0.1, 0.0, 0.1, 0.0, 1, 10.0025)),   # lead 7.5 ms
           (10.068, 1, wire.encode_command(10.060, 0.1, 0.0, 0.1, 0.0, 1, 10.005))]   # missed one tick
    got = answer_stats(raw, [np.array([10.0025, 10.005])], 2, {"a": 0, "b": 1}, None)
    assert got["answered"] == 2
    np.testing.assert_allclose(got["lat_to_tick"], [0.0075, 0.055], atol=1e-9)
    np.testing.assert_allclose(got["lat_from_tick"], [0.010, 0.008], atol=1e-9)
    np.testing.assert_allclose(np.add(got["lat_to_tick"], got["lat_from_tick"]), got["lat"], atol=1e-12)
