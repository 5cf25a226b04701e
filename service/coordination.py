"""The controller node's side of fleet traffic coordination: `planning.traffic.Coordinator` on a thread.

The tick thread never waits for it. It hands the worker events through a queue and, each tick, takes the
answers that are ready:

- `NodeTraffic.submit_goal` when a robot's global plan is done (the robot stays in ``planning``, zero
  command, until the coordinator's answer arrives: a few milliseconds, the next tick or the one after);
- `NodeTraffic.submit_positions` after each controller step with the map's robot positions and the paths
  the controller replanned (the worker keeps only the latest positions per map);
- `NodeTraffic.submit_remove` when the node forgets a robot.

`NodeTraffic.take` returns the controller paths to apply (`TrafficUpdate`, with the timed plan for
``lodestar/plan/{robot}``); `NodeTraffic.waiting_for` reads the latest snapshot of who waits for whom
(state ``waiting``). One `Coordinator` per map, for the largest robot radius seen on it when it was made.
A failure inside the coordinator is logged and counted, and the robot gets its plan uncoordinated: nothing
hangs on it.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.traffic import Coordinator, TrafficParams

__all__ = ["NodeTraffic", "TrafficUpdate", "apply_traffic", "submit_positions", "traffic_state"]

log = logging.getLogger("lodestar.traffic")

#: Positions go to the coordinator at most this often per map [s] (10 Hz: robots move 5 cm at 0.5 m/s).
POSITION_PERIOD_S = 0.1


@dataclass(frozen=True)
class TrafficUpdate:
    """A controller path for ``robot`` on ``map_id`` (K, 2) [m]; ``generation`` is the node's goal
    generation it answers (older ones are ignored); ``plan`` the timed plan (P, 3) as (x, y, t)."""

    robot: str
    map_id: str
    generation: int
    path: np.ndarray
    hold: bool
    plan: np.ndarray
    new_goal: bool


class NodeTraffic:
    """Coordinators of every map, run on one daemon worker thread (see the module docstring).

    Parameters
    ----------
    path_clearance : float
        The controller's ``path_clearance`` [m] (repair routes are planned with it).
    enabled : bool
        Off: `submit_goal` answers at once with the plan unchanged, nothing else runs.
    """

    def __init__(self, *, path_clearance: float = 0.1, enabled: bool = True) -> None:
        self.enabled = bool(enabled)
        self.params = TrafficParams(path_clearance=path_clearance)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._out: collections.deque[TrafficUpdate] = collections.deque()
        self._cos: dict[str, Coordinator] = {}
        self._where: dict[str, tuple[str, int]] = {}   # robot -> (map id, generation)
        self._waiting: dict[str, str | None] = {}      # snapshot: robots waiting -> the robot they wait for
        self._holding: frozenset[str] = frozenset()
        self._maps: frozenset[str] = frozenset()       # maps with a coordinator (positions go only there)
        self._thread: threading.Thread | None = None
        #: thread CPU time [ms] of each new goal's coordination (the worker's share), most recent last
        self.goal_ms: collections.deque[float] = collections.deque(maxlen=100_000)
        self.errors = 0
        #: map id -> when the tick thread last sent its positions (monotonic s; tick thread only)
        self.sent_at: dict[str, float] = {}

    # ------------------------------------------------------------------ lifetime (any thread)
    def start(self) -> NodeTraffic:
        if self.enabled and self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="lodestar-traffic", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 2.0) -> None:
        t = self._thread
        if t is not None:
            self._q.put(None)
            t.join(timeout)
            self._thread = None

    # ------------------------------------------------------------------ the tick thread's calls
    def submit_goal(self, map_id: str, grid: Any, robot: str, generation: int, waypoints, *, max_speed: float,
                    radius: float, t: float) -> None:
        """A robot's new global plan (K, 2) [m] on ``map_id``; its controller path comes from `take`."""
        wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        if not self.enabled:
            self._out.append(TrafficUpdate(robot, map_id, generation, wp, False, np.zeros((0, 3)), True))
            return
        self._q.put(("goal", map_id, grid, robot, generation, wp, float(max_speed), float(radius), float(t)))

    def submit_positions(self, map_id: str, t: float, positions: dict[str, Any],
                         replanned: dict[str, np.ndarray] | None = None) -> None:
        """Robot positions (id -> [x, y, ...] [m]) on ``map_id`` at time ``t`` [s], and the controller's
        replanned paths (id -> (K, 2) [m])."""
        if self.enabled and map_id in self._maps:
            xy = {k: (float(v[0]), float(v[1])) for k, v in positions.items()}
            self._q.put(("pos", map_id, float(t), xy, dict(replanned or {})))

    def submit_remove(self, robot: str) -> None:
        if self.enabled:
            self._q.put(("remove", robot))

    def take(self) -> list[TrafficUpdate]:
        """The controller paths ready since the last call, oldest first."""
        out = []
        while self._out:
            out.append(self._out.popleft())
        return out

    def waiting_for(self, robot: str) -> tuple[bool, str | None]:
        """(waits for its turn, the robot it waits for) from the worker's latest snapshot."""
        w = self._waiting
        return (robot in w, w.get(robot))

    def holding(self, robot: str) -> bool:
        """The robot's controller path ends at a wait point (latest snapshot)."""
        return robot in self._holding

    # ------------------------------------------------------------------ the worker
    def _loop(self) -> None:
        while True:
            item = self._q.get()
            batch = [item]
            while True:
                try:
                    batch.append(self._q.get_nowait())
                except queue.Empty:
                    break
            if any(b is None for b in batch):
                return
            last_pos: dict[str, tuple] = {}
            for b in batch:
                try:
                    if b[0] == "pos":
                        prev = last_pos.get(b[1])
                        if prev is not None:  # keep the newest positions; no replanned path is lost
                            b = (*b[:4], {**prev[4], **b[4]})
                        last_pos[b[1]] = b
                    else:
                        self._handle(b)
                except Exception as exc:  # noqa: BLE001 - the node must go on; the robot goes uncoordinated
                    self._failed(b, exc)
            for b in last_pos.values():
                try:
                    self._positions(*b[1:])
                except Exception as exc:  # noqa: BLE001
                    self._failed(b, exc)
            self._snapshot()

    def _failed(self, item: tuple, exc: Exception) -> None:
        self.errors += 1
        log.warning("traffic coordination failed on %s: %s", item[0], exc, exc_info=True)
        if item[0] == "goal":
            _, map_id, _grid, robot, gen, wp, *_ = item
            self._out.append(TrafficUpdate(robot, map_id, gen, wp, False, np.zeros((0, 3)), True))

    def _handle(self, item: tuple) -> None:
        if item[0] == "remove":
            where = self._where.pop(item[1], None)
            if where is not None:
                co = self._cos.get(where[0])
                if co is not None:
                    co.remove(item[1])
            return
        _, map_id, grid, robot, gen, wp, vmax, radius, t = item
        c0 = time.thread_time()
        old = self._where.get(robot)
        if old is not None and old[0] != map_id and old[0] in self._cos:
            self._cos[old[0]].remove(robot)
        co = self._cos.get(map_id)
        if co is None or co.grid is not grid and co.grid.digest() != grid.digest():
            co = self._cos[map_id] = Coordinator(grid, radius, self.params)
            self._maps = frozenset(self._cos)
        self._where[robot] = (map_id, gen)
        ch = co.set_goal(robot, wp, t=t, max_speed=vmax, radius=radius)
        plan = co.timed_plan(robot, t)
        self.goal_ms.append((time.thread_time() - c0) * 1e3)
        self._out.append(TrafficUpdate(robot, map_id, gen, ch.path, ch.hold, plan, True))

    def _positions(self, map_id: str, t: float, positions: dict[str, tuple], replanned: dict) -> None:
        co = self._cos.get(map_id)
        if co is None:
            return
        mine = {k: np.asarray(v) for k, v in positions.items() if self._where.get(k, ("",))[0] == map_id}
        changes = []
        for rid, path in replanned.items():
            if rid in mine:
                ch = co.on_replan(rid, path, t=t)
                if ch is not None:
                    changes.append(ch)
        changes += co.update(t, mine)
        for ch in changes:
            gen = self._where.get(ch.robot, (map_id, 0))[1]
            plan = co.timed_plan(ch.robot, t)
            self._out.append(TrafficUpdate(ch.robot, map_id, gen, ch.path, ch.hold, plan, False))

    def _snapshot(self) -> None:
        waiting: dict[str, str | None] = {}
        holding = set()
        for co in self._cos.values():
            for rid in co.robots():
                if co.holding(rid):
                    holding.add(rid)
                    if co.waiting(rid):
                        waiting[rid] = co.waiting_for(rid)
        self._waiting = waiting      # replaced whole: the tick thread reads one consistent dict
        self._holding = frozenset(holding)


