"""The controller node's side of fleet traffic coordination: `planning.traffic.Coordinator` on a thread.

The tick thread never waits for it. It hands the worker events through a queue and, each tick, takes the
answers that are ready:

- `NodeTraffic.submit_goal` when a robot's global plan is done (the robot stays in ``planning``, zero
  command, until the coordinator's answer arrives: a few milliseconds, the next tick or the one after);
- `NodeTraffic.submit_positions` after each controller step with the map's robot positions and the
  moving-obstacle tracks the controllers were given (the coordinator's jam rule reads them:
  `planning.traffic.walkers`), and
  `NodeTraffic.submit_replan` with the paths the controller replanned (the worker keeps only the latest
  positions);
- `NodeTraffic.submit_remove` when the node forgets a robot.

`NodeTraffic.take` returns the controller paths to apply (`TrafficUpdate`, with the timed plan for
``lodestar/plan/{robot}``); `NodeTraffic.waiting_for` reads the latest snapshot of who waits for whom
(state ``waiting``). One `Coordinator` per map, for the largest robot radius seen on it when it was made.
A failure inside the coordinator is logged and counted, and the robot gets its plan uncoordinated: nothing
hangs on it.

Several workers (``service.traffic_share``, docs/sharding.md): the coordinators of a workers group run on
one worker, its traffic leader. Every worker sends the leader its robots' routes, replans and removals, and a
sync of all its robots after each membership change; the leader reads the other workers' positions from
their ``lodestar/peers/{worker}`` messages, coordinates everybody with the one `Coordinator`, and sends each
worker the path changes of its robots, which `take` hands to the tick as if they were local. The leader's
own robots never leave the process; with one worker nothing leaves it at all.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from planning.traffic import Coordinator, TrafficParams
from service import traffic_share as share
from service.traffic_share import LeaderMsg, RouteMsg, TrafficShare, TurnsMsg, UpdateMsg

__all__ = ["NodeTraffic", "TrafficUpdate", "apply_traffic", "submit_positions", "traffic_state"]

log = logging.getLogger("lodestar.traffic")

#: Positions go to the coordinator at most this often per map [s] (10 Hz: robots move 5 cm at 0.5 m/s).
POSITION_PERIOD_S = 0.1
#: A robot whose owner left the group keeps its turns this long [s] unless its new owner registers it first.
ORPHAN_TIMEOUT_S = 10.0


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
        #: ready paths, and (waiting, holding) snapshots taken in order with them (`take`)
        self._out: collections.deque[Any] = collections.deque()
        self._cos: dict[str, Coordinator] = {}
        self._waiting: dict[str, str | None] = {}      # snapshot: robots waiting -> the robot they wait for
        self._holding: frozenset[str] = frozenset()
        self._thread: threading.Thread | None = None
        #: thread CPU time [ms] of each new goal's coordination (the worker's share), most recent last
        self.goal_ms: collections.deque[float] = collections.deque(maxlen=100_000)
        self.errors = 0
        #: map id -> when the tick thread last sent its positions (monotonic s; tick thread only)
        self.sent_at: dict[str, float] = {}
        # -- the group (service.traffic_share), set up by start(node)
        self.worker = ""        # this worker's id ("": no node, alone)
        self.leader = ""        # the worker leading the group's traffic ("" or self.worker: this one)
        self._node: Any = None
        self._share: TrafficShare | None = None
        self._version = -1      # tick thread: the membership version last dealt with
        self._mine: dict[str, RouteMsg] = {}   # tick thread: own robots' routes, for syncs
        self._hold_of: dict[str, bool] = {}    # tick thread: own robots' last hold flags
        self._peers_at = -math.inf             # tick thread: when the leader last took the peers' positions
        # -- the leader's state (worker thread)
        self._reg: dict[str, tuple[str, RouteMsg]] = {}   # robot -> (its owner, its route)
        self._grids: dict[str, Any] = {}
        self._pos: dict[str, tuple[float, float]] = {}     # robot -> latest (x, y) [m]
        self._tracks: dict[str, Any] = {}                  # map -> its latest moving-obstacle tracks
        self._members: frozenset[str] = frozenset()
        self._leading = True    # worker thread: it leads as of the last membership it handled (alone: yes)
        self._synced: dict[str, frozenset[str]] = {}       # worker -> the membership its last sync named
        self._collect_until: float | None = None           # decisions held until every sync is in
        self._collect_from = 0.0
        self._orphans: dict[str, float] = {}               # robot of a departed owner -> dropped after
        self._pending: dict[str, list[TrafficUpdate]] = {}  # worker -> updates of this batch
        self._snap_sent: dict[str, tuple] = {}
        #: leader rebuilds after membership changes, and the last one's figures
        self.rebuilds = 0
        self.last_rebuild: dict[str, Any] = {}
        #: turns messages ignored because they came from a worker that is not this worker's leader
        self.not_leader = 0

    # ------------------------------------------------------------------ lifetime (any thread)
    def start(self, node: Any = None) -> NodeTraffic:
        """Start the worker thread; with ``node`` (a started `service.node.ControllerNode`) also the group's
        traffic messages on its session (``service.traffic_share``)."""
        if self.enabled and self._thread is None:
            if node is not None and getattr(node, "session", None) is not None:
                self._node = node
                self.worker = self.leader = node.node_id
                self._leading = False  # until its first tick has named the leader
                self._share = TrafficShare(node.session, node.node_id, node._shard.group,
                                           on_lead=self._on_lead, on_turns=self._on_turns,
                                           warn=getattr(node, "_warn", None))
            self._thread = threading.Thread(target=self._loop, name="lodestar-traffic", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 2.0) -> None:
        t = self._thread
        if t is not None:
            self._q.put(None)
            t.join(timeout)
            self._thread = None
        if self._share is not None:
            self._share.close()
            self._share = None

    def leads(self) -> bool:
        """Whether this worker runs the group's coordinators (as the tick thread last saw the membership)."""
        return self.leader in ("", self.worker)

    def status(self) -> dict[str, Any]:
        """The traffic leader and rebuild counts (for `ControllerNode.health`)."""
        return {"leader": self.leader or None, "leads": self.leads(), "rebuilds": self.rebuilds,
                "last_rebuild": dict(self.last_rebuild), "errors": self.errors,
                "dropped": self._share.dropped if self._share is not None else 0}

    # ------------------------------------------------------------------ the tick thread's calls
    def submit_goal(self, map_id: str, grid: Any, robot: str, generation: int, waypoints, *, max_speed: float,
                    radius: float, t: float) -> None:
        """A robot's new global plan (K, 2) [m] on ``map_id``; its controller path comes from `take`."""
        wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        if not self.enabled:
            self._out.append(TrafficUpdate(robot, map_id, generation, wp, False, np.zeros((0, 3)), True))
            return
        rt = share.route_msg(robot, map_id, generation, wp, max_speed, radius)
        self._mine[robot] = rt
        self._hold_of.pop(robot, None)
        self._to_leader(LeaderMsg(self.worker, "goal", routes=[rt]), grid)

    def submit_replan(self, map_id: str, robot: str, path: Any) -> None:
        """The controller replanned ``robot`` (stuck): its new path (K, 2) [m] becomes its route."""
        rt = self._mine.get(robot)
        if not self.enabled or rt is None or rt.map_id != map_id:
            return
        wp = np.asarray(path, dtype=np.float64).reshape(-1, 2)
        if len(wp) == 0:
            return
        rt = msgspec.structs.replace(rt, route=[(float(a), float(b)) for a, b in wp.tolist()])
        self._mine[robot] = rt
        self._to_leader(LeaderMsg(self.worker, "replan", routes=[rt]))

    def submit_positions(self, map_id: str, t: float, positions: dict[str, Any],
                         replanned: dict[str, np.ndarray] | None = None, tracks: Any = None) -> None:
        """Robot positions (id -> [x, y, ...] [m]) on ``map_id`` at time ``t`` [s], the controller's
        replanned paths (id -> (K, 2) [m]) and the moving-obstacle tracks of that step (a
        `planning.control.batch.Tracks`, world frame; None: none). Positions and tracks matter only on the
        leader (the others' positions reach it through ``lodestar/peers``; their tracks are its own)."""
        if not self.enabled:
            return
        for rid, path in (replanned or {}).items():
            self.submit_replan(map_id, rid, path)
        if self.leads():
            xy = {k: (float(v[0]), float(v[1])) for k, v in positions.items() if k[:1] != "~"}
            self._q.put(("pos", float(t), xy, map_id, tracks))

    def submit_remove(self, robot: str) -> None:
        if self.enabled:
            self._mine.pop(robot, None)
            self._hold_of.pop(robot, None)
            self._to_leader(LeaderMsg(self.worker, "remove", robots=[robot]))

    def take(self) -> list[TrafficUpdate]:
        """The controller paths ready since the last call, oldest first (and, in a group, the membership and
        the other workers' positions handed to the leader: see `_poll`)."""
        if self._node is not None:
            self._poll()
        out = []
        while self._out:
            u = self._out.popleft()
            if type(u) is tuple:  # who waits, as of the updates before it: switched with their paths
                self._waiting, self._holding = u
                continue
            if u.robot in self._mine:
                self._hold_of[u.robot] = u.hold
            out.append(u)
        return out

    def waiting_for(self, robot: str) -> tuple[bool, str | None]:
        """(waits for its turn, the robot it waits for) from the worker's latest snapshot."""
        w = self._waiting
        return (robot in w, w.get(robot))

    def holding(self, robot: str) -> bool:
        """The robot's controller path ends at a wait point (latest snapshot)."""
        return robot in self._holding

    def _to_leader(self, msg: LeaderMsg, grid: Any = None) -> None:
        if self.leads():
            self._q.put(("lead", msg, grid))
        else:  # the worker thread publishes (a put may block on congestion: never the tick's)
            self._q.put(("send", self.leader, msg))

    def _poll(self) -> None:
        """Tick thread, in a group: after a membership change name the leader and sync this worker's robots
        to it; on the leader, hand the other workers' positions (their last peers messages) to the worker."""
        node = self._node
        sh = node._shard
        if sh.version != self._version:
            self._version = sh.version
            workers = sh.workers()
            new = share.leader(workers, sh.group) or self.worker
            if new != self.leader:
                log.info("traffic: worker %s leads the turns of %d workers (was %s)", new, len(workers),
                         self.leader or "-")
            self.leader = new
            self._q.put(("members", frozenset(workers), new))
            self._to_leader(self._sync_msg(node, workers))
        if not self.leads() or not node._peers:
            return
        now = time.monotonic()
        if now - self._peers_at < POSITION_PERIOD_S:
            return
        self._peers_at = now
        ids, rows = node._peer_robots()  # the other workers' robots, but those this worker owns now
        xy = {rid: (row[0], row[1]) for rid, row in zip(ids, rows[:, :2].tolist(), strict=True)}
        if xy:
            self._q.put(("pos", now, xy))

    def _sync_msg(self, node: Any, workers: frozenset[str]) -> LeaderMsg:
        """All of this worker's robots for the leader: the planned ones with their routes, and those whose
        plan is pending as placeholders (generation -1, the route one point where they stand: the leader
        answers nothing for them, but one standing in a passage keeps it until its route comes)."""
        routes = []
        seen: dict[str, Any] | None = None
        for rid, r in list(node._robots.items()):
            p = r.pose
            rt = self._mine.get(rid)
            if rt is not None and rt.generation == r.generation:
                q = p if p is not None else rt.route[0]
                routes.append(msgspec.structs.replace(rt, x=float(q[0]), y=float(q[1]),
                                                      hold=self._hold_of.get(rid, False)))
                continue
            if p is None:  # just taken over (no pose yet): where its old owner last said it was
                if seen is None:
                    seen = {i: row for ids, rows, _rx in list(node._peers.values())
                            for i, row in zip(ids, rows[:, :2].tolist(), strict=True)}
                p = seen.get(rid)
            if p is not None and r.map_id:
                routes.append(share.route_msg(rid, r.map_id, -1, [p[:2], p[:2]], r.max_speed, r.radius, p))
        return LeaderMsg(self.worker, "sync", routes=routes, members=sorted(workers))

    # ------------------------------------------------------------------ Zenoh callbacks (their threads)
    def _on_lead(self, msg: LeaderMsg) -> None:
        self._q.put(("lead", msg, None))

    def _on_turns(self, msg: TurnsMsg) -> None:
        """The leader's path changes for this worker's robots (ignored unless from this worker's leader)."""
        if msg.sender != self.leader or self.leads():
            self.not_leader += 1
            return
        now = time.monotonic()
        for u in msg.updates:
            plan = np.asarray(u.plan, dtype=np.float64).reshape(-1, 3)
            if len(plan):
                plan[:, 2] += now
            self._out.append(TrafficUpdate(u.robot, u.map_id, u.generation,
                                           np.asarray(u.path, dtype=np.float64).reshape(-1, 2), u.hold, plan,
                                           u.new_goal))
        self._out.append((dict(msg.waiting), frozenset(msg.holding)))

    # ------------------------------------------------------------------ the worker
    def _loop(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=self._wake_in())
            except queue.Empty:
                item = ("tick",)
            batch = [item]
            while True:
                try:
                    batch.append(self._q.get_nowait())
                except queue.Empty:
                    break
            if any(b is None for b in batch):
                return
            t_pos = None
            for b in batch:
                try:
                    if b[0] == "pos":  # keep the newest positions of the robots coordinated here
                        reg = self._reg
                        self._pos.update({k: v for k, v in b[2].items() if k in reg})
                        t_pos = b[1] if t_pos is None else max(t_pos, b[1])
                        if len(b) > 3:   # the tick's own, per map (the peers' positions come without tracks)
                            self._tracks[b[3]] = b[4]
                    elif b[0] == "lead":
                        self._lead(b[1], b[2])
                    elif b[0] == "members":
                        self._on_members(b[1], b[2])
                    elif b[0] == "send" and self._share is not None:
                        self._share.to_leader(b[1], b[2])
                except Exception as exc:  # noqa: BLE001 - the node must go on; the robot goes uncoordinated
                    self._failed(b, exc)
            try:
                self._expire_orphans()
                if self._collect_until is not None:
                    self._maybe_rebuild()
                elif t_pos is not None and self._leading:
                    self._update(t_pos)
            except Exception as exc:  # noqa: BLE001
                self._failed(("update",), exc)
            self._flush()

    def _wake_in(self) -> float | None:
        """How long the worker may sleep without an event: until the sync deadline or an orphan's expiry."""
        ends = [t for t in (self._collect_until, min(self._orphans.values(), default=None)) if t is not None]
        return max(0.01, min(ends) - time.monotonic()) if ends else None

    def _failed(self, item: tuple, exc: Exception) -> None:
        self.errors += 1
        log.warning("traffic coordination failed on %s: %s", item[0], exc, exc_info=True)
        if item[0] == "lead" and isinstance(item[1], LeaderMsg) and item[1].kind == "goal":
            for rt in item[1].routes:
                wp = np.asarray(rt.route, dtype=np.float64).reshape(-1, 2)
                self._emit(item[1].sender, TrafficUpdate(rt.robot, rt.map_id, rt.generation, wp, False,
                                                         np.zeros((0, 3)), True))

    def _lead(self, msg: LeaderMsg, grid: Any) -> None:
        w = msg.sender
        if msg.kind == "goal":
            for rt in msg.routes:
                if grid is not None:
                    self._set_grid(rt.map_id, grid)
                self._goal(w, rt)
        elif msg.kind == "replan":
            for rt in msg.routes:
                self._replan(w, rt)
        elif msg.kind == "remove":
            for rid in msg.robots:
                self._remove(w, rid)
        elif msg.kind == "sync":
            self._sync(w, msg)

    def _set_grid(self, map_id: str, grid: Any) -> None:
        old = self._grids.get(map_id)
        if old is grid:
            return
        self._grids[map_id] = grid
        co = self._cos.get(map_id)
        if co is not None and co.grid is not grid and co.grid.digest() != grid.digest():
            del self._cos[map_id]  # the map changed under its id: a new coordinator (its robots re-register)

    def _grid(self, map_id: str) -> Any:
        g = self._grids.get(map_id)
        if g is None:
            if self._node is None:
                raise KeyError(f"traffic: no grid for map {map_id!r}")
            g = self._grids[map_id] = self._node.grid(map_id)  # another worker's map: cached, or fetched
        return g

    def _co(self, map_id: str, radius: float) -> Coordinator:
        co = self._cos.get(map_id)
        if co is None:
            co = self._cos[map_id] = Coordinator(self._grid(map_id), radius, self.params)
        return co

    def _goal(self, w: str, rt: RouteMsg) -> None:
        old = self._reg.get(rt.robot)
        self._reg[rt.robot] = (w, rt)
        self._orphans.pop(rt.robot, None)
        if old is not None and old[1].map_id != rt.map_id and old[1].map_id in self._cos:
            self._cos[old[1].map_id].remove(rt.robot)
        if not self._deciding():
            return  # registered at the rebuild
        c0 = time.thread_time()
        now = time.monotonic()
        co = self._co(rt.map_id, rt.radius)
        ch = co.set_goal(rt.robot, np.asarray(rt.route, dtype=np.float64), t=now, max_speed=rt.max_speed,
                         radius=rt.radius)
        plan = co.timed_plan(rt.robot, now)
        self.goal_ms.append((time.thread_time() - c0) * 1e3)
        self._emit(w, TrafficUpdate(rt.robot, rt.map_id, rt.generation, ch.path, ch.hold, plan, True))

    def _replan(self, w: str, rt: RouteMsg) -> None:
        cur = self._reg.get(rt.robot)
        if cur is None or cur[0] != w or cur[1].generation != rt.generation or cur[1].map_id != rt.map_id:
            return
        self._reg[rt.robot] = (w, rt)
        co = self._cos.get(rt.map_id)
        if not self._deciding() or co is None:
            return
        now = time.monotonic()
        ch = co.on_replan(rt.robot, np.asarray(rt.route, dtype=np.float64), t=now)
        if ch is not None:
            self._emit(w, TrafficUpdate(rt.robot, rt.map_id, rt.generation, ch.path, ch.hold,
                                        co.timed_plan(rt.robot, now), False))

    def _remove(self, w: str, rid: str) -> None:
        cur = self._reg.get(rid)
        if cur is None or cur[0] != w:
            return  # unknown, or already registered by its new owner
        del self._reg[rid]
        self._pos.pop(rid, None)
        self._orphans.pop(rid, None)
        co = self._cos.get(cur[1].map_id)
        if co is not None:
            co.remove(rid)

    def _on_members(self, workers: frozenset[str], leader: str) -> None:
        """The tick saw a new membership: if this worker leads, hold decisions until every live worker's sync
        is in (then `_maybe_rebuild`); else forget the group's turns (another worker has them)."""
        self._members = workers
        self._snap_sent.clear()  # who waits for whom goes out again, to everybody, after the change
        self._leading = leader == self.worker
        if not self._leading:
            for co in self._cos.values():
                for rid in co.robots():
                    co.remove(rid)
            self._reg.clear()
            self._pos.clear()
            self._orphans.clear()
            self._synced.clear()
            self._collect_until = None
            return
        now = time.monotonic()
        for rid, (w, _rt) in self._reg.items():
            if w not in workers and rid not in self._orphans:
                self._orphans[rid] = now + ORPHAN_TIMEOUT_S  # its turns stay until its new owner registers it
        self._collect_until = now + share.SYNC_TIMEOUT_S
        self._collect_from = now

    def _sync(self, w: str, msg: LeaderMsg) -> None:
        self._synced[w] = frozenset(msg.members)
        names = {rt.robot for rt in msg.routes}
        for rid in [rid for rid, (ow, _) in self._reg.items() if ow == w and rid not in names]:
            self._remove(w, rid)
        for rt in msg.routes:
            old = self._reg.get(rt.robot)
            if old is not None and old[1].map_id != rt.map_id and old[1].map_id in self._cos:
                self._cos[old[1].map_id].remove(rt.robot)
            self._reg[rt.robot] = (w, rt)
            self._pos[rt.robot] = (rt.x, rt.y)
            self._orphans.pop(rt.robot, None)
        if not self._deciding():
            return
        now = time.monotonic()
        if frozenset(msg.members) != self._members:  # the sender saw a membership this worker has not yet:
            self._collect_until, self._collect_from = now + share.SYNC_TIMEOUT_S, now  # wait for it (or 1 s)
            return
        self._register(sorted(names), now)  # a worker's own view changed: re-register its robots only

    def _deciding(self) -> bool:
        """This worker leads (as of the last membership it handled) and is not rebuilding."""
        return self._leading and self._collect_until is None

    def _expire_orphans(self) -> None:
        now = time.monotonic()
        for rid in [r for r, end in self._orphans.items() if end <= now]:
            cur = self._reg.get(rid)
            self._orphans.pop(rid, None)
            if cur is not None and cur[0] not in self._members:
                self._remove(cur[0], rid)

    def _maybe_rebuild(self) -> None:
        """Rebuild every map's turns once every live worker synced this membership (or at the deadline)."""
        now = time.monotonic()
        members = self._members
        missing = sorted(w for w in members if self._synced.get(w) != members)
        if missing and now < (self._collect_until or now):
            return
        self._collect_until = None
        c0, w0 = time.thread_time(), time.perf_counter()
        for co in self._cos.values():
            for rid in co.robots():
                co.remove(rid)
        self._register(list(self._reg), now)
        ms = (time.thread_time() - c0) * 1e3
        self.rebuilds += 1
        self.last_rebuild = {"workers": len(members), "robots": len(self._reg), "ms": round(ms, 2),
                             "wall_ms": round((time.perf_counter() - w0) * 1e3, 2),
                             "waited_ms": round((now - self._collect_from) * 1e3, 1), "missing": missing}
        if len(members) > 1 or missing:
            gone = f"; no sync from {', '.join(missing)}" if missing else ""
            log.info("traffic: worker %s rebuilt the turns of %d robots from %d workers in %.1f ms (after "
                     "%.0f ms%s)", self.worker, len(self._reg), len(members), ms,
                     (now - self._collect_from) * 1e3, gone)

    def _register(self, robots: list[str], now: float) -> None:
        """(Re-)register ``robots`` from their routes cut at their positions, in `share.rebuild_order`
        (robots inside a passage keep it); each gets its controller path (placeholders: nothing)."""
        routes: dict[str, np.ndarray] = {}
        for rid in robots:
            _w, rt = self._reg[rid]
            routes[rid] = share.trim_route(np.asarray(rt.route, dtype=np.float64),
                                           self._pos.get(rid, (rt.x, rt.y)))

        def inside(rid: str) -> bool:
            rt = self._reg[rid][1]
            try:
                cs, _ = self._co(rt.map_id, rt.radius).pm.crossings(routes[rid])
            except Exception:  # noqa: BLE001 - a map that cannot be had: registered (and failed) below
                return False
            return bool(cs) and cs[0].mouth_in == 0

        holding = {rid: self._reg[rid][1].hold for rid in robots}
        for k, rid in enumerate(share.rebuild_order(robots, holding, inside)):
            w, rt = self._reg[rid]
            try:
                co = self._co(rt.map_id, rt.radius)
                ch = co.set_goal(rid, routes[rid], t=now + 1e-6 * k, max_speed=rt.max_speed, radius=rt.radius)
            except Exception as exc:  # noqa: BLE001 - this robot goes uncoordinated, the others on
                self.errors += 1
                log.warning("traffic: registering robot %s failed: %s", rid, exc)
                if rt.generation >= 0:
                    self._emit(w, TrafficUpdate(rid, rt.map_id, rt.generation, routes[rid], False,
                                                np.zeros((0, 3)), False))
                continue
            if rt.generation >= 0:  # a placeholder holds what it stands in and is told nothing
                self._emit(w, TrafficUpdate(rid, rt.map_id, rt.generation, ch.path, ch.hold,
                                            co.timed_plan(rid, now), False))

    def _update(self, t: float) -> None:
        pos = self._pos
        for map_id, co in self._cos.items():
            mine = {rid: np.asarray(pos[rid]) for rid in co.robots() if rid in pos}
            if not mine:
                continue
            for ch in co.update(t, mine, self._tracks.get(map_id)):
                w, rt = self._reg.get(ch.robot, (self.worker, None))
                if rt is None or rt.generation < 0:
                    continue
                self._emit(w, TrafficUpdate(ch.robot, map_id, rt.generation, ch.path, ch.hold,
                                            co.timed_plan(ch.robot, t), False))

    def _emit(self, worker: str, u: TrafficUpdate) -> None:
        self._pending.setdefault(worker, []).append(u)

    def _flush(self) -> None:
        """This batch's updates to their owners (own ones to `take`), and who waits for whom."""
        pending, self._pending = self._pending, {}
        if not self.leads() or not self._leading:
            return  # not the leader (any longer): what it computed is nobody's business
        if self._collect_until is not None:
            return  # rebuilding: nothing is decided, and who waits stays as the last leader said
        snaps = self._snapshots()
        mine = snaps.pop(self.worker, ({}, frozenset()))
        self._out.extend(pending.pop(self.worker, ()))
        if mine != self._snap_sent.get(self.worker):  # taken by `take` after the paths it goes with
            self._snap_sent[self.worker] = mine
            self._out.append(mine)
        if self._share is None:
            return
        now = time.monotonic()
        for w in (set(pending) | set(snaps) | set(self._snap_sent)) - {self.worker}:
            ups = pending.get(w, [])
            snap = snaps.get(w, ({}, frozenset()))
            if not ups and self._snap_sent.get(w) == snap:
                continue
            self._snap_sent[w] = snap
            msg = TurnsMsg(self.worker, [_update_msg(u, now) for u in ups], snap[0], sorted(snap[1]))
            self._share.to_worker(w, msg)

    def _snapshots(self) -> dict[str, tuple[dict[str, str | None], frozenset[str]]]:
        """Per owner: its robots waiting (-> the robot they wait for) and holding at a wait point."""
        waiting: dict[str, dict[str, str | None]] = {}
        holding: dict[str, set[str]] = {}
        reg = self._reg
        for co in self._cos.values():
            for rid in co.robots():
                if co.holding(rid):
                    w = reg.get(rid, (self.worker,))[0]
                    holding.setdefault(w, set()).add(rid)
                    if co.waiting(rid):
                        waiting.setdefault(w, {})[rid] = co.waiting_for(rid)
        return {w: (waiting.get(w, {}), frozenset(holding.get(w, ()))) for w in set(waiting) | set(holding)}


