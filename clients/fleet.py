"""The fleet runner: N simulated robots in one process, goals over Zenoh, outcomes at the end.

`FleetRun` (and its shorthand `run_fleet`) drives a `clients.sim_robot.SimFleet`
against a controller node it reaches over Zenoh. Each tick is a few named
steps: send goals (every robot's goal on ``lodestar/goal/{robot}`` with its
radius, speed limit, kinematics and a fresh ``goal_id``; re-sent while a
controller has not acknowledged it, and for every unfinished robot when a
controller's liveliness token appears or vanishes, so a restarted node resumes
the fleet and the workers that take over a vanished one's robots hear their
goals), follow only the owning worker's commands (`clients.command_filter`),
read what was heard (``lodestar/status/*``, ``lodestar/path/*``,
``lodestar/tracks/*``), and keep the ground truth.

Tasks are ``once`` (each robot its one goal) or ``lifelong``: a robot that
arrives gets a new random goal (`GoalSampler`) until the run's ``duration``
is up; then each robot finishes the task it has, within ``finish_s`` more.

Arrival is judged on the ground truth: a robot has reached its goal only when
a status with the ``goal_id`` of its *current* goal says ``reached`` and the
robot's true position is within ``arrive_tolerance`` of that goal. A status
about a goal the fleet did not send (a forged or foreign goal for one of its
robots) is counted and answered by re-sending the robot's own goal.

The ground truth also keeps, per robot: collisions by kind (its disc
overlapping a blocked cell or leaving the map: ``wall``; another robot of the
fleet: ``robot``; an obstacle track: ``obstacle``; each onset of contact
counts once), its least separation and wall clearance, path length, the time
from its goal to its first command, the longest time it then went without a
command while it had a goal, the controller workers that commanded it and the
longest stretch in which two workers did so in consecutive ticks, and its
pose-to-command latency.

The outcome JSON (``FleetResult.to_json()``) is the one `lodestar fleet --json`
prints: ``{"robots": [{"id", "reached", "collided", "tasks_done",
"collisions", "time_to_goal", "min_separation", "first_command_s", "max_cmd_gap_s", "workers",
"max_dual_command_s", ...}],
"summary": {"reached", "tasks_done", "tasks_per_minute", "collisions", ...}}``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.command_filter import ALIVE_WATCH
from clients.fleet_report import format_progress, format_table
from clients.fleet_tasks import FleetTask, GoalSampler, load_tasks, random_tasks
from clients.geometry import clearance, pair_separation
from clients.sim_robot import SimFleet, robot_keys
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid

__all__ = ["COLLISION_KINDS", "TASK_MODES", "FleetOptions", "FleetProgress", "FleetResult", "FleetRun",
           "FleetTask", "GoalSampler", "RobotOutcome", "format_progress", "format_table", "load_tasks",
           "random_tasks", "run_fleet"]

log = logging.getLogger(__name__)

#: Re-send a goal the controller has not acknowledged (no status) after this long [s].
GOAL_RESEND_S = 1.0
#: Task modes: each robot its one goal, or a new random goal at each arrival.
TASK_MODES = ("once", "lifelong")
#: Kinds of collision in the ground truth (leaving the map counts as ``wall``).
COLLISION_KINDS = ("wall", "robot", "obstacle")


@dataclass(frozen=True)
class RobotOutcome:
    """Ground truth of one robot's run (times in s, distances in m).

    Attributes
    ----------
    id : str
    reached : bool
        It finished its tasks: the controller reported ``reached`` for its last
        goal (with that goal's ``goal_id``) while it was within the arrival
        tolerance of it.
    collided : bool
        Its disc overlapped another robot, an obstacle track or a blocked cell,
        or left the map.
    time_to_goal : float or None
        Of its first task: from the first goal message to the ``reached`` status [s].
    min_separation : float or None
        Least centre distance to any other robot or track minus both radii [m];
        None if nothing ever came within range.
    min_clearance : float
        Least distance from its disc to a blocked cell or the map's edge [m]
        (negative: overlap).
    max_cmd_gap_s : float
        Longest time between two commands while it had a goal [s] (the time
        from its goal to the first command is ``first_command_s``); the figure
        to hold against the robot's command timeout.
    path_length : float
        Distance travelled [m].
    state : str
        Last controller state heard about its current goal (``none`` if never).
    code : str or None
        The controller's error code with ``failed``.
    cmd_latency_ms : float or None
        Median pose-to-command latency [ms] (the command's ``pose_t`` against
        this process's clock when it arrived).
    cmd_latency_p99_ms : float or None
    final_distance : float
        Distance from its last position to its last goal [m].
    start, goal : tuple of float
        Its start and its last goal [m].
    tasks_done : int
        Goals it reached.
    collisions : dict
        Onsets of contact by kind (`COLLISION_KINDS`).
    mean_task_time : float or None
        Mean time from a goal to its arrival [s].
    first_command_s : float or None
        From its first goal to the first command it followed [s] (planning and
        route set-up; None: no command).
    workers : tuple of str
        Controller workers whose commands it followed, in the order they first
        did (empty: the controller names none).
    max_dual_commands : int
        Longest stretch of commands in which two workers commanded it in
        consecutive ticks (`clients.command_filter`: 0 for a clean handover, 2
        for one stray tick of the old owner).
    max_dual_command_s : float
        That stretch's duration [s] (one controller period for one stray tick).
    cmd_latency_max_ms : float or None
    commands : int
        Commands it heard.
    max_cmd_stamp_gap_s : float
        Longest gap between the controller's own stamps of two commands while
        it had a goal [s] (the controller's scheduling delay, delivery aside).
    """

    id: str
    reached: bool
    collided: bool
    time_to_goal: float | None
    min_separation: float | None
    min_clearance: float
    max_cmd_gap_s: float
    path_length: float
    state: str
    code: str | None
    cmd_latency_ms: float | None
    cmd_latency_p99_ms: float | None
    final_distance: float
    start: tuple[float, float]
    goal: tuple[float, float]
    tasks_done: int = 0
    collisions: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COLLISION_KINDS, 0))
    mean_task_time: float | None = None
    cmd_latency_max_ms: float | None = None
    commands: int = 0
    max_cmd_stamp_gap_s: float = 0.0
    first_command_s: float | None = None
    workers: tuple[str, ...] = ()
    max_dual_commands: int = 0
    max_dual_command_s: float = 0.0

    @property
    def max_cmd_gap_after_first_s(self) -> float:
        """The same as `max_cmd_gap_s` (its name before ``first_command_s`` was reported apart)."""
        return self.max_cmd_gap_s

    def to_json(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["start"], d["goal"], d["collisions"] = list(self.start), list(self.goal), dict(self.collisions)
        d["workers"] = list(self.workers)
        d["max_cmd_gap_after_first_s"] = self.max_cmd_gap_s   # the older name, for existing readers
        for k, v in d.items():
            if isinstance(v, float):
                d[k] = round(v, 4) if math.isfinite(v) else None
        return d


@dataclass(frozen=True)
class FleetProgress:
    """A snapshot while the fleet runs (for progress lines)."""

    elapsed_s: float
    states: dict[str, int]
    reached: int
    collided: int
    robots: int
    min_separation: float | None
    tasks_done: int = 0


@dataclass(frozen=True)
class FleetResult:
    """Outcomes of a fleet run; `to_json` gives the CLI's JSON object."""

    robots: tuple[RobotOutcome, ...]
    duration_s: float
    dropped_commands: int
    trajectories: dict[str, np.ndarray] = field(repr=False)   # id -> (K, 2) world positions [m]
    paths: dict[str, list[tuple[float, float]]] = field(repr=False)  # id -> pruned path heard
    obstacle_trajectories: dict[str, np.ndarray] = field(repr=False)  # track key -> (K, 2)
    task_mode: str = "once"
    #: onsets of contact by kind over the fleet (``robot``: pairs of robots)
    collisions: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COLLISION_KINDS, 0))
    foreign_statuses: int = 0      # statuses about goals this fleet did not send (ignored)
    rejected_arrivals: int = 0     # ``reached`` for its goal_id while the robot was not at its goal
    max_tick_lateness_s: float = 0.0
    #: commands heard but not followed, by reason (`clients.command_filter.REJECT_REASONS`)
    ignored_commands: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Every robot finished its tasks without collision."""
        return all(r.reached and not r.collided for r in self.robots)

    def summary(self) -> dict[str, Any]:
        lat = [r.cmd_latency_ms for r in self.robots if r.cmd_latency_ms is not None]
        lat99 = [r.cmd_latency_p99_ms for r in self.robots if r.cmd_latency_p99_ms is not None]
        seps = [r.min_separation for r in self.robots if r.min_separation is not None]
        clear = [r.min_clearance for r in self.robots if math.isfinite(r.min_clearance)]
        ttg = [r.time_to_goal for r in self.robots if r.time_to_goal is not None]
        first = [r.first_command_s for r in self.robots if r.first_command_s is not None]
        tasks = sum(r.tasks_done for r in self.robots)
        return {
            "robots": len(self.robots),
            "reached": sum(r.reached for r in self.robots),
            "collided": sum(r.collided for r in self.robots),
            "ok": self.ok,
            "tasks": self.task_mode,
            "tasks_done": tasks,
            "tasks_per_minute": round(60.0 * tasks / self.duration_s, 2) if self.duration_s > 0 else None,
            "collisions": dict(self.collisions),
            "duration_s": round(self.duration_s, 3),
            "max_time_to_goal": round(max(ttg), 3) if ttg else None,
            "min_separation": round(min(seps), 4) if seps else None,
            "min_clearance": round(min(clear), 4) if clear else None,
            "max_first_command_s": round(max(first), 4) if first else None,
            "max_cmd_gap_s": round(max(r.max_cmd_gap_s for r in self.robots), 4),
            "max_cmd_gap_after_first_s": round(max(r.max_cmd_gap_s for r in self.robots), 4),
            "workers": sorted({w for r in self.robots for w in r.workers}),
            "max_dual_commands": max(r.max_dual_commands for r in self.robots),
            "max_dual_command_s": round(max(r.max_dual_command_s for r in self.robots), 4),
            "ignored_commands": dict(self.ignored_commands),
            "cmd_latency_p50_ms": round(float(np.median(lat)), 3) if lat else None,
            "cmd_latency_p99_ms": round(max(lat99), 3) if lat99 else None,
            "dropped_commands": self.dropped_commands,
            "foreign_statuses": self.foreign_statuses,
            "rejected_arrivals": self.rejected_arrivals,
            "max_tick_lateness_s": round(self.max_tick_lateness_s, 4),
        }

    def to_json(self) -> dict[str, Any]:
        return {"robots": [r.to_json() for r in self.robots], "summary": self.summary()}


# --------------------------------------------------------------------------- the run


class _Inbox:
    """Latest payload per key, filled by Zenoh callbacks (store and return)."""

    def __init__(self) -> None:
        self.items: dict[str, tuple[bytes, float]] = {}
        self.controller_appeared = threading.Event()
        self.membership_changed = threading.Event()   # a controller token appeared or vanished

    def store(self, sample: Any) -> None:
        self.items[str(sample.key_expr)] = (sample.payload.to_bytes(), time.monotonic())

    def on_alive(self, sample: Any) -> None:
        if sample.kind == _sample_put():
            self.controller_appeared.set()
        self.membership_changed.set()

    def take(self) -> dict[str, tuple[bytes, float]]:
        out = {}
        for key in list(self.items):
            out[key] = self.items.pop(key)
        return out


def _sample_put() -> Any:
    import zenoh

    return zenoh.SampleKind.PUT


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) * 1000.0 if values else None


@dataclass(frozen=True)
class FleetOptions:
    """How a `FleetRun` runs (times in s, rates in Hz, distances in m).

    Attributes
    ----------
    duration : float
        Wall-time limit; with ``lifelong`` tasks, the time during which robots
        get new goals (then each finishes the one it has, within ``finish_s``).
    rate_hz : float
        The robots' integration and publication rate.
    cmd_timeout : float
        A robot with no command for this long stops by itself.
    batched : bool
        Batched poses and batched commands back on ``lodestar/cmds/{fleet}``: one batch per owning
        worker on ``lodestar/poses/{fleet}/[{group}/]{worker}`` (`clients.owner_batches`; with
        ``shared_batch`` or without ``follow_owner``: one for all on ``lodestar/poses/{fleet}``).
    fleet_id : str or None
        The batched fleet's id (default: a random one).
    progress : callable, optional
        Called with a `FleetProgress` every ``progress_every_s`` seconds.
    stop : threading.Event, optional
        Ends the run early when set.
    goal_delay_s : float
        Poses are published this long before the first goals go out.
    record_every : int
        Keep every k-th tick of the trajectories (for pictures).
    wait_controller_s : float
        Wait up to this long for a controller's liveliness token before the
        robots start (a fleet started together with its controller then does not
        count the controller's start-up as a command gap); none by then: start anyway.
    task_mode : str
        ``once`` or ``lifelong`` (`TASK_MODES`).
    goal_sampler : GoalSampler or None
        New goals of lifelong tasks (required with ``lifelong``).
    finish_s : float
        Lifelong: time allowed after ``duration`` to finish the current tasks.
    arrive_tolerance : float
        A ``reached`` status counts only while the robot is this close to its
        goal: the controller's goal tolerance (0.1 m by default) plus what a
        robot moves while a status is under way.
    follow_owner : bool
        Follow only the owning worker's commands (`clients.command_filter`);
        False: every command, as before sharded controllers.
    worker_group : str
        The controllers' worker group (``""``: the default).
    shared_batch : bool
        Batched: one batch for every worker on ``lodestar/poses/{fleet}`` (controllers older than
        per-owner batches) instead of one per owning worker.
    """

    duration: float
    rate_hz: float = 50.0
    cmd_timeout: float = 0.5
    batched: bool = False
    fleet_id: str | None = None
    progress: Callable[[FleetProgress], None] | None = None
    progress_every_s: float = 5.0
    stop: threading.Event | None = None
    goal_delay_s: float = 0.3
    record_every: int = 2
    wait_controller_s: float = 0.0
    task_mode: str = "once"
    goal_sampler: GoalSampler | None = None
    finish_s: float = 30.0
    arrive_tolerance: float = 0.3
    follow_owner: bool = True
    worker_group: str = ""
    shared_batch: bool = False

    def __post_init__(self) -> None:
        if self.task_mode not in TASK_MODES:
            raise InvalidRequest(f"tasks must be one of {', '.join(TASK_MODES)}, got {self.task_mode!r}")
        if self.task_mode == "lifelong" and self.goal_sampler is None:
            raise InvalidRequest("lifelong tasks need the map for their random goals")
        if not self.duration > 0:
            raise InvalidRequest(f"duration must be > 0 s, got {self.duration}")
        if not self.finish_s >= 0:
            raise InvalidRequest(f"the finishing time must be >= 0 s, got {self.finish_s}")


class FleetRun:
    """One run of a fleet against a controller node over ``session`` (see the module docstring).

    Parameters
    ----------
    session : zenoh.Session
        Open session (the caller closes it).
    tasks : sequence of FleetTask
    grid : OccupancyGrid or None
        The map, for collision bookkeeping against blocked cells (None: skipped).
    map_id : str or None
        Sent with each goal (None: the controller's default map).
    options : FleetOptions
    """

    def __init__(self, session: Any, tasks: Sequence[FleetTask], *, grid: OccupancyGrid | None,
                 map_id: str | None, options: FleetOptions) -> None:
        self.session, self.grid, self.map_id, self.opt = session, grid, map_id, options
        self.robots = [t.robot for t in tasks]
        self.ids = [r.id for r in self.robots]
        n = self.n = len(self.robots)
        self.goals = np.array([t.goal for t in tasks], dtype=float).reshape(n, 2)
        self.radius = np.array([r.radius for r in self.robots])
        self.fleet_id = (options.fleet_id or "fleet-" + uuid.uuid4().hex[:8]) if options.batched else None
        self.inbox = _Inbox()
        self.goal_ids = [""] * n
        self.goal_msgs = [b""] * n
        self.past_ids: list[set[str]] = [set() for _ in range(n)]
        self.state = ["none"] * n
        self.code: list[str | None] = [None] * n
        self.acked = np.zeros(n, bool)
        self.done = np.zeros(n, bool)
        self.reached = np.zeros(n, bool)
        self.collided = np.zeros(n, bool)
        self.t_first_goal = np.full(n, np.nan)
        self.t_goal = np.full(n, np.nan)
        self.t_last_send = np.full(n, -np.inf)
        self.ttg = np.full(n, np.nan)
        self.tasks_done = np.zeros(n, int)
        self.task_time = np.zeros(n)
        self.min_sep = np.full(n, np.inf)
        self.min_clear = np.full(n, np.inf)
        self.travelled = np.zeros(n)
        self.contact = np.zeros((n, 3), bool)          # in contact now: wall, robot, obstacle
        self.contact_pairs: set[tuple[int, int]] = set()
        self.hits = np.zeros((n, 3), int)               # onsets of contact per robot and kind
        self.pair_hits = 0
        self.tracks: dict[str, tuple[np.ndarray, float]] = {}  # key -> (M x 5 [x y vx vy r], rx monotonic)
        self.paths: dict[str, list[tuple[float, float]]] = {}
        self.traj: list[np.ndarray] = []
        self.obst_traj: dict[str, list[tuple[float, float]]] = {}
        self.dropped = self.foreign = self.rejected = 0
        self.last_drop_log = 0.0
        self.tick = 0
        for k in range(n):
            self._new_goal(k, tuple(self.goals[k]))

    # -- the run --------------------------------------------------------------

    def run(self) -> FleetResult:
        """Run until every robot is done or time runs out; the outcomes."""
        o, s = self.opt, self.session
        # per-robot keys for small fleets (a robot under access control hears only its own)
        subs = [s.declare_subscriber(key, self.inbox.store)
                for prefix in (P.STATUS_PREFIX, P.PATH_PREFIX) for key in robot_keys(prefix, self.ids)]
        subs.append(s.declare_subscriber(P.TRACKS_SUB, self.inbox.store))
        self.goal_pubs = [s.declare_publisher(P.goal_key(rid)) for rid in self.ids]
        alive_sub = None
        try:
            alive_sub = s.liveliness().declare_subscriber(ALIVE_WATCH, self.inbox.on_alive, history=True)
        except Exception as exc:  # liveliness is a convenience here (restarts), not required
            log.debug("no liveliness subscriber: %s", exc)
        try:
            if o.wait_controller_s > 0 and not self.inbox.controller_appeared.wait(o.wait_controller_s):
                log.warning("fleet: no controller liveliness token within %.0f s; starting anyway",
                            o.wait_controller_s)
            self.inbox.controller_appeared.clear()
            self.inbox.membership_changed.clear()
            self.sim = SimFleet(s, self.robots, rate_hz=o.rate_hz, cmd_timeout=o.cmd_timeout,
                                fleet=self.fleet_id, batched_replies=o.batched, follow_owner=o.follow_owner,
                                worker_group=o.worker_group, per_owner_batches=not o.shared_batch)
            self.t0 = self.last_progress = time.monotonic()
            self.prev_pos = self.sim.positions.copy()
            limit = o.duration + (o.finish_s if o.task_mode == "lifelong" else 0.0)
            with self.sim:
                self.sim.run(duration=limit, stop=self._finished, on_tick=self._on_tick)
                end = time.monotonic()
                gaps = [(self.sim.current_gap(rid, end), self.sim.current_gap(rid, end, after_first=True))
                        for rid in self.ids]
        finally:
            for ent in [*subs, *self.goal_pubs, *([alive_sub] if alive_sub is not None else [])]:
                with contextlib.suppress(Exception):
                    ent.undeclare()
        return self._result(end, gaps)

    def _finished(self) -> bool:
        return bool(self.done.all()) or (self.opt.stop is not None and self.opt.stop.is_set())

    def _on_tick(self, fleet: SimFleet, now: float) -> None:
        self.tick += 1
        if now - self.t0 >= self.opt.goal_delay_s:
            self._send_goals(now)
        self._read_messages(now)
        self._ground_truth(fleet.positions, now)
        self._report_progress(now)

    # -- goals ----------------------------------------------------------------

    def _new_goal(self, k: int, goal: tuple[float, float]) -> None:
        """Make ``goal`` robot ``k``'s current goal, with a fresh goal_id (sent by `_send_goals`)."""
        r = self.robots[k]
        if self.goal_ids[k]:
            self.past_ids[k].add(self.goal_ids[k])
        self.goal_ids[k] = f"{r.id}-{uuid.uuid4().hex[:8]}"
        self.goals[k] = goal
        self.goal_msgs[k] = P.Goal(float(goal[0]), float(goal[1]), self.map_id, float(r.radius),
                                   float(r.max_speed), r.kinematics, self.goal_ids[k]).encode()
        self.acked[k] = False
        self.t_last_send[k] = -np.inf
        self.t_goal[k] = np.nan
        self.state[k], self.code[k] = "none", None

    def _send(self, k: int, now: float) -> None:
        self.goal_pubs[k].put(self.goal_msgs[k])
        self.t_last_send[k] = now
        if math.isnan(self.t_goal[k]):
            self.t_goal[k] = now
        if math.isnan(self.t_first_goal[k]):
            self.t_first_goal[k] = now
            self.sim.set_active(self.ids[k], True, now=now)

    def _send_goals(self, now: float) -> None:
        """First sends, re-sends of unacknowledged goals, all unfinished ones after a membership change."""
        if self.inbox.membership_changed.is_set():
            self.inbox.membership_changed.clear()
            self.acked[~self.done] = False
            self.t_last_send[~self.done] = -np.inf
        for k in np.flatnonzero(~self.done & ~self.acked & (now - self.t_last_send >= GOAL_RESEND_S)):
            self._send(int(k), now)

    def _reassert(self, k: int, now: float) -> None:
        """Re-send robot ``k``'s own goal (at most every `GOAL_RESEND_S`) after a status not about it."""
        if now - self.t_last_send[k] >= GOAL_RESEND_S:
            self._send(k, now)

    def _arrived(self, k: int, rx: float, now: float) -> None:
        self.tasks_done[k] += 1
        self.task_time[k] += rx - self.t_goal[k]
        if math.isnan(self.ttg[k]):
            self.ttg[k] = rx - self.t_goal[k]
        o = self.opt
        if o.task_mode == "lifelong" and now - self.t0 < o.duration:
            others = np.delete(self.goals, k, axis=0)
            self._new_goal(k, o.goal_sampler.sample(self.sim.positions[k], others))
            self._send(k, now)
            return
        self.done[k] = self.reached[k] = True
        self.sim.set_active(self.ids[k], False, now=rx)

    # -- messages -------------------------------------------------------------

    def _read_messages(self, now: float) -> None:
        for key, (payload, rx) in self.inbox.take().items():
            try:
                if key.startswith(P.STATUS_PREFIX + "/"):
                    k = self.sim.index.get(P.robot_from_key(key, P.STATUS_PREFIX))
                    if k is not None:
                        self._on_status(k, P.Status.decode(payload), rx, now)
                elif key.startswith(P.TRACKS_PREFIX + "/"):
                    tr = P.Tracks.decode(payload)
                    self.tracks[key] = (np.array([[x.x, x.y, x.vx, x.vy, x.radius] for x in tr.tracks],
                                                 dtype=float).reshape(-1, 5), rx)
                elif key.startswith(P.PATH_PREFIX + "/"):
                    rid = P.robot_from_key(key, P.PATH_PREFIX)
                    if rid in self.sim.index:
                        self.paths[rid] = list(P.PathMsg.decode(payload).waypoints)
            except P.ProtocolError as exc:
                self.dropped += 1
                if now - self.last_drop_log >= 1.0:
                    self.last_drop_log = now
                    log.warning("fleet: dropped a malformed message on %s: %s", key, exc)

    def _on_status(self, k: int, st: P.Status, rx: float, now: float) -> None:
        """A status for robot ``k``: only one carrying its current goal_id counts."""
        if st.goal_id != self.goal_ids[k]:
            if st.goal_id not in self.past_ids[k]:  # not a late status of an earlier task: a foreign goal
                self.foreign += 1
                if self.foreign == 1 or self.foreign % 100 == 0:
                    log.warning("fleet: %s: status about a goal this fleet did not send (goal_id %r; "
                                "%d so far): re-sending its goal", self.ids[k], st.goal_id, self.foreign)
                self._reassert(k, now)
            return
        self.acked[k] = True
        self.state[k], self.code[k] = st.state, st.code
        if self.done[k]:
            return
        if st.state == "reached":
            if math.dist(self.sim.positions[k], self.goals[k]) > self.opt.arrive_tolerance:
                self.rejected += 1   # "reached" somewhere else: its goal was re-routed
                self._reassert(k, now)
                return
            self._arrived(k, rx, now)
        elif st.state == "failed":
            self.done[k] = True
            self.sim.set_active(self.ids[k], False, now=rx)

    # -- ground truth ---------------------------------------------------------

    def _ground_truth(self, pos: np.ndarray, now: float) -> None:
        """Separations, clearances and collisions by kind, on the true positions."""
        n, radius = self.n, self.radius
        self.travelled += np.hypot(*(pos - self.prev_pos).T)
        self.prev_pos = pos.copy()
        sep_r = pair_separation(pos, radius, cutoff=1e9 if n <= 64 else 10.0)
        sep_o = np.full(n, np.inf)
        live = []
        for key, (arr, rx) in list(self.tracks.items()):
            if now - rx > 1.0:
                del self.tracks[key]
                continue
            if len(arr):
                xy = arr[:, :2] + arr[:, 2:4] * (now - rx)
                live.append(np.column_stack([xy, arr[:, 4]]))
                if self.tick % self.opt.record_every == 0:
                    for m, p in enumerate(xy):
                        self.obst_traj.setdefault(f"{key}#{m}", []).append((float(p[0]), float(p[1])))
        if live:
            obs = np.concatenate(live)
            d = np.linalg.norm(pos[:, None, :] - obs[None, :, :2], axis=2) - radius[:, None] - obs[None, :, 2]
            sep_o = d.min(axis=1)
        np.minimum(self.min_sep, np.minimum(sep_r, sep_o), out=self.min_sep)
        touch = np.zeros((n, 3), bool)
        if self.grid is not None:
            cl = clearance(self.grid, pos, max_range=float(radius.max()) + 1.0) - radius
            np.minimum(self.min_clear, cl, out=self.min_clear)
            touch[:, 0] = cl < 0
        touch[:, 1] = sep_r < 0
        touch[:, 2] = sep_o < 0
        onset = touch & ~self.contact
        self.hits[:, [0, 2]] += onset[:, [0, 2]]
        pairs: set[tuple[int, int]] = set()
        if touch[:, 1].any():
            cand = cKDTree(pos).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
            if len(cand):
                a, b = cand[:, 0], cand[:, 1]
                hit = np.linalg.norm(pos[a] - pos[b], axis=1) < radius[a] + radius[b]
                pairs = {(int(i), int(j)) for i, j in cand[hit]}
        for i, j in pairs - self.contact_pairs:
            self.hits[i, 1] += 1
            self.hits[j, 1] += 1
            self.pair_hits += 1
        self.contact_pairs, self.contact = pairs, touch
        self.collided |= touch.any(axis=1)
        if self.tick % self.opt.record_every == 0:
            self.traj.append(pos.copy())

    def _report_progress(self, now: float) -> None:
        o = self.opt
        if o.progress is None or now - self.last_progress < o.progress_every_s:
            return
        self.last_progress = now
        counts: dict[str, int] = {}
        for s in self.state:
            counts[s] = counts.get(s, 0) + 1
        ms = float(self.min_sep.min())
        o.progress(FleetProgress(now - self.t0, counts, int(self.reached.sum()), int(self.collided.sum()),
                                 self.n, ms if math.isfinite(ms) else None, int(self.tasks_done.sum())))

    def _result(self, end: float, gaps: list[tuple[float, float]]) -> FleetResult:
        sim = self.sim
        self.traj.append(sim.positions.copy())
        stack = np.stack(self.traj)  # (K, N, 2)
        outcomes = []
        filt = sim.filter
        for k, r in enumerate(self.robots):
            lat = sim.latencies[k]
            done = int(self.tasks_done[k])
            dual = filt.dual_command(r.id) if filt is not None else (0, 0.0)
            first = float(sim.first_command[k])
            outcomes.append(RobotOutcome(
                id=r.id, reached=bool(self.reached[k]), collided=bool(self.collided[k]),
                time_to_goal=float(self.ttg[k]) if self.ttg[k] == self.ttg[k] else None,
                min_separation=float(self.min_sep[k]) if math.isfinite(self.min_sep[k]) else None,
                min_clearance=float(self.min_clear[k]) if math.isfinite(self.min_clear[k]) else math.inf,
                max_cmd_gap_s=float(gaps[k][1]), path_length=float(self.travelled[k]), state=self.state[k],
                code=self.code[k], cmd_latency_ms=_percentile(lat, 50),
                cmd_latency_p99_ms=_percentile(lat, 99),
                final_distance=float(math.dist(sim.positions[k], self.goals[k])),
                start=(r.x, r.y), goal=(float(self.goals[k, 0]), float(self.goals[k, 1])),
                tasks_done=done, collisions=dict(zip(COLLISION_KINDS, self.hits[k].tolist(), strict=True)),
                mean_task_time=float(self.task_time[k] / done) if done else None,
                cmd_latency_max_ms=_percentile(lat, 100),
                commands=int(sim.cmd_count[k]), max_cmd_stamp_gap_s=float(sim.max_cmd_stamp_gap[k]),
                first_command_s=first if first == first else None,
                workers=tuple(filt.commanded_by(r.id)) if filt is not None else (),
                max_dual_commands=dual[0], max_dual_command_s=dual[1]))
        kinds = {"wall": int(self.hits[:, 0].sum()), "robot": self.pair_hits,
                 "obstacle": int(self.hits[:, 2].sum())}
        return FleetResult(tuple(outcomes), end - self.t0, self.dropped + sim.dropped,
                           {rid: stack[:, k, :] for k, rid in enumerate(self.ids)}, self.paths,
                           {key: np.array(v) for key, v in self.obst_traj.items()},
                           task_mode=self.opt.task_mode, collisions=kinds, foreign_statuses=self.foreign,
                           rejected_arrivals=self.rejected,
                           max_tick_lateness_s=float(sim.max_tick_lateness),
                           ignored_commands=dict(filt.rejected) if filt is not None else {})


def run_fleet(session: Any, tasks: Sequence[FleetTask], *, grid: OccupancyGrid | None, map_id: str | None,
              duration: float, **options: Any) -> FleetResult:
    """Run ``tasks`` against the controller reachable over ``session``: `FleetRun` with `FleetOptions`.

    ``options`` are the fields of `FleetOptions` other than ``duration`` [s].
    """
    return FleetRun(session, tasks, grid=grid, map_id=map_id,
                    options=FleetOptions(duration=duration, **options)).run()