# --------------------------------------------------------------------------- the node's few lines


def apply_traffic(node: Any, updates: list[TrafficUpdate]) -> None:
    """On the tick thread: give the controller each ready path; a robot whose new goal was waiting for its
    coordinated path starts navigating; the timed plan goes to ``lodestar/plan/{robot}``."""
    from clients import protocol as wire
    from planning.vocabulary import RobotState

    for u in updates:
        r = node._robots.get(u.robot)
        mc = node._maps.get(u.map_id)
        if r is None or mc is None or r.generation != u.generation or r.map_id != u.map_id:
            continue  # forgotten, or superseded by a newer goal
        if u.robot not in mc.robots:
            continue
        try:
            mc.set_path(u.robot, u.path)
        except Exception as exc:  # noqa: BLE001 - a bad path fails this robot only
            node._fail(r, getattr(exc, "code", "INVALID_PATH"), str(exc))
            continue
        if r.state == RobotState.PLANNING:
            r.state = RobotState.NAVIGATING
            node._publish_status(r, time.monotonic(), force=True)
        if len(u.plan):
            node._put(wire.plan_key(u.robot),
                      wire.TimedPlan(time.monotonic(), u.map_id, tuple(map(tuple, u.plan.tolist()))).encode())


def submit_positions(traffic: NodeTraffic, map_id: str, mc: Any, now: float, poses: dict[str, Any],
                     res: Any) -> None:
    """After a controller step: the map's positions and the controller's replanned paths to the worker, at
    most every `POSITION_PERIOD_S` per map (at once when the controller replanned someone)."""
    replan = getattr(res, "replan", ())
    path_of = getattr(mc.ctrl, "path", None)     # a plugin controller may not say
    if not replan and now - traffic.sent_at.get(map_id, -1e9) < POSITION_PERIOD_S:
        return
    traffic.sent_at[map_id] = now
    replanned = {rid: path_of(rid) for rid in replan} if path_of is not None else {}
    traffic.submit_positions(map_id, now, poses, replanned)


def traffic_state(traffic: NodeTraffic, robot: str, state: str) -> str:
    """The state to report: ``waiting`` while coordination holds the robot for its turn (also once it
    stands at its wait point, where the controller alone would say ``reached``)."""
    waiting, _ = traffic.waiting_for(robot)
    if waiting or (state == "reached" and traffic.holding(robot)):
        return "waiting"
    return state
