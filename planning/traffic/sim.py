"""The simulator's side of fleet coordination: one `Coordinator` per simulated world.

`planning.simulate` calls `SimTraffic.new_goal` when it plans a robot and `SimTraffic.after_step` after
every controller step (simulated time); the node does the same in real time (`service.coordination`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from planning.traffic._kernels import PositionTable
from planning.traffic.coordinator import Coordinator, TrafficParams

__all__ = ["SimTraffic"]


class SimTraffic:
    """A world's coordinator plus the figures a run reports (thread CPU time per call, waits).

    Parameters
    ----------
    grid : OccupancyGrid
    radius : float
        The world's largest robot radius [m].
    ctrl_params : ControllerParams
        Its ``path_clearance`` is used for repair routes.
    params : TrafficParams, optional
    """

    def __init__(self, grid, radius: float, ctrl_params, params: TrafficParams | None = None) -> None:
        p = params or TrafficParams(path_clearance=ctrl_params.path_clearance)
        self.co = Coordinator(grid, radius, p)
        self.goal_ms: list[float] = []
        self.update_ms: list[float] = []
        self.waited: set[str] = set()

    def new_goal(self, robot: str, route: np.ndarray, t: float, max_speed: float) -> np.ndarray:
        """Register a robot's planned route; returns the path to give its controller."""
        c0 = time.thread_time()
        ch = self.co.set_goal(robot, route, t=t, max_speed=max_speed)
        self.goal_ms.append((time.thread_time() - c0) * 1e3)
        return ch.path

    def after_step(self, ctrl, world, t: float, pos: np.ndarray, out, codes: np.ndarray,
                   code_of: dict[str, int]) -> None:
        """Feed a controller step's outcome to the coordinator and apply its path changes.

        ``world`` has ``ids``, ``keys`` (controller ids) and ``sl`` (its rows of ``pos`` and ``codes``);
        robots the coordinator holds get the code of "waiting" once they ask for their turn (or reach
        the wait point), never "reached". The world's moving-obstacle ``tracks`` (those its robots'
        controllers were given this step) go to the coordinator with the positions, as in the node.
        """
        key_of = dict(zip(world.ids, world.keys, strict=True))
        id_of = dict(zip(world.keys, world.ids, strict=True))
        c0 = time.thread_time()
        for key in getattr(out, "replan", ()):
            rid = id_of.get(key)
            if rid is not None:
                ch = self.co.on_replan(rid, ctrl.path(key), t=t)
                if ch is not None:
                    ctrl.set_path(key, ch.path)
        rows = range(world.sl.start, world.sl.stop)
        positions = PositionTable(world.ids, pos[world.sl])   # a dict that also holds the array
        moved = set()
        for ch in self.co.update(t, positions, getattr(world, "tracks", None)):   # the controller's tracks
            ctrl.set_path(key_of[ch.robot], ch.path)
            moved.add(ch.robot)
        self.update_ms.append((time.thread_time() - c0) * 1e3)
        reached, waiting, navigating = code_of["reached"], code_of["waiting"], code_of["navigating"]
        for rid, q in zip(world.ids, rows, strict=True):
            if self.co.holding(rid) and (self.co.waiting(rid) or codes[q] == reached):
                codes[q] = waiting
                self.waited.add(rid)
            elif rid in moved and codes[q] == reached:
                # released at its wait point this update: the step said "reached" (the end of its hold
                # path), the new path is its route on (measured: narrow aisles 100, r037 released at
                # 111.5 s as the last other robot arrived, and the run ended with it 6.6 m from its goal)
                codes[q] = navigating

    def summary(self) -> dict[str, Any]:
        """``goal_ms`` and ``update_ms`` (arrays of thread CPU ms), ``waits`` (robots ever held),
        ``passages`` (how many the map has), ``asides`` (pockets the jam rule gave, `planning.traffic.jams`),
        ``released`` and ``in_vain`` (robots it sent back from a pocket once the jammed robot had gone by,
        and at ``hold_time`` with that robot still there), ``restarts`` (routes it re-planned for jammed
        robots nobody blocked), ``walker_held`` (jammed robots it left alone because a walker held them or
        their blocker up), ``refused`` (controller stuck re-plans refused as detours through other
        passages, `planning.traffic.repairs`) and goal reservation's figures (`GoalRule.summary`:
        ``goal_shared``, ``goal_holds``, ``goal_no_spot``, ``goal_waited_s``)."""
        jams = self.co.jams
        return {"goal_ms": np.asarray(self.goal_ms), "update_ms": np.asarray(self.update_ms),
                "waits": len(self.waited), "passages": len(self.co.passages),
                "asides": jams.asides if jams is not None else 0,
                **{k: getattr(jams, k) if jams is not None else 0 for k in ("released", "in_vain")},
                "restarts": jams.restarts if jams is not None else 0, "refused": self.co.refused,
                "walker_held": jams.walker_held if jams is not None else 0,
                **self.co.goals.summary()}
