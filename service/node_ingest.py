"""Goals, poses, tracks and plans applied by the controller node's tick, and the robots it forgets.

`IngestMixin` is mixed into `service.node.ControllerNode` (its state is created in the node's ``__init__``):
it turns one tick's inbox into robot records (admission of ``service.admission``: goal budget, robot limit,
new robots per tick), submits plans to the planner thread and applies their answers, keeps the merged track
lists, and forgets robots without a pose (see ``service.node``'s module docstring, Decisions).
"""

from __future__ import annotations

import contextlib
import math
import queue
import time

import numpy as np

from clients import protocol as wire
from planning.errors import LodestarError
from planning.vocabulary import RobotState
from service.admission import MAX_FORGETS_PER_SWEEP, MAX_PLANS_PER_TICK, MAX_TRACK_SOURCES, MAX_TRACKS
from service.node_intake import DECODERS, Item
from service.node_state import MapControl, PlanJob, RobotEntry

__all__ = ["IngestMixin"]


class IngestMixin:
    """Ingestion, planning hand-off and forgetting of `service.node.ControllerNode` (see the module)."""

    #: when the robots were last re-dealt (monotonic [s]): the peers message goes out every tick for a while
    #: after (`service.node_peers.peers_due`)
    _dealt_at = -math.inf
    #: when this worker's last peers message went out (monotonic [s])
    _peers_at = -math.inf

    def _ingest_goals(self, items: list[tuple[str, Item]], now: float) -> None:
        for key, (data, _rx) in items:
            got = self._decoded("goal", key, data)
            if got is None:
                continue
            rid, goal = got
            if not self._shard.owns(rid):  # another worker's robot: its goal is kept for a takeover
                self._shard.shelve(rid, goal)
                continue
            self._shard.shelf.pop(rid, None)
            r = self._robots.get(rid)
            if r is not None and goal.same_target(r.goal) and r.state != RobotState.FAILED:
                continue  # re-sent goal (e.g. after a controller restart): nothing to do
            self._accept_goal(rid, goal, r, now)

    def _deal(self, now: float) -> None:
        """The membership changed: hand over the robots another worker owns now, take over the new own ones.

        A robot handed over is forgotten here (publisher, token, controller slot: this tick sends it no
        command) and its goal shelved; a robot taken over starts from its shelved goal as a new robot would
        (planned from its next pose). O(robots) rendezvous weights, once per membership change.
        """
        sh = self._shard
        self._shard_version = sh.version
        self._dealt_at = now
        self._metrics.workers.set(len(sh.workers()))
        shared = bool(sh.others())
        if not shared:  # alone: one wildcard hears every robot from now on (node_intake.PoseSubscriptions)
            self._poses.share(False, ())
        lost = [rid for rid in self._robots if not sh.owns(rid)]
        for rid in lost:
            r = self._robots[rid]
            self._forget(rid, None)
            sh.shelve(rid, r.goal)
        gained = [rid for rid in sh.shelf if sh.owns(rid)]
        for rid in gained:
            goal = sh.shelf.pop(rid)
            self._accept_goal(rid, goal, None, now)
        if shared:  # one pose subscriber per own robot: the others' poses are routed to their owners only
            self._poses.share(True, list(self._robots))
        if lost or gained:
            h = self.stats.handovers
            h["lost"] += len(lost)
            h["gained"] += len(gained)
            self._metrics.handovers.labels("lost").inc(len(lost))
            self._metrics.handovers.labels("gained").inc(len(gained))
            self._note("handover", f"worker {self.node_id}: {len(gained)} robots taken over, {len(lost)} "
                       f"handed over ({len(sh.workers())} live workers)")

    def _accept_goal(self, rid: str, goal: wire.Goal, r: RobotEntry | None, now: float) -> None:
        o = self.options
        map_id = goal.map_id or self.default_map
        radius = o.robot_radius if goal.radius is None else goal.radius
        speed = o.max_speed if goal.max_speed is None else goal.max_speed
        kin = goal.kinematics or o.kinematics
        if r is None:
            while len(self._waiting) >= o.max_robots:  # the robot that waited longest for its pose makes room
                self._forget(next(iter(self._waiting)), "evicted")
            r = RobotEntry(rid, goal, map_id or "", radius, speed, kin)
            self._robots[rid] = r
            self._waiting[rid] = now  # served (publisher, token, commands) from its first pose
            self._poses.add(rid)  # its pose subscriber, while other workers are alive
        else:
            if rid in self._waiting:
                self._waiting[rid] = now
                self._waiting.move_to_end(rid)
            old_map = r.map_id
            r.goal, r.map_id, r.radius, r.max_speed, r.kinematics = goal, map_id or "", radius, speed, kin
            if old_map in self._maps and old_map != r.map_id:
                self._maps[old_map].remove(rid)
            elif old_map in self._maps:
                self._maps[old_map].ctrl.clear_path(rid)
        r.generation += 1
        r.planned = False
        r.code = r.detail = None
        if not map_id:
            self._fail(r, "MAP_NOT_FOUND", "the goal names no map_id and the node has no default map")
            return
        r.state = RobotState.PLANNING
        if r.pose is not None:
            self._submit_plan(r)

    def _fail(self, r: RobotEntry, code: str, detail: str) -> None:
        r.state, r.code, r.detail = RobotState.FAILED, code, detail
        r.planned = True
        mc = self._maps.get(r.map_id)
        if mc is not None:
            mc.remove(r.id)
        self.stats.plans[code] = self.stats.plans.get(code, 0) + 1
        self._metrics.plans.labels(code).inc()
        self._publish_status(r, time.monotonic(), force=True)

    def _submit_plan(self, r: RobotEntry) -> None:
        start = (float(r.pose[0]), float(r.pose[1]))
        job = PlanJob(r.id, r.generation, self.grid, r.map_id, start, (r.goal.x, r.goal.y), r.radius,
                      self._params.path_clearance, r.goal.planner)
        self._plans_out.put(r.id, job, priority=r.established)  # replaces a pending job of the robot
        r.planned = True  # submitted

    def _serve(self, r: RobotEntry) -> bool:
        """At its first pose: serve the robot if there is room (publisher, token), else refuse it."""
        o = self.options
        if self._promotions <= 0:
            return False  # enough robots declared this tick: it stays waiting, its next pose tries again
        if self._served >= o.max_robots:
            detail = (f"the controller node serves {o.max_robots} robots already (max_robots); "
                      "re-send the goal later")
            self._drop("goal", "robot_limit", f"robot {r.id}: {detail}")
            refusal = wire.Status(time.time(), RobotState.FAILED, "ROBOT_LIMIT", detail, r.goal.goal_id, None)
            self._put(wire.status_key(r.id), refusal.encode())
            self._forget(r.id, None)
            return False
        self._promotions -= 1
        self._waiting.pop(r.id, None)
        r.served = True
        self._served += 1
        self._declare_robot(r)
        return True

    def _ingest_poses(self, single: dict[str, Item], batched: dict[str, Item]) -> None:
        robots = self._robots
        decoded, key_ids, decode = self._decoded, self._key_ids, DECODERS["pose"][1]
        for key, (data, rx) in single.items():
            # the common cases inline, as `_decoded` takes them: decoded by the intake (a tuple), or the
            # bytes of a key whose id is cached; anything else (a new key, a drop to count) goes its way
            if type(data) is tuple:
                got = data
            else:
                ident = key_ids.get(key) if type(data) is bytes else None
                try:
                    got = (ident, decode(data)) if ident is not None else decoded("pose", key, data)
                except Exception:  # refused: decoded again there, and the drop counted
                    got = decoded("pose", key, data)
            if got is None:
                continue
            rid, (t, x, y, yaw, vx, vy) = got
            r = robots.get(rid)
            if r is None or (not r.served and not self._serve(r)):
                continue  # unknown robot (ignored until it has a goal), or one too many
            if r.fleet is not None:  # back on its own key: its ring is swept by the intake thread again
                self._poses.quiet(rid, False)
            r.pose = [x, y, yaw, vx, vy]
            r.pose_t, r.pose_rx, r.fleet = t, rx, None
        for key, (data, rx) in batched.items():
            got = self._decoded("poses", key, data)
            if got is None:
                continue
            fleet, bp = got
            rows = bp.poses
            served = 0
            for n, rid in enumerate(bp.ids):
                r = robots.get(rid)
                if r is None or (not r.served and not self._serve(r)):
                    continue
                if r.fleet is None:  # its poses come batched: its own key's ring is swept by the tick only
                    self._poses.quiet(rid, True)
                r.pose = rows[n]
                r.pose_t, r.pose_rx, r.fleet = bp.t, rx, fleet
                served += 1
            if served:  # a fleet is remembered while it has robots here (see _sweep)
                self._fleets[fleet] = "batched-binary" if bp.reply == "batched" and bp.binary else bp.reply
        for r in robots.values():
            if r.pose is not None and not r.planned:
                self._submit_plan(r)

    def _ingest_tracks(self, items: dict[str, Item], now: float) -> None:
        for key, (data, rx) in items.items():
            got = self._decoded("tracks", key, data)
            if got is None:
                continue
            source, tr = got
            held = sum(len(a) for s_, (a, _, _) in self._tracks.items() if s_ != source)
            if len(tr.tracks) + held > MAX_TRACKS or (source not in self._tracks
                                                       and len(self._tracks) >= MAX_TRACK_SOURCES):
                self._drop("tracks", "too_many_tracks", f"{key}: {len(tr.tracks)} tracks on top of {held} "
                           f"from {len(self._tracks)} sources (limits {MAX_TRACKS} tracks, "
                           f"{MAX_TRACK_SOURCES} sources)")
                continue
            arr = np.array([[x.x, x.y, x.vx, x.vy, x.radius] for x in tr.tracks],
                           dtype=np.float64).reshape(-1, 5)
            self._tracks[source] = (arr, [f"{source}/{x.id}" for x in tr.tracks], rx)
        ttl = self.options.track_ttl_s
        for source in [s for s, (_, _, rx) in self._tracks.items() if now - rx > ttl]:
            del self._tracks[source]

    def _apply_plans(self) -> None:
        for _ in range(MAX_PLANS_PER_TICK):  # the rest wait for the next tick
            try:
                done = self._plans_done.get_nowait()
            except queue.Empty:
                return
            r = self._robots.get(done.robot)
            if r is None or r.generation != done.generation:
                continue  # superseded by a newer goal
            if done.waypoints is None:
                self._fail(r, done.code or "NO_VALID_PATH", done.detail or "no path")
                continue
            self.stats.plans["OK"] = self.stats.plans.get("OK", 0) + 1
            self._metrics.plans.labels("OK").inc()
            r.established = True
            mc = self._maps.get(done.map_id)
            if mc is None:
                mc = self._maps[done.map_id] = MapControl(done.grid, self._params, self.options.controller)
            try:
                mc.set_robot(r)
                if self.traffic.enabled:  # its controller path comes from fleet coordination
                    self.traffic.submit_goal(done.map_id, mc.grid, r.id, r.generation, done.waypoints,
                                             max_speed=r.max_speed, radius=r.radius, t=time.monotonic())
                else:
                    mc.set_path(r.id, done.waypoints)
            except LodestarError as exc:
                self._fail(r, exc.code, exc.detail)
                continue
            if not self.traffic.enabled:
                r.state = RobotState.NAVIGATING
            self._put(wire.path_key(r.id),
                          wire.PathMsg(time.time(), done.map_id, tuple(done.waypoints), done.length).encode())
            self._publish_status(r, time.monotonic(), force=True)

    def _sweep(self, now: float) -> None:
        """Forget robots without a pose since their goal, or silent for too long (whatever their state)."""
        o = self.options
        waiting = self._waiting
        expire = now - o.no_pose_timeout_s
        while waiting:
            rid, at = next(iter(waiting.items()))
            if at >= expire:
                break
            self._forget(rid, "no_pose")
        self._poses.housekeep()  # pose subscribers of forgotten robots, a bounded number a tick
        if now - self._swept_at < 0.25:  # the O(robots) part four times a second
            return
        self._swept_at = now
        silent = now - o.forget_after_s
        gone = [rid for rid, r in self._robots.items() if r.served and r.pose_rx < silent]
        for rid in gone[:MAX_FORGETS_PER_SWEEP]:  # undeclarations are bounded too: the rest go next time
            self._forget(rid, "silent")
        if len(self._fleets) > len(self._fleet_users()):
            used = self._fleet_users()
            for fleet in [f for f in self._fleets if f not in used]:
                del self._fleets[fleet]
                self._fleet_seq.pop(fleet, None)
                pub = self._fleet_pubs.pop(wire.cmds_key(fleet), None)
                if pub is not None:
                    with contextlib.suppress(Exception):
                        pub.undeclare()

    def _fleet_users(self) -> set[str]:
        return {r.fleet for r in self._robots.values() if r.fleet is not None}

    def _forget(self, rid: str, reason: str | None) -> None:
        """Drop a robot and everything declared for it; ``reason`` (None: not counted) labels the metric."""
        r = self._robots.pop(rid, None)
        if r is None:
            return
        self._waiting.pop(rid, None)
        self._poses.remove(rid)
        self._plans_out.discard(rid)
        if r.served:
            self._served -= 1
        mc = self._maps.get(r.map_id)
        if mc is not None:
            mc.remove(rid)
        self.traffic.submit_remove(rid)
        for ent in (r.publisher, r.status_pub, r.token):
            if ent is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    ent.undeclare()
        if reason is not None:
            self.stats.forgotten[reason] = self.stats.forgotten.get(reason, 0) + 1
            self._metrics.forgotten.labels(reason).inc()
            why = {"no_pose": f"no pose within {self.options.no_pose_timeout_s:g} s of its goal",
                   "silent": f"no pose for {self.options.forget_after_s:g} s",
                   "evicted": f"more than {self.options.max_robots} robots wait for their first pose"}[reason]
            self._note("forget-" + reason, f"forgot robot {rid} ({why})")

