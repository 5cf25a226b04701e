"""The scale bench's per-thread CPU sampler (`bench.scale.ThreadCpu`) and the samplers' own CPU kept out of a
worker's (docs/sharding.md, scale6): the samplers run inside each worker's process, four reads of every
thread's ``/proc`` entry a second, a cost per worker that a deployed worker does not have."""

from __future__ import annotations

import os
import sys
import threading
import time

import pytest

from bench.scale import ThreadCpu
from bench.zenoh_loop import SAMPLER_THREAD

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/self/task")


def _text_read() -> dict[int, float]:
    """Each thread's user + system ticks read as before scale6 (text mode), per thread id."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = int(f[11]) + int(f[12])
    return out


def test_thread_cpu_names_each_thread_and_reads_what_the_text_read_did():
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            sum(range(1000))

    busy = threading.Thread(target=spin, name="lodestar-node-tick", daemon=True)
    busy.start()
    sampler = ThreadCpu(every=0.05)
    try:
        time.sleep(0.4)
        before = _text_read()
        got = sampler.sample()
        after = _text_read()
    finally:
        stop.set()
        busy.join(2)
        sampler.stop()
    hz = os.sysconf("SC_CLK_TCK")
    assert got["lodestar-node-tick"] > 0  # the busy thread, by its name
    assert got[SAMPLER_THREAD] > 0  # the samplers' threads, by the name bench.scale takes out (its own
    # CPU from time.thread_time: a sample at ~30 threads costs ~0.3-0.5 ms, under one 10 ms clock tick)
    # the same clock ticks as the text read, between a read before and one after
    tick_id = busy.native_id
    assert before[tick_id] / hz <= got["lodestar-node-tick"] <= after[tick_id] / hz
