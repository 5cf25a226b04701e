"""Shared set-up of the admission and health tests: a node in this process on a free loopback port."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import zenoh
from _waits import wait_for  # noqa: F401  (tests/ is on sys.path under pytest; re-exported for the node tests)
from prometheus_client import CollectorRegistry

from clients.zenoh_config import free_port
from planning.grid import OccupancyGrid
from service.node import ControllerNode, NodeOptions

START, GOAL = (1.0, 1.0), (5.0, 1.0)


def small_grid() -> OccupancyGrid:
    """6 x 4 m at 0.25 m with a wall from the bottom up to y = 2.5 m at x = 3 m."""
    occ = np.zeros((16, 24), bool)
    occ[0:10, 12] = True
    return OccupancyGrid(occ, resolution=0.25)


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def start_node(ep: str, **options: Any) -> ControllerNode:
    """A started node (router on ``ep``) with the small map as ``small`` (default) and ``slow``."""
    settings = SimpleNamespace(zenoh_listen=[ep], zenoh_connect=[], zenoh_config=None, default_map="small",
                               rate_hz=options.get("rate_hz", 20.0))
    grid = small_grid()
    node = ControllerNode(settings, None, options=NodeOptions(**{"rate_hz": 20.0, **options}),
                          grids={"small": grid, "slow": grid}, registry=CollectorRegistry())
    return node.start()


def wait_for_controller(session: zenoh.Session, timeout_s: float = 60.0) -> None:
    """Block until a controller's liveliness token is visible (its start-up is not the test's business)."""
    from clients.protocol import ALIVE_CONTROLLER_SUB

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if list(session.liveliness().get(ALIVE_CONTROLLER_SUB, timeout=1.0)):
            return
        time.sleep(0.2)
    raise AssertionError("no controller came up")


def routed_publisher(session: zenoh.Session, key: str, timeout: float = 5.0) -> Any:
    """A publisher on ``key`` once the router has told this session that a subscriber matches it."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    if not wait_for(lambda: pub.matching_status.matching, timeout):
        pub.undeclare()
        raise AssertionError(f"no subscriber matches {key}")
    return pub
