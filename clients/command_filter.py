"""Which commands a robot follows: only its owner's, in order (the robot side of sharded controllers).

Controller workers declare liveliness tokens under ``lodestar/alive/controller/``;
every robot watches them (a liveliness subscriber with history) and computes its
owner among the live workers with `clients.ownership.owner`, the same rule the
workers use to decide whom they command. A command that names a worker
(`clients.protocol.Command.worker`) is followed only if

1. that worker is alive (its token is present),
2. it owns the robot under the live membership, and
3. it is newer than the last command followed from that worker for that robot:
   a higher ``seq``, or (a worker that restarted its count, e.g. after it forgot
   and re-admitted the robot) a later sender stamp ``t``. A replayed command has
   neither.

So a stale worker (hung, then woken up), a forged sender or a replay is ignored
even on a network without access control. A command without a worker id (an
older controller) is followed as before this rule existed, until the robot has
followed one that names its worker: from then on an unnamed command is a forgery
(a forger would otherwise just leave the worker out) and is ignored.

The filter also keeps, per robot, what the fleet reports
(``lodestar fleet --json``): the workers that commanded it and the longest
stretch in which two workers commanded it in consecutive ticks, judged on every
command *heard* (followed or not), since the point is to see whether two
workers fought over a robot. A command is *dual* when another worker's command
arrived between it and the same worker's previous command (at most
`DUAL_WINDOW_S` before); a stretch is a run of dual commands. A clean handover
(the old owner stops, the new one starts) has none; one stray tick of the old
owner after the new one started makes a stretch of two commands lasting one
controller period (the stray command, and the new owner's next one); two
workers that keep commanding make a stretch that grows by two commands per tick.

Pure Python (the Zenoh liveliness sample is read through ``key_expr`` and
``kind`` only); thread-safe, because liveliness callbacks run on Zenoh's thread.

What a robot does when no command comes (`stale_scale` with `command_hold`, the
simulated robots' cmd_vel timeout, `clients.sim_robot` and `bench._probe_fleet`):
it keeps its last command unchanged for a while, then brakes on its own along it,
and has stopped by ``cmd_timeout``. How long, and how hard:

- a command that carries its **validity horizon** (`clients.protocol.Command`
  ``hold_s`` and ``brake``, from the controller's safety layer,
  `planning.safety.command_horizon`) is driven unchanged until ``pose_t + hold_s``
  on the robot's own clock (``pose_t``: the stamp of the pose it answers, which
  the robot itself wrote, so no clock sync), then braked at
  ``max(brake, STALE_DECEL)``: the time in force and the deceleration the wall
  rule counted on when it bounded the command (`planning.safety.wall_speed`).
  A command that arrives after its horizon (computed before a worker stalled,
  sent after) is braked from the moment it arrives, as far as the time since
  the horizon says;
- a command without one (an older controller) is held `STALE_HOLD_S` after its
  arrival (``SimFleet``: its ``stale_hold_s``), then braked at `STALE_DECEL`, as
  before the horizon existed.

A robot that coasts at full speed on its last command until the timeout runs up
to ``cmd_timeout x speed`` (0.5 m at 1 m/s) past what the controller planned for
whenever commands pause (a failover, a router restart, a starved worker). Real
bases behave alike (ROS 2 Nav2's velocity smoother ramps to zero at its
deceleration limits after its ``velocity_timeout``; a base's cmd_vel timeout),
except that here the controller says, per command, how long it is safe.

Examples
--------
>>> f = CommandFilter(["r1"])
>>> f.worker_joined("w1"); f.worker_joined("w2")
>>> w = f.owner("r1")
>>> other = ({"w1", "w2"} - {w}).pop()
>>> f.accept("r1", w, seq=1, t=10.0, now=0.0), f.accept("r1", other, seq=1, t=10.0, now=0.0)
(True, False)
>>> f.accept("r1", w, seq=1, t=10.0, now=0.05)   # a replay
False
>>> f.accept("r1", None, seq=0, t=0.0, now=0.1)  # no worker id, after the owner's: forged
False
>>> f.rejected
{'not_live': 0, 'not_owner': 1, 'stale': 1, 'unnamed': 1}
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from math import isfinite

import numpy as np

from clients import ownership
from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.ownership import parse_alive_key

__all__ = ["ALIVE_WATCH", "REJECT_REASONS", "STALE_DECEL", "STALE_HOLD_S", "CommandFilter", "command_hold",
           "command_hold_one", "parse_alive_key", "stale_scale"]

#: The liveliness key expression robots watch (every worker, every group).
ALIVE_WATCH = P.ALIVE_CONTROLLER_PREFIX + "/**"
#: Why a command was not followed (`CommandFilter.rejected` counts each).
REJECT_REASONS = ("not_live", "not_owner", "stale", "unnamed")
#: A robot drives its last command unchanged for this long [s] (three ticks at 20 Hz, jitter included) ...
STALE_HOLD_S = 0.15
#: ... then brakes along it at this deceleration [m/s^2] (the controller's default ``max_accel``).
STALE_DECEL = 1.0


def stale_scale(speed: np.ndarray, age_s: np.ndarray, *, timeout_s: float,
                hold_s: np.ndarray | float = STALE_HOLD_S,
                decel: np.ndarray | float = STALE_DECEL) -> np.ndarray:
    """Factor in [0, 1] on each robot's last command (N,) when that command is ``age_s`` old [s].

    ``age_s`` counts from the command's arrival. 1 while ``age_s <= hold_s``; then the command's ``speed``
    [m/s] less ``decel * (age_s - hold_s)`` [m/s^2], as a share of ``speed``; 0 from ``timeout_s`` on (and
    for commands never received: ``age_s`` inf). ``hold_s`` and ``decel`` are scalars or one per robot
    (`command_hold`); a negative ``hold_s`` (a command that arrived after its horizon) brakes it from its
    arrival as if braking had begun ``-hold_s`` before. Multiply the whole command row by it (a
    differential-drive ``(v, w)`` keeps its curvature).

    >>> stale_scale(np.array([1.0, 1.0, 1.0, 1.0]), np.array([0.05, 0.25, 0.6, np.inf]), timeout_s=0.5)
    array([1. , 0.9, 0. , 0. ])
    >>> stale_scale(np.array([1.0]), np.array([0.0]), timeout_s=0.5, hold_s=np.array([-0.2]))  # late
    array([0.8])
    """
    speed = np.abs(np.asarray(speed, dtype=np.float64))
    age = np.asarray(age_s, dtype=np.float64)
    hold = np.asarray(hold_s, dtype=np.float64)
    with np.errstate(invalid="ignore"):  # inf - inf: never commanded (0 below)
        over = np.nan_to_num(np.maximum(age - hold, 0.0), nan=np.inf)
    left = np.maximum(speed - np.asarray(decel, dtype=np.float64) * over, 0.0)
    scale = np.where(speed > 0.0, left / np.maximum(speed, 1e-12), 0.0)
    scale = np.where(age <= hold, 1.0, scale)
    return np.where(np.isfinite(age) & (age <= timeout_s), scale, 0.0)


def command_hold(received: np.ndarray | float, pose_t: np.ndarray | float, hold_s: np.ndarray | float,
                 brake: np.ndarray | float, *, default_hold_s: float = STALE_HOLD_S,
                 decel: float = STALE_DECEL) -> tuple[np.ndarray, np.ndarray]:
    """How long after its arrival a robot drives each command unchanged [s], and how hard it brakes then.

    The robot side of the controller's validity horizon (`planning.safety.command_horizon`, carried by
    `clients.protocol.Command` as ``hold_s`` / ``brake``): a command answering the pose stamped ``pose_t``
    is safe unchanged until ``pose_t + hold_s``; after that the safety layer counted on braking at
    ``brake`` [m/s^2]. ``received`` and ``pose_t`` are on the robot's own clock (it stamped the pose) [s].

    Returns ``(hold, decel)`` for `stale_scale`: ``hold = pose_t + hold_s - received`` (negative for a
    command that arrived after its horizon) and ``max(brake, decel)`` (the robot brakes at least as hard
    as the rule assumed, and at its own rate where that is harder); where ``hold_s``, ``brake`` or
    ``pose_t`` is NaN (an older controller: no horizon), ``default_hold_s`` after arrival and ``decel``,
    as before the horizon existed.

    >>> command_hold(10.10, 10.0, 0.125, 0.26)    # arrived 0.1 s after its pose: 25 ms left, then 1 m/s^2
    (array(0.025), array(1.))
    >>> command_hold(10.10, float("nan"), float("nan"), float("nan"))   # no horizon: as before
    (array(0.15), array(1.))
    """
    rx = np.asarray(received, dtype=np.float64)
    pt = np.asarray(pose_t, dtype=np.float64)
    hs = np.asarray(hold_s, dtype=np.float64)
    br = np.asarray(brake, dtype=np.float64)
    has = np.isfinite(pt) & np.isfinite(hs) & np.isfinite(br)
    hold = np.where(has, pt + np.where(has, hs, 0.0) - rx, float(default_hold_s))
    return hold, np.where(has, np.maximum(np.where(has, br, 0.0), float(decel)), float(decel))


def command_hold_one(received: float, pose_t: float, hold_s: float, brake: float, *,
                     default_hold_s: float = STALE_HOLD_S, decel: float = STALE_DECEL) -> tuple[float, float]:
    """`command_hold` of one command, in Python floats: ``(hold [s], decel [m/s^2])``, bit for bit its
    values (the same float64 operations in the same order: ``(pose_t + hold_s) - received``, and
    ``max(brake, decel)`` taking ``decel`` where they are equal, as ``np.maximum`` does: -0.0 and 0.0).

    For a robot (or a fleet emulator) that applies its commands one at a time: `command_hold` on scalars
    makes a dozen 0-d numpy calls, ~20 us a command here (`bench.fleet_emulator`: 500 robots at 20 Hz,
    0.2-0.3 CPU s/s); this is ~0.3 us.

    >>> command_hold_one(10.10, 10.0, 0.125, 0.26)
    (0.025000000000000355, 1.0)
    >>> command_hold_one(10.10, float("nan"), float("nan"), float("nan"))
    (0.15, 1.0)
    """
    rx, pt, hs, br, d = float(received), float(pose_t), float(hold_s), float(brake), float(decel)
    if isfinite(pt) and isfinite(hs) and isfinite(br):
        return pt + hs - rx, (br if br > d else d)
    return float(default_hold_s), d


#: A command counts as a worker's next tick (for the two-worker bookkeeping) within this of its previous [s].
DUAL_WINDOW_S = 0.5


@dataclass
class _RobotLog:
    """What one robot heard from workers."""

    last: dict[str, tuple[int, float]] = field(default_factory=dict)   # worker -> (seq, t) followed
    heard: dict[str, tuple[int, float]] = field(default_factory=dict)  # worker -> (index, arrival [s])
    n_heard: int = 0
    commanded_by: list[str] = field(default_factory=list)             # workers followed, first-seen order
    named: bool = False     # it followed a command that named its worker (unnamed ones are forged now)
    run: int = 0            # commands in the current stretch with two workers
    run_start: float = 0.0
    max_dual_cmds: int = 0  # longest such stretch, in commands
    max_dual_s: float = 0.0  # ... and its duration [s]


class CommandFilter:
    """Follow only the owning, live worker's newer commands (see the module docstring).

    Parameters
    ----------
    robots : iterable of str
        The robots this process drives.
    group : str
        Worker group (``--workers-group`` of the controllers; ``""``: the default).
    dual_window_s : float
        Two workers' commands within this many seconds count as consecutive ticks.
    """

    def __init__(self, robots: Iterable[str], *, group: str = "",
                 dual_window_s: float = DUAL_WINDOW_S) -> None:
        self.group = group
        self.dual_window_s = float(dual_window_s)
        self._lock = threading.Lock()
        self._workers: set[str] = set()
        self._owners: dict[str, str | None] = {}
        self._logs = {rid: _RobotLog() for rid in robots}
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        #: True once a liveliness sample was seen (membership is being watched)
        self.watching = False

    # -- membership (Zenoh callback thread) ---------------------------------------

    def on_alive(self, sample: object) -> None:
        """Liveliness callback: a controller token appeared (PUT) or vanished (DELETE)."""
        parsed = parse_alive_key(str(sample.key_expr))  # type: ignore[attr-defined]
        if parsed is None or parsed[0] != self.group:
            return
        if str(sample.kind).upper().endswith("DELETE"):  # type: ignore[attr-defined]
            self.worker_left(parsed[1])
        else:
            self.worker_joined(parsed[1])

    def worker_joined(self, worker: str) -> None:
        with self._lock:
            self.watching = True
            if worker not in self._workers:
                self._workers.add(worker)
                self._owners.clear()

    def worker_left(self, worker: str) -> None:
        """``worker``'s token vanished: forget its sequence numbers too (it may come back restarted)."""
        with self._lock:
            self.watching = True
            self._workers.discard(worker)
            self._owners.clear()
            for lg in self._logs.values():
                lg.last.pop(worker, None)

    @property
    def workers(self) -> frozenset[str]:
        """Live workers of the group, as last heard."""
        with self._lock:
            return frozenset(self._workers)

    def owner(self, robot: str) -> str | None:
        """The worker that owns ``robot`` under the live membership (None: no worker alive)."""
        with self._lock:
            return self._owner(robot)

    def _owner(self, robot: str) -> str | None:
        if robot not in self._owners:
            self._owners[robot] = ownership.owner(robot, self._workers, self.group)
        return self._owners[robot]

    # -- commands -----------------------------------------------------------------

    def accept(self, robot: str, worker: str | None, *, seq: int, t: float, now: float) -> bool:
        """Whether ``robot`` follows a command from ``worker`` (numbered ``seq``, stamped ``t`` [s]).

        ``now`` is the arrival time (monotonic s), for the two-worker bookkeeping.
        """
        with self._lock:
            lg = self._logs.get(robot)
            if worker is None:
                if lg is None or not lg.named:
                    return True    # an older controller: as before
                self.rejected["unnamed"] += 1
                return False
            if lg is None:
                return False
            self._note_heard(lg, worker, now)
            if worker not in self._workers:
                reason = "not_live"
            elif self._owner(robot) != worker:
                reason = "not_owner"
            else:
                last = lg.last.get(worker)
                if last is not None and seq <= last[0] and t <= last[1]:
                    reason = "stale"
                else:
                    lg.last[worker] = (seq, t)
                    lg.named = True
                    if worker not in lg.commanded_by:
                        lg.commanded_by.append(worker)
                    return True
            self.rejected[reason] += 1
            return False

    def _note_heard(self, lg: _RobotLog, worker: str, now: float) -> None:
        # Dual: another worker's command came between this worker's previous one (a recent one) and this.
        prev = lg.heard.get(worker)
        dual = prev is not None and now - prev[1] <= self.dual_window_s and any(
            w != worker and i > prev[0] for w, (i, _) in lg.heard.items())
        lg.heard[worker] = (lg.n_heard, now)
        lg.n_heard += 1
        if dual:
            if lg.run == 0:
                lg.run_start = now
            lg.run += 1
            lg.max_dual_cmds = max(lg.max_dual_cmds, lg.run)
            lg.max_dual_s = max(lg.max_dual_s, now - lg.run_start)
        else:
            lg.run = 0

    # -- reports ------------------------------------------------------------------

    def commanded_by(self, robot: str) -> list[str]:
        """Workers whose commands ``robot`` followed, in the order they first did."""
        with self._lock:
            return list(self._logs[robot].commanded_by)

    def dual_command(self, robot: str) -> tuple[int, float]:
        """Longest stretch in which two workers commanded ``robot``: (commands, seconds)."""
        with self._lock:
            lg = self._logs[robot]
            return lg.max_dual_cmds, lg.max_dual_s