def _update_msg(u: TrafficUpdate, now: float) -> UpdateMsg:
    plan = np.asarray(u.plan, dtype=np.float64).reshape(-1, 3).copy()
    if len(plan):
        plan[:, 2] -= now
    return UpdateMsg(u.robot, u.map_id, int(u.generation), [tuple(p) for p in np.asarray(u.path).tolist()],
                     bool(u.hold), [tuple(p) for p in plan.tolist()], bool(u.new_goal))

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
                     res: Any, tracks: Any = None) -> None:
    """After a controller step: the map's positions, the controller's replanned paths and the step's
    moving-obstacle ``tracks`` to the worker, at most every `POSITION_PERIOD_S` per map (at once when the
    controller replanned someone)."""
    replan = getattr(res, "replan", ())
    path_of = getattr(mc.ctrl, "path", None)     # a plugin controller may not say
    if not replan and now - traffic.sent_at.get(map_id, -1e9) < POSITION_PERIOD_S:
        return
    traffic.sent_at[map_id] = now
    replanned = {rid: path_of(rid) for rid in replan} if path_of is not None else {}
    traffic.submit_positions(map_id, now, poses, replanned, tracks)


def traffic_state(traffic: NodeTraffic, robot: str, state: str) -> str:
    """The state to report: ``waiting`` while coordination holds the robot for its turn (also once it
    stands at its wait point, where the controller alone would say ``reached``)."""
    waiting, _ = traffic.waiting_for(robot)
    if waiting or (state == "reached" and traffic.holding(robot)):
        return "waiting"
    return state
