"""A controller node driven in process for the sub-tick tests: no Zenoh session, its own ``_tick`` called
by the test, every robot planned and served, the command publishers caught."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from prometheus_client import CollectorRegistry

from clients import protocol as wire
from planning.grid import OccupancyGrid
from service.node import ControllerNode, NodeOptions
from service.node_state import run_plan_job

PERIOD = 0.05


class CaughtPublisher:
    """Stands for a robot's command publisher: decodes every put into ``log`` as (robot, Command)."""

    def __init__(self, log: list, rid: str) -> None:
        self.log, self.rid = log, rid

    def put(self, payload: bytes, **kw) -> None:
        self.log.append((self.rid, wire.Command.decode(payload)))


def in_process_node(k: int, starts: dict[str, tuple[float, float]], goals: dict[str, tuple[float, float]],
                    **goal_fields) -> tuple[ControllerNode, list]:
    """A node (not started) at K = ``k`` sub-ticks on a 20 m x 20 m open map, coordination off, serving
    ``starts`` (robot -> x, y [m]) with ``goals`` (robot -> x, y [m]; ``goal_fields``: the goals' other
    `wire.Goal` fields), a pose and a tick a period before 0 s, every plan done; returns it and the log of
    its caught commands."""
    grid = OccupancyGrid(np.zeros((40, 40), bool), resolution=0.5)
    settings = SimpleNamespace(zenoh_listen=[], zenoh_connect=[], zenoh_config=None, default_map="m")
    node = ControllerNode(settings, None, options=NodeOptions(rate_hz=1 / PERIOD, node_id="w0", subticks=k,
                                                              coordination=False),
                          grids={"m": grid}, registry=CollectorRegistry())
    node._resolve_default_map()
    node._drain_start = node._drain_lo = -PERIOD  # the intake's pass times, set at start() otherwise
    node._ingest_goals([(wire.goal_key(r), (wire.Goal(gx, gy, goal_id="g", **goal_fields).encode(), -PERIOD))
                        for r, (gx, gy) in goals.items()], -PERIOD)
    for r, (x, y) in starts.items():  # a period before the test's poses
        node._inbox["pose"][wire.pose_key(r)] = (wire.Pose(-PERIOD, x, y, 0.0, 0.0, 0.0).encode(), -PERIOD)
    node._tick(-PERIOD, PERIOD, -PERIOD)
    while len(node._plans_out):
        node._plans_done.put(run_plan_job(node._plans_out.get(timeout=0.0)))
    log: list = []
    for r in node._robots.values():
        r.publisher = CaughtPublisher(log, r.id)
    return node, log
