"""Simulated robots as real Zenoh clients: many robots in one process, real time.

A `SimFleet` integrates each robot's kinematics at its own rate from the
latest command it heard (holonomic ``(vx, vy)`` or differential-drive
``(v, w)``, with `planning.kinematics.integrate`, the simulator's own motion
model), publishes its pose with velocity, and stops a robot by itself when no
command came for ``cmd_timeout`` seconds (docs/architecture.md section 5, safety rules). A command that
carries its validity horizon (`clients.protocol.Command` ``hold_s``, ``brake``, or a row's of a
`clients.protocol.BatchedCommands`: the controller's safety layer says how long it is safe) is driven
unchanged until ``pose_t + hold_s`` on the fleet's clock, then braked along it
(`clients.command_filter.command_hold`, `clients.command_filter.stale_scale`); one without is held
``stale_hold_s`` after its arrival (default: until ``cmd_timeout``), as before.
Poses go one key per robot (``lodestar/pose/{robot}``) or batched in one
message per tick: one per owning controller worker
(``lodestar/poses/{fleet}/[{group}/]{worker}``, `clients.owner_batches`) while the fleet follows owners and
a worker is alive, else ``lodestar/poses/{fleet}``. Optional Gaussian pose noise
and a fixed publication latency let tests exercise a less ideal robot.

A robot follows only the commands of the controller worker that owns it
(`clients.command_filter.CommandFilter`: the live workers are watched through
their liveliness tokens, the owner is `clients.ownership.owner`, and sequence
numbers are checked per worker), so a stale, forged or replayed command is
ignored even without access control; commands without a worker id (older
controllers) are followed as before.

Subscriber callbacks only queue the payloads per key (the latest few) and
return; all decoding happens in the fleet's own loop (a slow callback stalls
the session).

Examples
--------
Without a network (``session=None``) a fleet only integrates, which is how the
unit tests drive it deterministically:

>>> fleet = SimFleet(None, [SimRobot("r1", 0.0, 0.0, max_speed=0.5)], rate_hz=10.0, cmd_timeout=0.5)
>>> fleet.step(now=0.0)
>>> fleet.apply_command("r1", vx=0.4, vy=0.0, v=0.0, w=0.0, now=0.0)
>>> fleet.step(now=0.1)
>>> round(float(fleet.positions[0, 0]), 3)
0.04
>>> fleet.step(now=0.7)   # 0.6 s without a command: stopped by itself
>>> fleet.velocities.tolist()
[[0.0, 0.0]]
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.command_filter import ALIVE_WATCH, STALE_DECEL, CommandFilter, command_hold_one, stale_scale
from clients.owner_batches import OwnerBatchPublisher
from planning.kinematics import integrate

__all__ = ["PER_ROBOT_KEYS_MAX", "SimFleet", "SimRobot", "robot_keys", "run_fleet_process"]

log = logging.getLogger(__name__)

#: Payloads kept per command key between two ticks (the oldest go first): a forger flooding a robot's
#: key cannot push the owner's command out unless it sends this many in one robot tick.
INBOX_DEPTH = 16
#: Fleets of at most this many robots subscribe to each robot's own keys (``lodestar/cmd/{robot}``), larger
#: ones to the wildcard (``lodestar/cmd/*``): a robot whose access control lets it hear only its own keys
#: (`service.secure`) must not declare the wildcard, which the router would refuse.
PER_ROBOT_KEYS_MAX = 16


def robot_keys(prefix: str, ids: Sequence[str]) -> list[str]:
    """Key expressions to subscribe for ``ids`` under ``prefix``: one per robot, or the wildcard."""
    if len(ids) <= PER_ROBOT_KEYS_MAX:
        return [f"{prefix}/{rid}" for rid in ids]
    return [prefix + "/*"]


@dataclass(frozen=True)
class SimRobot:
    """One simulated robot.

    Attributes
    ----------
    id : str
        Robot id (1..64 of ``[A-Za-z0-9_-]``).
    x, y : float
        Start position, world frame [m].
    yaw : float
        Start heading [rad].
    kinematics : str
        ``"holonomic"`` (takes ``vx, vy``) or ``"diff-drive"`` (takes ``v, w``).
    max_speed : float
        Speed limit [m/s]; commands above it are scaled down (a real base clips too).
    radius : float
        Disc radius [m] (for collision bookkeeping and sent with goals).
    max_turn_rate : float
        Turn-rate limit [rad/s] of a differential-drive robot.
    max_accel : float or None
        Acceleration limit [m/s^2] of the base; None: none (the controller
        already limits its commands' acceleration).
    """

    id: str
    x: float
    y: float
    yaw: float = 0.0
    kinematics: str = "holonomic"
    max_speed: float = 0.5
    radius: float = 0.2
    max_turn_rate: float = 2.0
    max_accel: float | None = None

    def __post_init__(self) -> None:
        P.check_id(self.id)
        if self.kinematics not in P.KINEMATICS:
            raise ValueError(f"robot {self.id}: kinematics must be one of {', '.join(P.KINEMATICS)}, "
                             f"got {self.kinematics!r}")
        for name in ("x", "y", "yaw", "max_speed", "radius", "max_turn_rate"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"robot {self.id}: {name} must be finite")
        if self.max_speed <= 0 or self.radius < 0:
            raise ValueError(f"robot {self.id}: max_speed must be > 0 and radius >= 0")


class _Horizon(NamedTuple):
    """A command's validity horizon as `SimFleet._set_hold` reads it off a `clients.protocol.Command`."""

    pose_t: float
    hold_s: float
    brake: float


class _RateLimitedLog:
    """Log a dropped-message warning at most once a second."""

    def __init__(self) -> None:
        self._last = 0.0
        self.dropped = 0

    def drop(self, what: str, exc: Exception) -> None:
        self.dropped += 1
        now = time.monotonic()
        if now - self._last >= 1.0:
            self._last = now
            log.warning("dropped a malformed %s (%d so far): %s", what, self.dropped, exc)


class SimFleet:
    """Simulated robots in one process, speaking the Lodestar protocol over one Zenoh session.

    Parameters
    ----------
    session : zenoh.Session or None
        An open session (the caller owns it and closes it). None: no network,
        commands come only from `apply_command` (unit tests).
    robots : sequence of SimRobot
    rate_hz : float, optional
        Integration and publication rate [Hz].
    cmd_timeout : float, optional
        A robot with no command for this long [s] stops by itself.
    stale_hold_s : float, optional
        For commands without a validity horizon (older controllers): a robot drives its last command
        unchanged this long [s], then brakes along it at `clients.command_filter.STALE_DECEL` (stopped by
        ``cmd_timeout`` at the latest); None (default): it drives it unchanged until ``cmd_timeout``.
        `clients.command_filter.STALE_HOLD_S` is what the failover benchmark's robots do. Commands with
        a horizon (``hold_s``) are held until it, whatever this says.
    use_horizon : bool, optional
        Follow the commands' validity horizons (default); False: ignore them (the rule before it).
    fleet : str, optional
        With a fleet id, poses are batched: one batch per owning worker (with
        ``follow_owner`` and ``per_owner_batches``, `clients.owner_batches`), else
        one on ``lodestar/poses/{fleet}``; without, one declared publisher per
        robot on ``lodestar/pose/{robot}``.
    batched_replies : bool, optional
        With ``fleet``: ask the controller for one ``lodestar/cmds/{fleet}``
        message per tick instead of one command per robot.
    pose_noise : float, optional
        Standard deviation of Gaussian noise on published x, y [m] (and yaw,
        ``pose_noise`` rad); the true state is not affected.
    latency_s : float, optional
        Poses are published this long [s] after they were measured (stamped
        with the measurement time).
    seed : int, optional
        Noise generator seed.
    record : bool, optional
        Keep every tick's true state in `trajectory` (times on the wall clock, s).
    follow_owner : bool, optional
        Watch controller liveliness and follow only each robot's owner (default);
        False: follow every command (the behaviour before sharded controllers).
    worker_group : str, optional
        The controllers' worker group (``""``: the default group).
    per_owner_batches : bool, optional
        With ``fleet`` and ``follow_owner``: each live worker gets only its own
        robots' poses (default); False: one batch for all on ``lodestar/poses/{fleet}``.

    Notes
    -----
    Use as a context manager: publishers and subscribers are declared on
    entry (or by `open`) and undeclared by `close`.
    """

    def __init__(self, session: Any, robots: Sequence[SimRobot], *, rate_hz: float = 50.0,
                 cmd_timeout: float = 0.5, fleet: str | None = None, batched_replies: bool = False,
                 pose_noise: float = 0.0, latency_s: float = 0.0, seed: int = 0, record: bool = True,
                 follow_owner: bool = True, worker_group: str = "", per_owner_batches: bool = True,
                 stale_hold_s: float | None = None, use_horizon: bool = True) -> None:
        if not robots:
            raise ValueError("a fleet needs at least one robot")
        ids = [r.id for r in robots]
        if len(set(ids)) != len(ids):
            raise ValueError("robot ids must be unique")
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if not cmd_timeout > 0:
            raise ValueError(f"cmd_timeout must be > 0 s, got {cmd_timeout!r}")
        if fleet is not None:
            P.check_id(fleet, "fleet id")
        self.session = session
        self.robots = tuple(robots)
        self.ids = tuple(ids)
        self.index = {rid: n for n, rid in enumerate(ids)}
        self.rate_hz = float(rate_hz)
        self.cmd_timeout = float(cmd_timeout)
        self.stale_hold_s = self.cmd_timeout if stale_hold_s is None else float(stale_hold_s)
        self.use_horizon = bool(use_horizon)
        self.fleet = fleet
        self.batched_replies = bool(batched_replies and fleet)
        self.pose_noise = float(pose_noise)
        self.latency_s = float(latency_s)
        self.record = record
        n = len(robots)
        self.positions = np.array([[r.x, r.y] for r in robots], dtype=float)
        self.yaw = np.array([r.yaw for r in robots], dtype=float)
        self.velocities = np.zeros((n, 2))
        self.holonomic = np.array([r.kinematics == "holonomic" for r in robots])
        self.max_speed = np.array([r.max_speed for r in robots], dtype=float)
        self.max_turn_rate = np.array([r.max_turn_rate for r in robots], dtype=float)
        self.radius = np.array([r.radius for r in robots], dtype=float)
        self.max_accel = np.array([np.inf if r.max_accel is None else r.max_accel for r in robots])
        #: latest command per robot, rows [vx, vy, v, w] (m/s, m/s, m/s, rad/s)
        self.commands = np.zeros((n, 4))
        self.last_cmd = np.full(n, -np.inf)     # monotonic receive time of the latest command
        #: per robot: how long after `last_cmd` its command is held unchanged [s], and the braking after it
        #: [m/s^2] (`clients.command_filter.command_hold`: its validity horizon, or ``stale_hold_s``)
        self.cmd_hold = np.full(n, self.stale_hold_s)
        self.cmd_decel = np.full(n, STALE_DECEL)
        #: commands followed that came with a horizon, and of those the ones that arrived after it
        self.horizon_counts = {"with_horizon": 0, "late_on_arrival": 0}
        self.cmd_count = np.zeros(n, dtype=np.int64)
        self.cmd_state: list[str | None] = [None] * n
        self.latencies: list[list[float]] = [[] for _ in range(n)]  # pose-to-command [s]
        self.trajectory: list[tuple[float, np.ndarray]] = []        # (wall t, rows [x, y, yaw, vx, vy])
        #: with ``record``: per robot, every command heard as (wall t, vx, vy, v, w, pose_t or NaN, state,
        #: the sender's stamp t)
        self.command_log: list[list[tuple]] = [[] for _ in range(n)]
        self._rng = np.random.default_rng(seed)
        self._last_step: float | None = None
        # key -> [(payload, monotonic rx, wall rx, attachment or None)]
        self._inbox: dict[str, list[tuple[bytes, float, float, bytes | None]]] = {}
        self._inbox_lock = threading.Lock()
        #: which commands each robot follows (and who commanded it); None: every command
        self.filter: CommandFilter | None = CommandFilter(ids, group=worker_group) if follow_owner else None
        #: per robot: time [s] from becoming active (its goal) to its first command; NaN: none yet
        self.first_command = np.full(n, np.nan)
        self._pending: collections.deque[tuple[float, float, np.ndarray]] = collections.deque()
        self._drops = _RateLimitedLog()
        self._ignored_logged, self._ignored_log_at = 0, -math.inf
        # command-gap bookkeeping (written by the callback thread)
        self._gap_lock = threading.Lock()
        self._active = np.zeros(n, dtype=bool)
        self._gap_since = np.full(n, np.nan)
        self._gap_from_cmd = np.zeros(n, dtype=bool)   # the running gap began at a command (not a goal)
        self.max_cmd_gap = np.zeros(n)
        #: longest gap [s] between two commands while active: the gap from a goal to its first
        #: command (planning, route set-up) left out
        self.max_cmd_gap_after_first = np.zeros(n)
        #: the latest [s] any tick of `run` started against its schedule (scheduling delay of this process)
        self.max_tick_lateness = 0.0
        #: longest gap [s] between the sender's stamps (``t``) of two commands while active: how far
        #: apart the controller itself sent them (its own scheduling delay), whatever the delivery did
        self.max_cmd_stamp_gap = np.zeros(n)
        self._last_stamp = np.full(n, np.nan)
        self._publishers: list[Any] = []
        self._subscribers: list[Any] = []
        self._alive_sub: Any = None
        self._pose_pubs: list[Any] = []
        self._poses_pub: Any = None
        self._owner_pub: OwnerBatchPublisher | None = None
        self._per_owner = bool(per_owner_batches and follow_owner and fleet)
        self._group = worker_group

    # -- lifetime ---------------------------------------------------------------

    def open(self) -> SimFleet:
        """Declare publishers and subscribers (no-op without a session)."""
        if self.session is None or self._subscribers:
            return self
        if self._per_owner:
            self._owner_pub = OwnerBatchPublisher(self.session, self.fleet, self.ids, group=self._group)
        elif self.fleet is not None:
            self._poses_pub = self.session.declare_publisher(P.poses_key(self.fleet))
            self._publishers.append(self._poses_pub)
        else:
            self._pose_pubs = [self.session.declare_publisher(P.pose_key(rid)) for rid in self.ids]
            self._publishers += self._pose_pubs
        if self.filter is not None:
            # before the command subscriber, so the workers alive now are known when commands come
            self._alive_sub = self.session.liveliness().declare_subscriber(
                ALIVE_WATCH, self.filter.on_alive, history=True)
        if self.batched_replies:
            self._subscribers.append(self.session.declare_subscriber(P.cmds_key(self.fleet), self._on_sample))
        else:
            self._subscribers += [self.session.declare_subscriber(key, self._on_sample)
                                  for key in robot_keys(P.CMD_PREFIX, self.ids)]
        return self

    def close(self) -> None:
        """Undeclare everything this fleet declared (the session stays open)."""
        for ent in self._subscribers + self._publishers + ([self._alive_sub] if self._alive_sub else []):
            with contextlib.suppress(Exception):  # already closed with its session
                ent.undeclare()
        self._subscribers, self._publishers, self._pose_pubs, self._poses_pub = [], [], [], None
        if self._owner_pub is not None:
            self._owner_pub.close()
            self._owner_pub = None
        self._alive_sub = None

    def __enter__(self) -> SimFleet:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- inputs -----------------------------------------------------------------

    def _on_sample(self, sample: Any) -> None:
        # Callback thread: queue the payload under its key (the latest INBOX_DEPTH), return.
        att = sample.attachment
        item = (sample.payload.to_bytes(), time.monotonic(), time.time(),
                None if att is None else att.to_bytes())
        key = str(sample.key_expr)
        with self._inbox_lock:
            box = self._inbox.get(key)
            if box is None:
                self._inbox[key] = [item]
            else:
                box.append(item)
                if len(box) > INBOX_DEPTH:
                    del box[0]

    def _note_command(self, n: int, now: float) -> None:
        with self._gap_lock:
            if self._active[n]:
                since = self._gap_since[n]
                if since == since:
                    gap = now - since
                    if gap > self.max_cmd_gap[n]:
                        self.max_cmd_gap[n] = gap
                    if self._gap_from_cmd[n] and gap > self.max_cmd_gap_after_first[n]:
                        self.max_cmd_gap_after_first[n] = gap
                    if not self._gap_from_cmd[n] and self.first_command[n] != self.first_command[n]:
                        self.first_command[n] = gap
                self._gap_since[n] = now
                self._gap_from_cmd[n] = True

    def set_active(self, robot: str, active: bool, *, now: float | None = None) -> None:
        """Mark whether ``robot`` has a goal; `max_cmd_gap` counts only active time.

        Becoming active starts the gap clock at ``now`` (monotonic s), so the
        time from goal to first command counts as a gap too.
        """
        n = self.index[robot]
        t = time.monotonic() if now is None else now
        with self._gap_lock:
            if active and not self._active[n]:
                self._gap_since[n] = t
                self._gap_from_cmd[n] = False
                self._last_stamp[n] = np.nan
            elif not active and self._active[n]:
                since = self._gap_since[n]
                if since == since:
                    self.max_cmd_gap[n] = max(self.max_cmd_gap[n], t - since)
                    if self._gap_from_cmd[n]:
                        self.max_cmd_gap_after_first[n] = max(self.max_cmd_gap_after_first[n], t - since)
            self._active[n] = active

    def _note_stamp(self, n: int, stamp: float) -> None:
        if self._active[n]:
            last = self._last_stamp[n]
            if last == last and stamp - last > self.max_cmd_stamp_gap[n]:
                self.max_cmd_stamp_gap[n] = stamp - last
            self._last_stamp[n] = stamp

    def current_gap(self, robot: str, now: float | None = None, *, after_first: bool = False) -> float:
        """The longest command gap [s] of ``robot`` so far, the running one included.

        With ``after_first``, only gaps that began at a command count (the time
        from a goal to its first command is left out).
        """
        n = self.index[robot]
        t = time.monotonic() if now is None else now
        with self._gap_lock:
            since = self._gap_since[n]
            counts = self._active[n] and since == since and (self._gap_from_cmd[n] or not after_first)
            running = t - since if counts else 0.0
            done = self.max_cmd_gap_after_first[n] if after_first else self.max_cmd_gap[n]
            return float(max(done, running))

    def apply_command(self, robot: str, *, vx: float, vy: float, v: float, w: float, now: float | None = None,
                      pose_t: float | None = None, state: str | None = None,
                      horizon: tuple[float, float, float] | None = None) -> None:
        """Set ``robot``'s latest command (m/s, m/s, m/s, rad/s) received at ``now`` (monotonic s).

        ``horizon``: ``(pose stamp, hold_s, brake)`` of a command that carried its validity horizon, the
        stamp on the clock of ``now`` (`_set_hold`, as for a command heard over Zenoh); None: held
        ``stale_hold_s``."""
        n = self.index[robot]
        t = time.monotonic() if now is None else now
        self.commands[n] = (vx, vy, v, w)
        self.last_cmd[n] = t
        if horizon is None:
            self.cmd_hold[n], self.cmd_decel[n] = self.stale_hold_s, STALE_DECEL
        else:
            self._set_hold(n, _Horizon(*horizon), t)
        self.cmd_count[n] += 1
        self.cmd_state[n] = state
        if pose_t is not None:
            self.latencies[n].append(time.time() - pose_t)

    def _follows(self, robot: str, worker: str | None, seq: int, t: float, recv: float) -> bool:
        return self.filter is None or self.filter.accept(robot, worker, seq=seq, t=t, now=recv)

    def _drain_inbox(self) -> None:
        if not self._inbox:
            return
        with self._inbox_lock:
            inbox, self._inbox = self._inbox, {}
        for key, items in inbox.items():
            for payload, recv, wall, att in items:
                self._decode_command(key, payload, recv, wall, att)
        if self.filter is not None:
            ignored = sum(self.filter.rejected.values())
            if ignored > self._ignored_logged:
                now = time.monotonic()
                if now - self._ignored_log_at >= 1.0:   # a warning a second at most, with the counts
                    self._ignored_log_at, self._ignored_logged = now, ignored
                    log.warning("ignored %d commands not from the robots' owning workers so far (%s)",
                                ignored, ", ".join(f"{k} {v}" for k, v in self.filter.rejected.items() if v))

    def _decode_command(self, key: str, payload: bytes, recv: float, wall: float,
                        attachment: bytes | None = None) -> None:
        try:
            if self.batched_replies:
                b = P.BatchedCommands.decode(payload)
                # a batch names its worker in the Zenoh attachment (the batch format has no field for it);
                # each row's horizon (`BatchedCommands.hold_s`, ``brake``) is held as a `Command`'s
                worker = None if attachment is None else P.check_id(attachment.decode("utf-8", "replace"),
                                                                    "worker id")
                hold = None if b.hold_s is None else b.hold_s.tolist()
                brake = None if b.brake is None else b.brake.tolist()
                for k, rid in enumerate(b.ids):
                    n = self.index.get(rid)
                    if n is None or not self._follows(rid, worker, b.seq, float(b.t), recv):
                        continue
                    vx, vy, v, w = (float(c) for c in b.cmds[k])
                    st = b.states[k] if k < len(b.states) else None
                    self.apply_command(rid, vx=vx, vy=vy, v=v, w=w, now=recv, state=st)
                    if hold is not None and hold[k] == hold[k]:  # the row's validity horizon, as a Command's
                        self._set_hold(n, _Horizon(float(b.pose_t[k]), hold[k], brake[k]), wall)
                    self.latencies[n].append(wall - float(b.pose_t[k]))
                    self._note_command(n, recv)
                    self._note_stamp(n, float(b.t))
                    if self.record:
                        self.command_log[n].append((wall, vx, vy, v, w, float(b.pose_t[k]), st, float(b.t)))
            else:
                rid = P.robot_from_key(key, P.CMD_PREFIX)
                if rid not in self.index:
                    return  # another fleet's robot
                c = P.Command.decode(payload)
                if not self._follows(rid, c.worker, c.seq, float(c.t), recv):
                    return
                n = self.index[rid]
                self.commands[n] = (c.vx, c.vy, c.v, c.w)
                self._note_command(n, recv)
                self.last_cmd[n] = recv
                self._set_hold(n, c, wall)
                self.cmd_count[n] += 1
                self.cmd_state[n] = c.state
                self._note_stamp(n, float(c.t))
                if c.pose_t is not None:
                    self.latencies[n].append(wall - c.pose_t)
                if self.record:
                    pose_t = math.nan if c.pose_t is None else c.pose_t
                    self.command_log[n].append((wall, c.vx, c.vy, c.v, c.w, pose_t, c.state, float(c.t)))
        except P.ProtocolError as exc:
            self._drops.drop("command", exc)

    def _set_hold(self, n: int, c: Any, wall: float) -> None:
        """Robot ``n``'s hold after its command ``c`` arrived at ``wall`` (its clock, as the pose stamps)."""
        if self.use_horizon and c.hold_s is not None and c.pose_t is not None:
            h, d = command_hold_one(wall, c.pose_t, c.hold_s, c.brake if c.brake is not None else math.nan,
                                    default_hold_s=self.stale_hold_s)  # command_hold in floats
            self.cmd_hold[n], self.cmd_decel[n] = h, d
            self.horizon_counts["with_horizon"] += 1
            self.horizon_counts["late_on_arrival"] += int(h < 0.0)
        else:
            self.cmd_hold[n], self.cmd_decel[n] = self.stale_hold_s, STALE_DECEL

    @property
    def dropped(self) -> int:
        """Malformed commands dropped so far."""
        return self._drops.dropped

    # -- the tick ---------------------------------------------------------------

    def step(self, now: float | None = None, *, wall: float | None = None) -> None:
        """One tick at ``now`` (monotonic s): read commands, integrate, publish poses.

        Poses are stamped with ``wall`` (default ``time.time()``), the sender's clock.

        The step integrates over the real time since the previous step (at most
        0.25 s, so a paused process does not teleport its robots).
        """
        t = time.monotonic() if now is None else now
        dt = 0.0 if self._last_step is None else min(max(t - self._last_step, 0.0), 0.25)
        self._last_step = t
        self._drain_inbox()
        cmd = self.commands.copy()
        # no fresh command: hold it (until its horizon, or stale_hold_s; then brake), stopped by cmd_timeout
        speed = np.where(self.holonomic, np.hypot(cmd[:, 0], cmd[:, 1]), np.abs(cmd[:, 2]))
        cmd *= stale_scale(speed, t - self.last_cmd, timeout_s=self.cmd_timeout,
                           hold_s=self.cmd_hold, decel=self.cmd_decel)[:, None]
        if dt > 0:
            self._integrate(cmd, dt)
        wall = time.time() if wall is None else wall
        rows = np.column_stack([self.positions, self.yaw, self.velocities])
        if self.record:
            self.trajectory.append((wall, rows.copy()))
        if self.session is None:
            return
        if self.pose_noise > 0:
            rows = rows.copy()
            rows[:, :3] += self._rng.normal(0.0, self.pose_noise, size=(len(rows), 3))
        if self.latency_s > 0:
            self._pending.append((t + self.latency_s, wall, rows))
            while self._pending and self._pending[0][0] <= t:
                _, stamp, old = self._pending.popleft()
                self._publish(stamp, old)
        else:
            self._publish(wall, rows)

    def _integrate(self, cmd: np.ndarray, dt: float) -> None:
        u = np.where(self.holonomic[:, None], cmd[:, 0:2], cmd[:, 2:4])
        state = integrate(self.positions, self.yaw, self.velocities, u, dt, diff_drive=~self.holonomic,
                          max_speed=self.max_speed, max_accel=self.max_accel,
                          max_yaw_rate=self.max_turn_rate)
        self.positions, self.yaw, self.velocities = state.pos, state.yaw, state.vel

    def _publish(self, stamp: float, rows: np.ndarray) -> None:
        if self._owner_pub is not None:
            self._owner_pub.publish(stamp, rows, self.filter.workers, now=time.monotonic(),
                                    reply="batched" if self.batched_replies else "per_robot")
            return
        if self._poses_pub is not None:
            msg = P.BatchedPoses(stamp, self.ids, rows, "batched" if self.batched_replies else "per_robot")
            self._poses_pub.put(msg.encode())
            return
        for pub, r in zip(self._pose_pubs, rows.tolist(), strict=True):
            pub.put(P.Pose(stamp, r[0], r[1], r[2], r[3], r[4]).encode())

    def run(self, *, duration: float, stop: Callable[[], bool] | None = None,
            on_tick: Callable[[SimFleet, float], None] | None = None) -> None:
        """Step at `rate_hz` on a drift-free schedule for ``duration`` seconds.

        Tick k runs at t0 + k / rate_hz; a late tick runs at once and the
        schedule is kept (no catch-up bursts beyond one tick). ``stop`` is
        polled every tick; ``on_tick(fleet, now)`` runs after each step.
        """
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        k = 0
        while True:
            now = time.monotonic()
            if now - t0 >= duration or (stop is not None and stop()):
                return
            if k:
                self.max_tick_lateness = max(self.max_tick_lateness, now - (t0 + k * period))
            self.step(now)
            if on_tick is not None:
                on_tick(self, now)
            k += 1
            target = t0 + k * period
            now = time.monotonic()
            if target < now - period:  # more than a tick late: skip ahead, keep the phase
                k = int((now - t0) / period) + 1
                target = t0 + k * period
            time.sleep(max(0.0, target - now))


def run_fleet_process(conf_json: dict, robots: Sequence[dict], *, duration: float, rate_hz: float,
                      cmd_timeout: float, fleet: str | None = None, result_queue: Any = None,
                      ready: Any = None, stop: Any = None) -> None:
    """Entry point of a spawned process that runs a `SimFleet` (used by the live runner and tests).

    ``conf_json`` holds `clients.zenoh_config.make_config` keyword arguments
    (picklable); ``robots`` holds `SimRobot` fields as dicts. Puts
    ``{"t": [...], "states": [[[x, y, yaw, vx, vy], ...], ...], "ids": [...],
    "cmd_count": [...], "commands": [[(t, vx, vy, v, w, pose_t, state), ...], ...],
    "dropped": n}`` on ``result_queue`` at the end (times on the wall clock, s).
    ``ready`` (an Event) is set once the session is open; ``stop`` (an Event)
    ends the run early.
    """
    import zenoh

    from clients.zenoh_config import make_config

    specs = [SimRobot(**r) for r in robots]
    with zenoh.open(make_config(**conf_json)) as session, SimFleet(
            session, specs, rate_hz=rate_hz, cmd_timeout=cmd_timeout, fleet=fleet) as sim:
        if ready is not None:
            ready.set()
        sim.run(duration=duration, stop=None if stop is None else stop.is_set)
        if result_queue is not None:
            result_queue.put({
                "ids": list(sim.ids),
                "t": [t for t, _ in sim.trajectory],
                "states": [rows.tolist() for _, rows in sim.trajectory],
                "cmd_count": sim.cmd_count.tolist(),
                "commands": sim.command_log,
                "dropped": sim.dropped,
                "horizon": dict(sim.horizon_counts),
            })
