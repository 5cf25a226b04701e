"""The tick loop's wait for its next tick: a plain ``time.sleep`` (about half the thread CPU of
``threading.Event.wait``, which makes and takes a lock at each call: a cost every worker pays at every tick,
docs/sharding.md scale6), in steps short enough that a stop is still seen within one."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
from prometheus_client import CollectorRegistry

from planning.grid import OccupancyGrid
from service.node import ControllerNode, NodeOptions
from service.node_tick import TICK_SLEEP_STEP_S


class _CountingEvent(threading.Event):
    """A stop event that counts the waits made on it."""

    def __init__(self) -> None:
        super().__init__()
        self.waits = 0

    def wait(self, timeout: float | None = None) -> bool:
        self.waits += 1
        return super().wait(timeout)


def test_the_tick_loop_sleeps_without_the_stop_events_wait_and_still_stops_at_once():
    grid = OccupancyGrid(np.zeros((10, 10), bool), resolution=1.0)
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[], zenoh_config=None, default_map="m")
    node = ControllerNode(settings, None, options=NodeOptions(rate_hz=20.0, node_id="w0", coordination=False),
                          grids={"m": grid}, registry=CollectorRegistry())
    ticks: list[float] = []
    node._tick = lambda now, dt, t_wall: ticks.append(now)  # the loop alone: its schedule and its sleeps
    node._stop = stop = _CountingEvent()
    loop = threading.Thread(target=node._tick_loop, daemon=True)
    loop.start()
    try:
        time.sleep(0.5)
        assert len(ticks) >= 5  # ticking at 20 Hz
        assert stop.waits == 0  # slept with time.sleep, not Event.wait
        assert np.all(np.diff(ticks) > 0.03)  # one tick a period, no burst
    finally:
        t0 = time.monotonic()
        stop.set()
        loop.join(2.0)
    assert not loop.is_alive() and time.monotonic() - t0 < TICK_SLEEP_STEP_S + 0.1  # stopped within a step
    node.close()
