"""The controller node's tick: the drift-free schedule, one control step per map, commands and statuses out.

`TickMixin` is mixed into `service.node.ControllerNode` (its state is created in the node's ``__init__``):
tick k starts at ``t0 + k / rate_hz`` on the monotonic clock; late ticks are skipped and counted, never run in
a burst. Each tick takes the inbox, runs one vectorised ``Controller.step`` per map for all fresh robots and
publishes one command per robot (or one batched message per fleet that asked for it) and the states (on
change and every ``status_period_s``).

Sub-period ticks (``NodeOptions.subticks`` K > 1, docs/sharding.md "Sub-period ticks"): the loop runs at
``K x rate_hz`` and each sub-tick steps only the robots whose pose is new since their last command, each at
most once a control period on average (`TickMixin._due`); the map's other robots with a fresh pose enter that
step as obstacles with their latest poses advanced to the sub-tick (`_resting`), as other workers' robots
do. The control law is unchanged: the same step with the control period as ``dt`` (a command is in force
until the robot's next one, a period later), the wall rule's ages from the poses' receipt as before, so a
command's validity horizon ``hold_s`` is a period plus its pose's (shorter) wait. The peers message goes out
once a control period. A pose then waits at most a sub-period for its step instead of a period.
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import time
from itertools import repeat
from math import isfinite
from typing import Any

import numpy as np

from clients import protocol as wire
from clients.protocol._codec import ENCODER
from planning.control.batch import rows_array
from planning.control.latency import predict_poses
from planning.control.spatial_hash import near_rows
from planning.errors import LodestarError
from planning.safety import command_horizon
from planning.vocabulary import RobotState
from service.admission import MAX_NEW_ROBOTS_PER_TICK
from service.coordination import apply_traffic, submit_positions, traffic_state
from service.node_options import KINDS
from service.node_peers import aged, others_rows, own_rows, peers_due, waiting_rows
from service.node_state import RobotEntry
from service.sharding import encode_peers

__all__ = ["TickMixin", "command_payload"]

log = logging.getLogger("service.node")

_STATE_SET = frozenset(wire.STATES)
#: Another worker's robot enters this worker's controller when it is within this of one of its robots [m],
#: plus the distance two robots at the map's top speed close within the safety layer's robot horizon.
PEER_MARGIN_M = 1.0
_encode = ENCODER.encode
#: Sub-period ticks: a robot's step may come this fraction of a control period before its theoretical time
#: (`TickMixin._due`). Over half a period, so a robot at the control rate whose poses land at either side
#: of a sub-tick's start (a sub-period apart, at K = 2 half a period, plus its clock's jitter) is never held
#: back; under one, so the long-run rate stays one command per period and two are 0.4 period apart at least.
STEP_TOLERANCE = 0.6
#: The tick loop sleeps until its next tick in steps of at most this [s] (`close` waits this long at most)
TICK_SLEEP_STEP_S = 0.1


def _near(poses: dict[str, Any], ids: list[str], rows: np.ndarray, reach: float,
          own: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
    """The peers (``ids``, rows ``[x, y, ...]``) within ``reach`` [m] of a robot in ``poses``.

    The pair finder's grid, asked only which peers have a robot in range (`planning.control.spatial_hash.
    near_rows`: one compiled call, the cost growing with the peers near a robot, not peers x robots).
    ``own``: the positions of ``poses`` (N, 2) [m] when the caller packed them already (`_stepped_xy`).
    """
    if not ids or not poses:
        return [], rows[:0]
    if own is None:
        own = _stepped_xy(poses)
    k = near_rows(rows, own, reach)  # the rows with a robot in range, ascending (one compiled call)
    if len(k) == 0:
        return [], rows[:0]
    if len(k) == len(ids):
        return ids, rows
    return [ids[i] for i in k.tolist()], rows[k]


def _stepped_xy(poses: dict[str, Any]) -> np.ndarray:
    """The positions (N, 2) [m, world] of ``poses`` (id -> ``[x, y, yaw, vx, vy]``), contiguous float64."""
    return np.ascontiguousarray(rows_array(poses.values(), 5)[:, :2])


class _Packed:
    """One tick's ``poses`` packed once and kept: `rows` (N, 5) for the controller's step, and (the call)
    `_stepped_xy`'s positions for the peers' look (`service.node_peers.NearPeers`) and the exact search
    (`_near`); one pack of a worker's poses costs 0.1-0.15 ms at 330 robots (docs/sharding.md "A live
    worker's CPU by part"), and the step packed them a second time (docs/sharding.md, scale4)."""

    __slots__ = ("full", "poses", "xy")

    def __init__(self, poses: dict[str, Any]) -> None:
        self.poses, self.full, self.xy = poses, None, None

    def rows(self) -> np.ndarray:
        """``rows_array(poses.values(), 5)``, of the poses at the first call (the dict may grow after)."""
        if self.full is None:
            self.full = rows_array(self.poses.values(), 5)
        return self.full

    def __call__(self) -> np.ndarray:
        if self.xy is None:
            self.xy = np.ascontiguousarray(self.rows()[:, :2])  # = _stepped_xy(poses)
        return self.xy


def _resting(rest: list[RobotEntry], now: float, horizon_s: float, poses: dict[str, Any], reach: float,
             vmax: float, fresh_after: float, own: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
    """Own robots not stepped at this sub-tick (`TickMixin._control`) as the peers rows the controller takes
    (ids, ``[x, y, vx, vy, radius]``, world frame, m, m/s): those within ``reach`` [m] of a robot in
    ``poses`` (the stepped ones; ``own``: their positions (N, 2) when packed already), each pose advanced at
    its velocity by its age since receipt (``now`` - its receive time, monotonic [s]) plus ``horizon_s`` [s],
    as other workers' robots are (`service.node_peers.aged`).

    A pre-filter for the caller's exact search on the aged rows (`_near` at ``reach``): the search runs on
    the received positions alone, ``reach`` grown by how far ``vmax`` [m/s] goes in the oldest age a fresh
    pose can have (received after ``fresh_after``, monotonic [s]); only the robots it finds are packed and
    aged. On the scale bench's lattice (4 m apart, reach 3.4 m) it finds none at most sub-ticks, so a
    sub-tick pays one pack of the resting robots' positions and one compiled search.
    """
    xy = rows_array([r.pose for r in rest], 5)[:, :2]  # [x, y, yaw, vx, vy]: one pack, positions only
    grow = vmax * max(now - fresh_after + horizon_s, 0.0)
    near, _ = _near(poses, rest, xy, reach + grow, own)
    if not near:
        return [], np.zeros((0, 5))
    pose = rows_array([r.pose for r in near], 5)
    rows = np.empty((len(near), 5))
    rows[:, 0:2], rows[:, 2:4] = pose[:, 0:2], pose[:, 3:5]
    rows[:, 4] = np.fromiter((r.radius for r in near), np.float64, len(near))
    age = now - np.fromiter((r.pose_rx for r in near), np.float64, len(near)) + horizon_s
    return [r.id for r in near], aged(rows, age)


def command_payload(t: float, c: list[float], seq: int, pose_t: float | None, state: str | None,
                    worker: str | None) -> bytes:
    """The bytes of one `clients.protocol.Command`: exactly ``wire.encode_command(t, *c[:4], seq, pose_t,
    state, worker, *c[4:6])`` (the test compares them), built with msgspec's encoder in one pass.

    ``c`` is ``[vx, vy, v, w]`` [m/s, rad/s] or ``[vx, vy, v, w, hold_s, brake]`` [s, m/s^2] as Python
    floats, ``t`` [s] a Python float. A ``pose_t`` that is None or not finite is left out, so is a horizon
    without a ``pose_t`` or with a part not finite or negative; a velocity that is not finite goes the
    checked way (`clients.protocol.encode_command` raises `ProtocolError` ``not_finite``). The checked way
    costs 3.5 us a command against 1.6 here (500 commands a tick, docs/sharding.md "Where a worker's time
    goes").
    """
    vx, vy, v, w = c[0], c[1], c[2], c[3]
    if not isfinite(t + vx + vy + v + w):
        return wire.encode_command(t, vx, vy, v, w, seq, pose_t, state, worker, *c[4:6])
    pt = None if pose_t is None else float(pose_t)
    hold = brake = None
    if pt is None or not isfinite(pt):
        pt = None
    elif len(c) > 4:
        hold, brake = c[4], c[5]
        if not (isfinite(hold + brake) and hold >= 0.0 and brake >= 0.0):
            hold = brake = None
    return _encode(wire.Command(t, vx, vy, v, w, seq, pt, state, worker, hold, brake))


class TickMixin:
    """The tick loop, control and publishing of `service.node.ControllerNode` (see the module)."""

    def _tick_loop(self) -> None:
        control = 1.0 / float(self.options.rate_hz)  # the control period: the control law's dt
        # with sub-period ticks the loop runs K times a control period (`_control`: each robot stepped at the
        # first sub-tick after its pose, at most once a control period on average)
        period = control / self._subticks
        # ticks on wall-clock multiples of the period: the workers of a host (or of NTP-synced hosts) tick in
        # phase, so a fleet that times its poses just before a tick is early for every worker that owns
        # some of its robots (drift-free on the monotonic clock from there)
        t0 = time.monotonic() + (-time.time()) % period
        k = 0
        m = self._metrics
        beat = self._watchdog.beat if self._watchdog is not None else (lambda: None)
        # the tick thread's own CPU [s] per tick beside `stats.tick_log` (start, CPU): a tick long on the
        # wall clock but short in CPU waited for a core or the interpreter (bench/scale.py, docs/sharding.md)
        cpu_log = self.tick_cpu_log = collections.deque(maxlen=self.stats.tick_log.maxlen)
        # and when its per-robot commands went out: (start, first put, last put) [s, monotonic], where a
        # pose's latency goes (bench/scale.py "where the time went", docs/sharding.md)
        self.send_log = collections.deque(maxlen=self.stats.tick_log.maxlen)
        # and the age of the poses it stepped since their receipt (the wait in the node, for a pose new at the
        # tick): (start, mean, max [s], poses) per tick and map that stepped any (docs/sharding.md "Sub-period
        # ticks": sub-ticks shorten it from up to a period to up to a sub-period)
        self.wait_log = collections.deque(maxlen=self.stats.tick_log.maxlen)
        cpu = time.thread_time
        while not self._stop.is_set():
            target = t0 + k * period
            now = time.monotonic()
            if now < target:
                # a plain sleep, in steps of at most `TICK_SLEEP_STEP_S` (a stop is seen within one):
                # ~44 us of the thread's CPU at 40 ms against ~76 us for ``Event.wait``, which makes and
                # takes a lock each time; once a tick, every tick of every worker (docs/sharding.md scale6)
                while now < target and not self._stop.is_set():
                    time.sleep(min(target - now, TICK_SLEEP_STEP_S))
                    now = time.monotonic()
                if self._stop.is_set():
                    break
            late = now - target
            last = self._last_tick_start
            self._last_tick_start = now
            if now - last > self.suspend_after_s:  # stopped for about a lease: maybe replaced meanwhile
                self._suspend(now - last)
            skipped = 0
            if late >= period:  # skip the ticks we can no longer run on time
                skipped = int(late // period)
                k += skipped
                self.stats.missed += skipped
                m.missed.inc(skipped)
                target = t0 + k * period
                late = now - target
            m.lateness.observe(late)
            beat()
            self._in_tick = True
            c0 = cpu()
            try:
                self._tick(now, control, time.time() - (time.monotonic() - target))
            except Exception as exc:  # the loop never stops
                self.stats.tick_errors += 1
                m.errors.inc()
                self._warn("tick", f"controller tick failed: {exc!r}")
                log.debug("tick failure", exc_info=True)
            c1 = cpu()
            end = time.monotonic()  # before the intake thread is woken (it takes the interpreter at once)
            self._in_tick = False
            beat()
            dur = end - now
            self.stats.ticks += 1
            self.stats.last_tick_s = dur
            self.stats.max_tick_s = max(self.stats.max_tick_s, dur)
            m.ticks.inc()
            m.tick.observe(dur)
            overrun = end > target + period
            if overrun:
                self.stats.overruns += 1
                self.stats.missed += 1
                m.missed.inc()
            self.stats.tick_log.append((now, dur, late, skipped, overrun))
            cpu_log.append((now, c1 - c0))
            k += 1
            self._next_tick_at = t0 + k * period  # the intake thread wakes a few times before it

    def _tick(self, now: float, dt: float, t_tick: float) -> None:
        """One tick started at ``now`` (monotonic s); ``t_tick`` is its scheduled start on the wall clock."""
        hook = self.tick_hook
        if hook is not None:
            hook()
        inbox, ignored = self._take_inbox()
        goals = self._goals.take(self.options.goal_budget)
        for kind in KINDS:
            n = len(goals) if kind == "goal" else len(inbox[kind]) + (ignored if kind == "pose" else 0)
            if n:
                self.stats.received[kind] += n
                self._metrics.received.labels(kind).inc(n)
        if self._shard.version != self._shard_version:
            self._deal(now)
        self._ingest_goals(goals, now)
        self._promotions = MAX_NEW_ROBOTS_PER_TICK
        self._ingest_poses(inbox["pose"], inbox["poses"])
        self._ingest_tracks(inbox["tracks"], now)
        self._ingest_peers(inbox["peers"], now)
        self._apply_plans()
        self._sweep(now)
        sh = self._shard
        if sh.active and not sh.suspended:  # without its token (stalled) or suspended: no command
            self._control(now, dt, t_tick)

    @property
    def _subticks(self) -> int:
        """Sub-period ticks per control period (`NodeOptions.subticks`; 1: one tick a period)."""
        return int(getattr(self.options, "subticks", 1))

    def _control(self, now: float, dt: float, t_wall: float) -> None:
        o = self.options
        robots = self._robots
        # sub-period ticks: only robots with a new pose, each at most once a control period (`_due`); the
        # others of the map are obstacles with their latest poses (`_resting`), as other workers' robots are
        sub = self._subticks > 1
        tracks = self._merged_tracks()
        zero = [0.0, 0.0, 0.0, 0.0]
        planning, stale, failed, navigating = (RobotState.PLANNING, RobotState.STALE, RobotState.FAILED,
                                               RobotState.NAVIGATING)
        fresh_after = now - o.pose_timeout_s
        out: dict[str, tuple[list[float], str]] = {}
        delay = self._delivery_s() if o.predict_poses else 0.0
        others: list[Any] = []  # other workers' robots and own robots not stepped: built at the first map
        traffic = self.traffic
        to_traffic = []  # (map, control, poses, step result): handed to the coordinator once commands are out
        if traffic.enabled:
            apply_traffic(self, traffic.take())
        # robots with a plan pending or a failed goal, in order: the controller does not step them (obstacles
        # for the others, zero commands below); one pass here instead of two over every robot. Only the
        # step's results change states before the end, and a robot they change is commanded by them.
        held = {rid: r for rid, r in robots.items() if r.state == planning or r.state == failed}
        tol = STEP_TOLERANCE * dt
        for mid, mc in self._maps.items():
            poses = {}
            rxs = []  # the stepped poses' receive times, in their order (the wait log and the ages)
            rest: list[RobotEntry] = []  # sub-ticks: own robots with a fresh pose not stepped at this one
            for rid in mc.robots:
                r = robots[rid]
                pose = r.pose
                if pose is None or r.state == planning:  # a new goal's plan is pending: zeros below
                    continue
                rx = r.pose_rx
                if rx < fresh_after:  # stale: zero commands until forgotten (_sweep)
                    r.state = stale
                    if sub:  # at the control rate (no new pose to answer)
                        if now < r.step_tat - tol:
                            continue
                        r.step_tat = max(r.step_tat, now) + dt
                    out[rid] = (zero, stale)
                    continue
                if sub and not self._due(r, now, dt):
                    rest.append(r)
                    continue
                poses[rid] = pose
                rxs.append(rx)
            if not poses:
                continue
            if sub:
                for rid in poses:
                    r = robots[rid]
                    r.stepped_rx = r.pose_rx
                    r.step_tat = max(r.step_tat, now) + dt
            rx = np.array(rxs, np.float64)
            wait_log = getattr(self, "wait_log", None)
            if wait_log is not None:
                w = now - rx
                wait_log.append((now, float(w.mean()), float(w.max()), len(w)))
            # the wall rule budgets each command's time in force from its pose (docs/safety.md)
            ages = self._pose_ages(poses, now, rx)
            if o.predict_poses:  # latency compensation (planning.control.latency, docs/safety.md)
                self._predict(poses, now)  # the poses are advanced to when the commands act: no age
            if not others:  # own robots not stepped (plan pending, failed) stay obstacles, as other workers'
                # robots are
                others[:] = [waiting_rows(held, fresh_after, (planning, failed), now,
                                          delay if o.predict_poses else None)]
            w_ids, w_rows = others[0].get(mid, ((), None))
            reach = 2.0 * mc.vmax * self._params.safety_tau_robots + 2.0 * mc.rmax + PEER_MARGIN_M
            # peers that may be near, aged as own robots are (service.node_peers.NearPeers); at sub-ticks near
            # any robot of the map with a fresh pose, stepped or resting, a set that changes only when one
            # goes stale or fresh (the stepped ones change every sub-tick: each would look over every row
            # again); `_near` below keeps those near the stepped ones, in the same order
            fresh_poses = poses if not rest else {**{r.id: r.pose for r in rest}, **poses}
            packed = _Packed(poses)  # the stepped positions, packed once when a search needs them
            peer_ids, peer_rows = self._near_peers.rows(mid, self._peers, robots, now, delay, fresh_poses,
                                                        reach, mc.vmax, o.predict_poses,
                                                        packed if not rest else None)
            if rest:  # sub-ticks: the map's robots not stepped now are obstacles too
                r_ids, r_rows = _resting(rest, now, delay if o.predict_poses else 0.0, poses, reach, mc.vmax,
                                         fresh_after, packed())
                if r_ids:
                    w_ids, w_rows = (r_ids, r_rows) if not w_ids else ([*w_ids, *r_ids],
                                                                      np.concatenate([w_rows, r_rows]))
            own_ids = list(poses)  # the controller's rows for them come first, the obstacles' after
            step_rows = packed.rows()  # packed before the obstacles join the dict: the step's own rows
            if peer_ids or mc.peers or w_ids:
                ids, rows = (peer_ids, peer_rows) if not w_ids else (
                    [*peer_ids, *w_ids], np.concatenate([peer_rows, w_rows]))
                near_ids, near_rows = _near(poses, ids, rows, reach, packed() if ids else None)
                poses.update(mc.sync_peers(near_ids, near_rows, o.max_speed))
                pp = mc.peer_poses  # their rows as the dict's values, packed (None: not in step with it)
                step_rows = None if pp is None else np.concatenate([step_rows, pp]) if len(pp) else step_rows
            if step_rows is not None and len(step_rows) != len(poses):
                step_rows = None  # the controller packs the dict itself
            try:
                res = mc.step(now, poses, tracks, dt, None if o.predict_poses else ages, rows=step_rows)
            except LodestarError as exc:  # e.g. a robot the controller refuses: fail it, keep the others
                self._warn("step", f"controller step on map {mid}: {exc.detail}")
                self.stats.tick_errors += 1
                continue
            for rid in res.replan:  # the controller replanned around a blockage: viewers get the new path
                wp = mc.ctrl.path(rid)
                length = float(np.hypot(*np.diff(wp, axis=0).T).sum()) if len(wp) > 1 else 0.0
                self._put(wire.path_key(rid),
                              wire.PathMsg(t_wall, mid, tuple(map(tuple, wp.tolist())), length).encode())
            # commands for this worker's robots only: the obstacles' rows (other workers', resting) are cut
            # before the horizons and the lists, when they come after them (they do from the built-in
            # controller; a plugin's result in another order goes the whole way)
            m = len(own_ids) if res.ids[:len(own_ids)] == own_ids else len(res.ids)
            cmds = np.concatenate([np.asarray(res.cmd_xy, dtype=np.float64).reshape(-1, 2)[:m],
                                   np.asarray(res.cmd_vw, dtype=np.float64).reshape(-1, 2)[:m],
                                   *self._horizons(mc, res.ids[:m], ages, dt)], axis=1).tolist()
            known = _STATE_SET
            if traffic.enabled:  # every fresh robot of the map (sub-ticks: the resting ones too)
                to_traffic.append((mid, mc, fresh_poses, res, tracks))
            for rid, c, st in zip(res.ids[:m], cmds, res.state[:m], strict=True):
                if rid[0] == "~":  # another worker's robot
                    continue
                if st not in known:  # a state the wire does not know yet
                    st = navigating
                if traffic.enabled:
                    st = traffic_state(traffic, rid, st)
                robots[rid].state = st
                out[rid] = (c, st)
        # robots waiting for their plan, or failed, get a zero command while they send poses
        for rid, r in held.items():
            if r.pose is not None and (r.state == planning or r.state == failed) and rid not in out:
                if sub:  # one per pose (a stale one's at the control rate)
                    if r.pose_rx >= fresh_after and not self._due(r, now, dt):
                        continue
                    if r.pose_rx < fresh_after and now < r.step_tat - STEP_TOLERANCE * dt:
                        continue
                    r.stepped_rx = r.pose_rx
                    r.step_tat = max(r.step_tat, now) + dt
                out[rid] = (zero, stale if r.pose_rx < fresh_after else r.state)
        if self._handback_until:
            self._hold_handback(out, now)
        self._send_commands(out, t_wall, now)
        # every 0.1 s (`dt / K`: the ticks are sub-ticks apart)
        if self._shard.others() and peers_due(now, self._peers_at, dt / self._subticks, self._dealt_at):
            self._peers_at = now
            self._publish_peers(t_wall, fresh_after)
        # only now the positions go to the coordination thread: woken earlier, it took the interpreter from
        # the tick thread during the commands' puts (the traffic leader's thread: 2.6-12 ms of CPU a tick
        # at 500-1000 robots); its answer is applied at a later tick's start either way
        for mid, mc, poses, res, trk in to_traffic:
            submit_positions(traffic, mid, mc, now, poses, res, trk)
        if now - self._gauges_at >= 1.0:
            self._gauges_at = now
            self._update_gauges()

    @staticmethod
    def _due(r: RobotEntry, now: float, dt: float) -> bool:
        """With sub-period ticks: is robot ``r`` stepped at the sub-tick starting ``now`` [monotonic s]?

        When its pose is new since its last command, and its step conforms to one step per control period
        ``dt`` [s]: the generic cell rate algorithm's virtual scheduling (ITU-T Rec. I.371; ATM Forum
        Traffic Management 4.0, 1996), theoretical time ``step_tat``, tolerance `STEP_TOLERANCE` periods. A
        robot publishing at the control rate at any phase is stepped at the first sub-tick after each pose
        (its steps' spacing varies by at most a sub-period around ``dt``); one publishing faster gets one
        command per period in the long run, and two no closer than 0.4 period.
        """
        return r.pose_rx > r.stepped_rx and now >= r.step_tat - STEP_TOLERANCE * dt

    def _horizons(self, mc: Any, ids: Any, ages: dict[str, float], dt: float) -> list[np.ndarray]:
        """Columns ``[hold_s, brake]`` (N, 1) each, for `Command`: how long after its pose each command is
        safe unchanged and the braking counted on after (`planning.safety.command_horizon`, from the ages
        the wall rule used; with ``predict_poses`` the rule saw age 0, so it brakes at the full rate); none
        without the built-in controller's safety layer (a plugin's commands were bounded by no such rule)."""
        if not (self._params.safety and mc.takes_age):
            return []
        age = np.fromiter(map(ages.get, ids, repeat(0.0)), np.float64, len(ids))
        hold, brake = command_horizon(dt, self._params.max_accel, age)
        if self.options.predict_poses:
            brake = np.full_like(age, float(command_horizon(dt, self._params.max_accel)[1]))
        return [hold[:, None], brake[:, None]]

    def _delivery_s(self) -> float:
        """Expected time [s] from this tick's start until its commands act: the previous tick's duration
        (the compute before they go out, at most a period) plus ``command_delay_s`` (the hop to the robot
        and its wait for its next control cycle)."""
        o = self.options
        return min(float(self.stats.last_tick_s), 1.0 / o.rate_hz) + o.command_delay_s

    def _pose_ages(self, poses: dict[str, Any], now: float, rx: np.ndarray | None = None) -> dict[str, float]:
        """Per robot in ``poses``: how long before its command acts its pose was received [s] (``now`` - the
        receive time, monotonic, plus `_delivery_s`): `planning.control.batch.RobotBatch.pose_age`. ``rx``:
        the receive times of ``poses`` in order (float64), when the caller has them (one subtraction in
        numpy, the same doubles as per robot)."""
        late = now + self._delivery_s()
        if rx is not None and len(rx) == len(poses):
            return dict(zip(poses, (late - rx).tolist(), strict=True))
        robots = self._robots
        return {rid: late - robots[rid].pose_rx for rid in poses}

    def _predict(self, poses: dict[str, Any], now: float) -> None:
        """Each pose in ``poses`` advanced to when this tick's command acts (`planning.control.latency`).

        Horizon per robot: the pose's age since receipt (``now`` - its receive time, monotonic s), plus the
        previous tick's duration (the compute before the commands go out), plus ``command_delay_s`` (the hop
        to the robot and its wait for its next control cycle). The received poses are not changed.
        """
        ids = list(poses)
        robots = self._robots
        rows = np.asarray([poses[i] for i in ids], dtype=np.float64).reshape(-1, 5)
        age = now - np.asarray([robots[i].pose_rx for i in ids], dtype=np.float64)
        delay = self._delivery_s()
        pred = predict_poses(rows, age, delay)
        h = np.clip(age + delay, 0.0, None)
        self.stats.prediction_max_s = max(self.stats.prediction_max_s, float(h.max()))
        self.stats.prediction_sum_s += float(h.sum())
        self.stats.predictions += len(ids)
        for i, row in zip(ids, pred.tolist(), strict=True):
            poses[i] = row

    def _merged_tracks(self) -> Any:
        """Every source's tracks, as one `planning.controller.Tracks`."""
        from planning.controller import Tracks

        if not self._tracks:
            return Tracks.empty()
        rows = np.concatenate([a for a, _, _ in self._tracks.values()])
        ids = [i for _, ii, _ in self._tracks.values() for i in ii]
        return Tracks(rows[:, 0:2], rows[:, 2:4], rows[:, 4], ids)

    def _ingest_peers(self, items: dict[str, Any], now: float) -> None:
        """Other workers' robots from their last ``lodestar/peers/{worker}`` message (expire like tracks)."""
        for key, (data, rx) in items.items():
            got = self._decoded("peers", key, data)
            if got is None:
                continue
            worker, (_, ids, rows) = got
            if worker != self.node_id:
                self._peers[worker] = (ids, rows, rx)
        ttl = self.options.track_ttl_s
        for w in [w for w, (_, _, rx) in self._peers.items() if now - rx > ttl]:
            del self._peers[w]

    def _hold_handback(self, out: dict[str, tuple[list[float], str]], now: float) -> None:
        """After a suspension, withhold commands for robots another worker may still be commanding.

        A worker woken from a hang (`_resume`) may get back robots that a survivor took over meanwhile; the
        survivor gives them up only at its next tick after it has heard the woken worker's token. So until
        every other live worker's ``lodestar/peers`` message received after the resume no longer lists a
        robot, that robot gets no command from this worker (for at most lease + 0.5 s, after which a
        silent worker counts as gone). The survivor never waits: only the worker that woke up yields, so
        the two never wait for each other.
        """
        if now >= self._handback_until:
            self._handback_until = 0.0
            return
        since = self._handback_since
        claimed: set[str] = set()
        pending = False
        for w in self._shard.others():
            got = self._peers.get(w)
            if got is None or got[2] < since:  # no word from w since the resume: it may hold any robot
                pending = True
                break
            claimed.update(got[0])
        if pending:
            held = list(out)
        else:
            held = [rid for rid in out if rid in claimed]
            if not held:
                self._handback_until = 0.0  # every survivor has let go: back to normal
        for rid in held:
            del out[rid]
        self.stats.handback_held += len(held)

    def _peer_robots(self, now: float | None = None, delay_s: float = 0.0) -> tuple[list[str], np.ndarray]:
        """Other workers' robots (ids, rows ``[x, y, vx, vy, radius]``), but those this worker owns now,
        advanced to ``now`` (monotonic [s]; None: the present) + ``delay_s``: `service.node_peers.others_rows`
        (the messages come every 0.1 s, `peers_due`)."""
        return others_rows(self._peers, self._robots, time.monotonic() if now is None else now, delay_s)

    def _publish_peers(self, t_wall: float, fresh_after: float) -> None:
        """This worker's robots on ``lodestar/peers/{worker}`` (binary, `service.sharding.encode_peers`),
        each position advanced to the moment of publishing (`service.node_peers.own_rows`); one message per
        tick while another worker of the group is alive."""
        ids, rows = own_rows(self._robots, fresh_after, time.monotonic())
        self._publish(self._fleet_pubs, self._peers_key, encode_peers(t_wall, ids, rows))

    def _send_commands(self, out: dict[str, tuple[list[float], str]], t_wall: float, now: float) -> None:
        robots = self._robots
        fleets = self._fleets
        batches: dict[str, list[str]] = {}
        status_due = now - self.options.status_period_s
        encode = command_payload
        worker = self.node_id
        t_wall = float(t_wall)
        due = []  # statuses go after every command is out: they are not what a robot waits for
        command = wire.Command
        t_first = time.monotonic()
        for rid, (c, st) in out.items():
            r = robots[rid]
            if r.fleet is not None and fleets.get(r.fleet, "per_robot") != "per_robot":
                batches.setdefault(r.fleet, []).append(rid)
                continue
            r.seq = seq = r.seq + 1
            pt = r.pose_t
            try:  # c[4:6]: the command's validity horizon (hold_s, brake), when the safety layer bounded it
                # the common case inline (a horizon, a float pose_t, every number finite: the sum is finite
                # only then), the same Command `command_payload` builds there; anything else goes its way
                if (len(c) == 6 and type(pt) is float and c[4] >= 0.0 and c[5] >= 0.0
                        and isfinite(t_wall + c[0] + c[1] + c[2] + c[3] + pt + c[4] + c[5])):
                    r.publisher.put(_encode(command(t_wall, c[0], c[1], c[2], c[3], seq, pt, st, worker,
                                                    c[4], c[5])))
                else:
                    r.publisher.put(encode(t_wall, c, seq, pt, st, worker))
            except Exception as exc:
                self._warn("publish", f"publishing a command failed: {exc}")
            if st != r.status_state or r.status_at < status_due:
                due.append(r)
        send_log = getattr(self, "send_log", None)
        if send_log is not None:
            send_log.append((now, t_first, time.monotonic()))
        for r in due:
            self._publish_status(r, now)
        n_out = len(out)
        for fleet, rids in batches.items():
            seq = self._fleet_seq[fleet] = self._fleet_seq.get(fleet, 0) + 1
            # rows [vx, vy, v, w, hold_s, brake]: each command's validity horizon as on per-robot commands,
            # NaN where the safety layer did not bound it (zero commands, a plugin's map: 4 columns)
            rows = [out[rid][0] for rid in rids]
            widths = set(map(len, rows))
            if len(widths) > 1:  # rows of both widths
                rows = [c if len(c) > 4 else [*c, np.nan, np.nan] for c in rows]
            w = max(widths)  # (N, 6), or (N, 4) without any horizon; fromiter: ~1.3x np.array
            m = np.fromiter(itertools.chain.from_iterable(rows), np.float64, len(rows) * w).reshape(-1, w)
            horizon = m.shape[1] > 4
            payload = wire.encode_batched_commands(
                t_wall, seq, rids, m[:, :4], [robots[rid].pose_t for rid in rids],
                [out[rid][1] for rid in rids], binary=fleets[fleet] == "batched-binary",
                hold_s=m[:, 4] if horizon else None, brake=m[:, 5] if horizon else None)
            # the worker id rides in the Zenoh attachment (the batch format is unchanged): docs/sharding.md
            self._publish(self._fleet_pubs, wire.cmds_key(fleet), payload, self._worker_attachment)
            for rid in rids:
                r = robots[rid]
                if r.state != r.status_state or r.status_at < status_due:
                    self._publish_status(r, now)
        self.stats.commands += n_out
        self._metrics.commands.inc(n_out)

    def _publish_status(self, r: RobotEntry, now: float, *, force: bool = False) -> None:
        if r.state == RobotState.PLANNING:
            return  # the status follows the plan's outcome
        period = self.options.status_period_s
        if not force and r.state == r.status_state and now - r.status_at < period:
            return
        r.status_state = r.state
        r.status_at = now
        dist = None
        if r.pose is not None:
            dist = float(math.hypot(r.goal.x - r.pose[0], r.goal.y - r.pose[1]))
        state = r.state if r.state in wire.STATES else RobotState.NAVIGATING
        waiting_for = self.traffic.waiting_for(r.id)[1] if state == RobotState.WAITING else None
        msg = wire.Status(time.time(), state, r.code, r.detail, r.goal.goal_id, dist, waiting_for)
        pub = r.status_pub
        if pub is None:  # not served yet (no pose): a one-off put
            self._put(wire.status_key(r.id), msg.encode())
            return
        try:
            pub.put(msg.encode())
        except Exception as exc:
            self._warn("publish", f"publishing a status failed: {exc}")

    def _put(self, key: str, payload: bytes) -> None:
        """One message on ``key`` without a declared publisher (paths and statuses: rare per key)."""
        s = self._session
        if s is None:
            return
        try:
            s.put(key, payload)
        except Exception as exc:
            self._warn("publish", f"publishing on {key} failed: {exc}")

    def _publish(self, cache: dict[str, Any], key: str, payload: bytes,
                 attachment: bytes | None = None) -> None:
        s = self._session
        if s is None:
            return
        pub = cache.get(key)
        try:
            if pub is None:
                pub = cache[key] = s.declare_publisher(key)
            pub.put(payload, attachment=attachment)
        except Exception as exc:
            self._warn("publish", f"publishing on {key} failed: {exc}")

    def _declare_robot(self, r: RobotEntry) -> None:
        s = self._session
        if s is None:
            return
        r.publisher = s.declare_publisher(wire.cmd_key(r.id))
        r.status_pub = s.declare_publisher(wire.status_key(r.id))  # a status a second: 4x cheaper declared
        r.token = s.liveliness().declare_token(wire.alive_robot_key(r.id))

    def _update_gauges(self) -> None:
        counts: dict[str, int] = {}
        for r in self._robots.values():
            counts[r.state] = counts.get(r.state, 0) + 1
        for st in RobotState:  # every state, idle and waiting included
            self._metrics.robots.labels(st).set(counts.get(st, 0))
        self._metrics.plan_queue.set(len(self._plans_out))
        self._metrics.goal_backlog.set(len(self._goals))

