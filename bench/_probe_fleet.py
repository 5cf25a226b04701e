"""A measuring fleet for sharded-controller tests and benchmarks: who commanded each robot, and when.

`ProbeFleet` drives N holonomic disc robots in one Zenoh client session at a fixed rate: each robot
publishes its pose on ``lodestar/pose/{robot}``, follows only commands from the worker that owns it under
the live membership (``lodestar/alive/controller/[{group}/]*`` watched with history, `clients.ownership`:
the rule the workers use), re-sends its goal whenever the membership changes, and stops when it has no
fresh command (holding its last one until its validity horizon, ``pose_t + hold_s``, or
`clients.command_filter.STALE_HOLD_S` after its arrival for a command without one, then braking on its own:
`clients.command_filter.command_hold`, `clients.command_filter.stale_scale`). Every command *heard* is
recorded (arrival on the fleet's monotonic clock [s], worker id), so the figures do not depend on the filter:

- ``first_command_s``: goal sent to first followed command [s];
- ``max_cmd_gap_s``: longest gap between followed commands after the first, until the robot arrived [s];
- ``workers``: the workers whose commands the robot followed;
- ``dual_s``: longest time two workers' command streams for one robot overlapped [s] (a stream is a
  worker's commands for the robot without a gap over 0.5 s): a clean handover has none, one stray tick of
  the old owner after the new one started is about one period;
- collisions: robot pairs whose discs overlapped (centre distance below the sum of radii), counted once
  per contact episode, and robots whose disc overlaps a blocked cell of the map (exact, as `clients.fleet`).

The fleet runs in a thread of the caller (callbacks only store; the loop does the rest). Positions are
integrated with `planning.kinematics.integrate`; the robot takes a command as its velocity.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from clients import ownership
from clients import protocol as wire
from clients.command_filter import command_hold, stale_scale
from clients.zenoh_config import make_config
from planning.kinematics import integrate
from service.sharding import parse_alive_key, watch_key

__all__ = ["ProbeFleet", "ProbeResult", "RobotRecord", "lane_routes"]

STREAM_GAP_S = 0.5


@dataclass
class RobotRecord:
    """What one robot heard and did (times on the fleet's monotonic clock [s])."""

    id: str
    heard: list[tuple[float, str | None]] = field(default_factory=list)  # (arrival, worker) every command
    followed: list[float] = field(default_factory=list)                  # arrivals of followed commands
    workers: list[str] = field(default_factory=list)                     # followed, first-seen order
    current: str | None = None                                           # the worker followed last
    goal_sent_at: float = math.nan
    reached_at: float = math.nan
    failed: str | None = None

    def first_command_s(self) -> float:
        return self.followed[0] - self.goal_sent_at if self.followed else math.nan

    def max_cmd_gap_s(self) -> float:
        end = self.reached_at if math.isfinite(self.reached_at) else math.inf
        f = [t for t in self.followed if t <= end]
        return float(np.diff(f).max()) if len(f) > 1 else math.nan

    def dual_s(self) -> float:
        """Longest overlap [s] of two workers' command streams (0 if never two at once)."""
        streams: list[tuple[str | None, float, float]] = []
        last: dict[str | None, int] = {}
        for at, w in self.heard:
            k = last.get(w)
            if k is not None and at - streams[k][2] <= STREAM_GAP_S:
                streams[k] = (w, streams[k][1], at)
            else:
                last[w] = len(streams)
                streams.append((w, at, at))
        best = 0.0
        for i, (wa, a0, a1) in enumerate(streams):
            for wb, b0, b1 in streams[i + 1:]:
                if wb != wa:
                    best = max(best, min(a1, b1) - max(a0, b0))
        return best


@dataclass
class ProbeResult:
    """A fleet run: per-robot records, collisions, and the fleet's own timeline."""

    robots: dict[str, RobotRecord]
    robot_collisions: int
    wall_collisions: int
    duration_s: float
    events: list[tuple[float, str]]
    rate_hz: float

    @property
    def arrived(self) -> int:
        return sum(math.isfinite(r.reached_at) for r in self.robots.values())

    def gaps_after(self, t: float, robots: Sequence[str] | None = None, until: float = math.inf) -> float:
        """Longest gap between followed commands that ends at or after ``t`` and at or before ``until``
        (fleet clock [s]; a gap that spans ``until`` belongs to what happened then)."""
        best = 0.0
        for rid in robots if robots is not None else self.robots:
            r = self.robots[rid]
            end = r.reached_at if math.isfinite(r.reached_at) else math.inf
            f = [x for x in r.followed if x <= end]
            for a, b in zip(f, f[1:], strict=False):
                if t <= b <= until:
                    best = max(best, b - a)
        return best

    def summary(self) -> dict[str, Any]:
        rs = list(self.robots.values())
        gaps = [r.max_cmd_gap_s() for r in rs if math.isfinite(r.max_cmd_gap_s())]
        firsts = [r.first_command_s() for r in rs if math.isfinite(r.first_command_s())]
        duals = [r.dual_s() for r in rs]
        period = 1.0 / self.rate_hz
        return {
            "robots": len(rs), "arrived": self.arrived, "robot_collisions": self.robot_collisions,
            "wall_collisions": self.wall_collisions,
            "max_cmd_gap_s": round(max(gaps), 3) if gaps else None,
            "first_command_s_max": round(max(firsts), 3) if firsts else None,
            "max_dual_s": round(max(duals), 3) if duals else 0.0,
            # two workers for more than one tick: an overlap longer than one period (plus jitter)
            "robots_dual_over_one_tick": sum(d > 1.5 * period for d in duals),
            "robots_by_workers": _count(",".join(r.workers) for r in rs),
            "duration_s": round(self.duration_s, 2),
        }


def _count(items: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


def lane_routes(n: int, *, width: float, height: float, spacing: float = 2.0, margin: float = 1.5,
                lane_gap: float = 1.0) -> list[tuple[str, tuple[float, float], tuple[float, float]]]:
    """``n`` robots in east- and westbound lanes ``lane_gap`` apart (alternating), ``spacing`` apart.

    Each robot crosses the map (``width`` x ``height`` m, world frame from the origin): the lanes pass each
    other in opposite directions at ``lane_gap`` - 2 radii of clearance.
    """
    lanes = max(1, int((height - 2 * margin) // lane_gap) + 1)
    per_lane = math.ceil(n / lanes)
    out = []
    for k in range(n):
        lane, slot = k % lanes, k // lanes
        y = margin + lane * lane_gap
        x0 = margin + slot * spacing
        x1 = width - margin - (per_lane - 1 - slot) * spacing
        if lane % 2:
            x0, x1 = width - x0, width - x1
        out.append((f"r{k:03d}", (x0, y), (x1, y)))
    return out


class ProbeFleet:
    """N robots in one session following only their owners (see the module).

    Parameters
    ----------
    endpoint : str
        Zenoh endpoint of the router.
    routes : sequence of (id, start, goal)
        Robots, start and goal in the map's world frame [m].
    grid : OccupancyGrid, optional
        The map, to count robots touching blocked cells.
    rate_hz, radius, max_speed : float
        Pose rate [Hz], robot radius [m], speed limit [m/s] (also sent in the goal).
    group : str
        Workers group whose tokens decide ownership.
    cmd_timeout : float
        A robot has stopped when its last followed command is older than this [s] (it brakes from
        `clients.command_filter.STALE_HOLD_S` on).
    use_horizon : bool
        Follow the commands' validity horizons (default); False: hold every command
        `clients.command_filter.STALE_HOLD_S` after its arrival (the rule before the horizon).
    margin : float
        Added to ``radius`` in the goals (the footprint the controller plans and keeps clear for) [m];
        contacts are judged on ``radius``. The planner inflates centre to centre (a centre may lie just
        over ``radius`` from a blocked cell's *centre*), so a disc can graze a blocked cell by up to half a
        cell: half a cell of margin keeps it off.
    """

    def __init__(self, endpoint: str, routes: Sequence[tuple[str, tuple[float, float], tuple[float, float]]],
                 *, grid: Any = None, rate_hz: float = 20.0, radius: float = 0.2, max_speed: float = 1.0,
                 group: str = "", cmd_timeout: float = 0.5, goal_tol: float = 0.3,
                 lease_s: float = 1.0, margin: float = 0.0, trace: bool = False,
                 use_horizon: bool = True) -> None:
        self.endpoint = endpoint
        self.ids = [r[0] for r in routes]
        self.index = {rid: k for k, rid in enumerate(self.ids)}
        self.pos = np.array([r[1] for r in routes], dtype=float).reshape(-1, 2)
        self.goals = np.array([r[2] for r in routes], dtype=float).reshape(-1, 2)
        self.vel = np.zeros_like(self.pos)
        self.grid = grid
        self.rate_hz, self.radius, self.max_speed = float(rate_hz), float(radius), float(max_speed)
        self.group, self.cmd_timeout, self.goal_tol = group, float(cmd_timeout), float(goal_tol)
        self.lease_s = float(lease_s)
        self.margin = float(margin)
        self.use_horizon = bool(use_horizon)
        self.records = {rid: RobotRecord(rid) for rid in self.ids}
        self._lock = threading.Lock()
        self._cmds: list[tuple[float, str, bytes]] = []
        self._live: set[str] = set()
        self._membership_changed = threading.Event()
        self._stop = threading.Event()
        self.events: list[tuple[float, str]] = []
        self.t0 = math.nan
        #: with ``trace``: one row per step, ``(t, pos, vel, cmd applied, age of the last followed command,
        #: age at its arrival of the pose it answered, its hold left at this step)`` (fleet clock [s],
        #: arrays of N x 2 / N): the ground truth beside a recording of the wire
        self.trace: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                               np.ndarray]] | None = [] if trace else None
        #: followed commands whose horizon had passed on arrival / all followed, and the steps braked on a
        #: passed horizon while no newer command had come (the robot-side rule at work)
        self.horizon_stats = {"late_on_arrival": 0, "followed": 0, "braked_steps": 0, "with_horizon": 0}

    def live_workers(self) -> frozenset[str]:
        with self._lock:
            return frozenset(self._live)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        at = time.monotonic()
        with self._lock:
            self._cmds.append((at, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parsed = parse_alive_key(str(sample.key_expr))
        if parsed is None or parsed[0] != self.group:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._live.discard(parsed[1])
            else:
                self._live.add(parsed[1])
        self.events.append((time.monotonic(), f"{sample.kind}:{parsed[1]}"))
        self._membership_changed.set()

    def stop(self) -> None:
        self._stop.set()

    def run(self, duration: float, *, schedule: Sequence[tuple[float, Callable[[], None]]] = (),
            workers: int = 1, ready_timeout: float = 60.0, linger_s: float = 1.0) -> ProbeResult:
        """Wait for ``workers`` live workers, send the goals, drive until all arrived or ``duration`` s.

        ``schedule``: ``(seconds after the goals, action)`` pairs run on the fleet's thread (e.g. kill a
        worker); their times are recorded in ``events``. The run goes on at least ``linger_s`` after the
        last action, arrived or not (the commands robots at their goal still hear show a handover).
        """
        conf = make_config("client", connect=[self.endpoint],
                           extra={"transport/link/tx/lease": int(1000 * self.lease_s)})
        n = len(self.ids)
        with zenoh.open(conf) as s:
            subs = [s.declare_subscriber(wire.CMD_SUB, self._on_cmd),
                    s.liveliness().declare_subscriber(watch_key(self.group), self._on_alive, history=True)]
            pubs = [s.declare_publisher(wire.pose_key(rid)) for rid in self.ids]
            block = zenoh.CongestionControl.BLOCK
            goal_pubs = [s.declare_publisher(wire.goal_key(rid), congestion_control=block)
                         for rid in self.ids]
            deadline = time.monotonic() + ready_timeout
            while len(self.live_workers()) < workers or not goal_pubs[0].matching_status.matching:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{len(self.live_workers())} of {workers} workers came up")
                time.sleep(0.05)
            goals = [wire.Goal(float(g[0]), float(g[1]), radius=self.radius + self.margin,
                               max_speed=self.max_speed, goal_id=f"g-{rid}").encode()
                     for rid, g in zip(self.ids, self.goals, strict=True)]
            period = 1.0 / self.rate_hz
            pending = sorted(schedule, key=lambda e: e[0])
            last_cmd = np.zeros((n, 2))
            backlog: list[tuple[float, str, bytes]] = []  # commands heard, not yet due (see ``ts`` below)
            last_at = np.full(n, -math.inf)
            hold = np.full(n, math.inf)   # per robot: how long after last_at its command is held [s]
            decel = np.ones(n)            # ... and braked at after that [m/s^2] (`command_hold`)
            pose_age = np.full(n, math.nan)  # age at arrival of the pose the last command answered [s]
            stamp_ts: dict[float, float] = {}  # pose stamp (wall clock) -> its step (fleet clock)
            reached = np.zeros(n, bool)
            in_contact: set[tuple[int, int]] = set()
            wall_touch = np.zeros(n, bool)
            robot_collisions = 0
            send_goals = True
            last_action = -math.inf
            self.t0 = t0 = time.monotonic()
            k = 0
            while not self._stop.is_set() and time.monotonic() - t0 < duration:
                now = time.monotonic()
                if send_goals or self._membership_changed.is_set():
                    self._membership_changed.clear()
                    for j in np.flatnonzero(~reached):
                        goal_pubs[j].put(goals[j])
                        if send_goals:
                            self.records[self.ids[j]].goal_sent_at = now
                    send_goals = False
                while pending and now - t0 >= pending[0][0]:
                    at, action = pending.pop(0)
                    self.events.append((time.monotonic(), f"action@{at:g}"))
                    action()
                    last_action = time.monotonic()
                # this step's time on the robots' clock: a late fleet thread (a starved box) catches up step
                # by step, each step one period of motion, so commands and the stale-command rule go by it:
                # a command counts from the first step at or after its arrival
                ts = t0 + k * period
                with self._lock:
                    backlog.extend(self._cmds)
                    self._cmds = []
                    live = set(self._live)
                cmds = [c for c in backlog if c[0] <= ts]
                backlog = [c for c in backlog if c[0] > ts]
                owners: dict[str, str | None] = {}
                for at, key, payload in cmds:
                    try:
                        rid = wire.robot_from_key(key, wire.CMD_PREFIX)
                        c = wire.Command.decode(payload)
                    except wire.ProtocolError:
                        continue
                    j = self.index.get(rid)
                    if j is None:
                        continue
                    rec = self.records[rid]
                    rec.heard.append((at, c.worker))
                    if c.worker is not None:
                        if rid not in owners:
                            owners[rid] = ownership.owner(rid, live, self.group)
                        if c.worker not in live or owners[rid] != c.worker:
                            continue
                        if c.worker not in rec.workers:
                            rec.workers.append(c.worker)
                        rec.current = c.worker
                    rec.followed.append(at)
                    last_cmd[j] = (c.vx, c.vy)
                    last_at[j] = at
                    # its validity horizon on the robot's clock, from the step that sent the pose it answers
                    sent = stamp_ts.get(c.pose_t, math.nan) if c.pose_t is not None else math.nan
                    use = self.use_horizon and c.hold_s is not None and c.brake is not None
                    h, dcl = command_hold(at, sent, c.hold_s if use else math.nan,
                                          c.brake if use else math.nan)
                    hold[j], decel[j] = float(h), float(dcl)
                    pose_age[j] = at - sent
                    st = self.horizon_stats
                    st["followed"] += 1
                    if c.hold_s is not None and sent == sent:
                        st["with_horizon"] += 1
                        st["late_on_arrival"] += int(h < 0.0)
                    if c.state == "reached" and not reached[j]:
                        reached[j] = True
                        rec.reached_at = at
                    elif c.state == "failed":
                        rec.failed = "failed"
                now = time.monotonic()
                # no fresh command: hold it briefly, then brake, stopped by cmd_timeout (as clients.sim_robot)
                age = ts - last_at
                cmd = last_cmd * stale_scale(np.hypot(*last_cmd.T), age, timeout_s=self.cmd_timeout,
                                             hold_s=hold, decel=decel)[:, None]
                self.horizon_stats["braked_steps"] += int(np.count_nonzero(
                    (age > hold) & (age <= self.cmd_timeout) & (np.hypot(*last_cmd.T) > 0.0)))
                st = integrate(self.pos, np.zeros(n), self.vel, cmd, period, max_speed=self.max_speed)
                self.pos, self.vel = st[0], st[2]
                if self.trace is not None:
                    with np.errstate(invalid="ignore"):  # inf - inf: never commanded
                        left = hold - age
                    self.trace.append((now, self.pos.copy(), self.vel.copy(), cmd.copy(), age,
                                       pose_age.copy(), left))
                # arrival also by distance (the status may say "reached" only a tick later)
                close = np.hypot(*(self.pos - self.goals).T) < self.goal_tol
                for j in np.flatnonzero(close & ~reached & (np.hypot(*self.vel.T) < 0.05)):
                    reached[j] = True
                    self.records[self.ids[j]].reached_at = now
                robot_collisions += self._contacts(in_contact)
                if self.grid is not None:
                    touch = self._touching_walls()
                    for j in np.flatnonzero(touch & ~wall_touch):
                        rec = self.records[self.ids[j]]
                        self.events.append((time.monotonic(), f"wall:{rec.id}({rec.current or '-'}) at "
                                            f"{self.pos[j, 0]:.2f},{self.pos[j, 1]:.2f}"))
                    wall_touch |= touch
                tw = time.time()
                stamp_ts[tw] = ts
                if len(stamp_ts) > 4 * self.rate_hz:  # the last few seconds of stamps are plenty
                    del stamp_ts[next(iter(stamp_ts))]
                for j in range(n):
                    p, v = self.pos[j], self.vel[j]
                    pubs[j].put(wire.encode_pose(tw, p[0], p[1], 0.0, v[0], v[1]))
                if reached.all() and not pending and time.monotonic() - last_action >= linger_s:
                    break
                k += 1
                self._stop.wait(max(0.0, t0 + k * period - time.monotonic()))
            dur = time.monotonic() - t0
            for sub in subs:
                sub.undeclare()
        return ProbeResult(self.records, robot_collisions, int(wall_touch.sum()), dur, self.events,
                           self.rate_hz)

    def _contacts(self, in_contact: set[tuple[int, int]]) -> int:
        """New robot-robot contacts this step (an ongoing contact is counted once)."""
        p = self.pos
        d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        i, j = np.nonzero(np.triu(d < 2 * self.radius - 1e-6, 1))
        now = set(zip(i.tolist(), j.tolist(), strict=True))
        t = time.monotonic()
        for a, b in sorted(now - in_contact):  # when, who, and whose they were (the last worker followed)
            ra, rb = self.records[self.ids[a]], self.records[self.ids[b]]
            self.events.append((t, f"contact:{ra.id}({ra.current or '-'})-{rb.id}({rb.current or '-'})"))
        new = len(now - in_contact)
        in_contact.clear()
        in_contact.update(now)
        return new

    def _touching_walls(self) -> np.ndarray:
        """Robots whose disc overlaps a blocked cell (exact distance to the cell squares, the ground truth of
        `clients.fleet`: `clients.geometry.clearance`)."""
        from clients.geometry import clearance

        return clearance(self.grid, self.pos, max_range=2 * self.radius + 0.2) < self.radius - 1e-6
