"""The fleet runner: N simulated robots in one process, goals over Zenoh, outcomes at the end.

`run_fleet` drives a `clients.sim_robot.SimFleet` against a controller node it
reaches over Zenoh: it sends every robot's goal on ``lodestar/goal/{robot}``
(with the robot's radius, speed limit and kinematics), re-sends goals a
controller has not acknowledged yet (and all unfinished ones when a
controller's liveliness token appears: a restarted node resumes the fleet),
listens to ``lodestar/status/*``, ``lodestar/path/*`` and ``lodestar/tracks/*``,
and keeps, for every robot, the ground truth of its run: whether it reached
its goal, whether its disc ever overlapped another robot, an obstacle track or
a blocked cell of the map, its least separation, path length, the longest time
it went without a command while it had a goal, and its pose-to-command latency.

The outcome JSON (``FleetResult.to_json()``) is the one `lodestar fleet --json`
prints: ``{"robots": [{"id", "reached", "collided", "time_to_goal",
"min_separation", "max_cmd_gap_s", ...}], "summary": {...}}``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.geometry import clearance, pair_separation, sample_free_points
from clients.sim_robot import SimFleet, SimRobot
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid

__all__ = ["FleetProgress", "FleetResult", "FleetTask", "RobotOutcome", "format_progress", "format_table",
           "load_tasks", "random_tasks", "run_fleet"]

log = logging.getLogger(__name__)

#: Re-send a goal the controller has not acknowledged (no status) after this long [s].
GOAL_RESEND_S = 1.0


@dataclass(frozen=True)
class FleetTask:
    """One robot of a fleet and its goal (world frame, metres)."""

    robot: SimRobot
    goal: tuple[float, float]


@dataclass(frozen=True)
class RobotOutcome:
    """Ground truth of one robot's run (times in s, distances in m).

    Attributes
    ----------
    id : str
    reached : bool
        The controller reported ``reached`` for this robot's goal.
    collided : bool
        Its disc overlapped another robot, an obstacle track or a blocked cell.
    time_to_goal : float or None
        From the first goal message to the first ``reached`` status [s].
    min_separation : float or None
        Least centre distance to any other robot or track minus both radii [m];
        None if nothing ever came within range.
    min_clearance : float
        Least distance from its disc to a blocked cell [m] (negative: overlap).
    max_cmd_gap_s : float
        Longest time without a command while it had a goal [s].
    path_length : float
        Distance travelled [m].
    state : str
        Last controller state heard (``none`` if never).
    code : str or None
        The controller's error code with ``failed``.
    cmd_latency_ms : float or None
        Median pose-to-command latency [ms] (the command's ``pose_t`` against
        this process's clock when it arrived).
    cmd_latency_p99_ms : float or None
    final_distance : float
        Distance from its last position to its goal [m].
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

    def to_json(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["start"], d["goal"] = list(self.start), list(self.goal)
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


@dataclass(frozen=True)
class FleetResult:
    """Outcomes of a fleet run; `to_json` gives the CLI's JSON object."""

    robots: tuple[RobotOutcome, ...]
    duration_s: float
    dropped_commands: int
    trajectories: dict[str, np.ndarray] = field(repr=False)   # id -> (K, 2) world positions [m]
    paths: dict[str, list[tuple[float, float]]] = field(repr=False)  # id -> pruned path heard
    obstacle_trajectories: dict[str, np.ndarray] = field(repr=False)  # track key -> (K, 2)

    @property
    def ok(self) -> bool:
        """Every robot reached its goal without collision."""
        return all(r.reached and not r.collided for r in self.robots)

    def summary(self) -> dict[str, Any]:
        lat = [r.cmd_latency_ms for r in self.robots if r.cmd_latency_ms is not None]
        lat99 = [r.cmd_latency_p99_ms for r in self.robots if r.cmd_latency_p99_ms is not None]
        seps = [r.min_separation for r in self.robots if r.min_separation is not None]
        ttg = [r.time_to_goal for r in self.robots if r.time_to_goal is not None]
        return {
            "robots": len(self.robots),
            "reached": sum(r.reached for r in self.robots),
            "collided": sum(r.collided for r in self.robots),
            "ok": self.ok,
            "duration_s": round(self.duration_s, 3),
            "max_time_to_goal": round(max(ttg), 3) if ttg else None,
            "min_separation": round(min(seps), 4) if seps else None,
            "max_cmd_gap_s": round(max(r.max_cmd_gap_s for r in self.robots), 4),
            "cmd_latency_p50_ms": round(float(np.median(lat)), 3) if lat else None,
            "cmd_latency_p99_ms": round(max(lat99), 3) if lat99 else None,
            "dropped_commands": self.dropped_commands,
        }

    def to_json(self) -> dict[str, Any]:
        return {"robots": [r.to_json() for r in self.robots], "summary": self.summary()}


# --------------------------------------------------------------------------- tasks


def random_tasks(grid: OccupancyGrid, n: int, *, seed: int = 0, radius: float = 0.2, max_speed: float = 0.5,
                 kinematics: str = "holonomic", spacing: float | None = None, min_travel: float | None = None,
                 max_travel: float = math.inf, wall_clearance: float = 0.0, avoid: np.ndarray | None = None,
                 avoid_distance: float = 0.0, prefix: str = "robot") -> list[FleetTask]:
    """``n`` robots with random starts and goals in the free space of ``grid``.

    All starts and goals lie in the largest connected free region for a disc of
    ``radius`` (so every goal is reachable), at least ``spacing`` [m] apart
    (default 5 radii), ``wall_clearance`` [m] farther from blocked cells than
    the disc needs, ``avoid_distance`` [m] from the ``avoid`` points (K, 2), and
    each goal between ``min_travel`` (default a third of the map's diagonal)
    and ``max_travel`` [m] from its start in a straight line (the closest
    candidate to that range when none is in it).

    Raises
    ------
    InvalidRequest
        If the free space cannot hold the robots.
    """
    if n < 1:
        raise InvalidRequest(f"--robots must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    labels = grid.components(radius + 0.5 * grid.resolution)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    if counts.max(initial=0) == 0:
        raise InvalidRequest(f"the map has no free space for a robot of radius {radius:g} m")
    comp = int(counts.argmax())
    spacing = 5.0 * radius if spacing is None else spacing
    diag = math.hypot(grid.width * grid.resolution, grid.height * grid.resolution)
    lo = diag / 3.0 if min_travel is None else min_travel
    hi = max(max_travel, lo)
    # Candidates need the wall clearance; connectivity is judged for the bare disc.
    points = sample_free_points(grid, 3 * n, radius=radius + wall_clearance, spacing=spacing, rng=rng,
                                component=None, avoid=avoid, avoid_distance=avoid_distance)
    cells = grid.world_to_cells(points)
    points = points[labels[cells[:, 1], cells[:, 0]] == comp]
    if len(points) < 2 * n:
        raise InvalidRequest(f"could not place {n} robots and goals in one connected free region")
    starts, pool = points[:n], list(points[n:])
    tasks = []
    for k in range(n):
        d = np.array([math.dist(starts[k], p) for p in pool])
        inside = np.flatnonzero((d >= lo) & (d <= hi))
        m = int(rng.choice(inside)) if len(inside) else int(np.argmin(np.maximum(lo - d, d - hi)))
        goal = pool.pop(m)
        tasks.append(FleetTask(SimRobot(f"{prefix}{k + 1}", float(starts[k][0]), float(starts[k][1]),
                                        yaw=float(rng.uniform(-math.pi, math.pi)), kinematics=kinematics,
                                        max_speed=max_speed, radius=radius),
                               (float(goal[0]), float(goal[1]))))
    return tasks


def load_tasks(path: str | os.PathLike, *, limit: int | None = None) -> list[FleetTask]:
    """Read robots and goals from a JSON file.

    The file holds ``{"robots": [{"id", "start": [x, y], "goal": [x, y],
    "yaw"?, "kinematics"?, "max_speed"?, "radius"?}, ...]}`` (or just the list),
    world frame in metres. ``limit`` keeps the first robots only.

    Raises
    ------
    InvalidRequest
        Naming the bad entry or key.
    """
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, ValueError) as exc:
        raise InvalidRequest(f"cannot read goals file {os.fspath(path)!r}: {exc}") from exc
    items = doc.get("robots") if isinstance(doc, dict) else doc
    if not isinstance(items, list) or not items:
        raise InvalidRequest(f"{os.fspath(path)}: expected a non-empty list of robots under 'robots'")
    allowed = {"id", "start", "goal", "yaw", "kinematics", "max_speed", "radius"}
    tasks = []
    for k, item in enumerate(items[:limit]):
        where = f"{os.fspath(path)}: robots[{k}]"
        if not isinstance(item, dict):
            raise InvalidRequest(f"{where} must be an object")
        extra = set(item) - allowed
        if extra:
            raise InvalidRequest(f"{where}: unknown key {sorted(extra)[0]!r}")
        for key in ("start", "goal"):
            v = item.get(key)
            if not (isinstance(v, list) and len(v) == 2 and all(isinstance(c, int | float) for c in v)):
                raise InvalidRequest(f"{where}: {key!r} must be [x, y] in metres")
        try:
            robot = SimRobot(str(item.get("id", f"robot{k + 1}")), float(item["start"][0]),
                             float(item["start"][1]), yaw=float(item.get("yaw", 0.0)),
                             kinematics=item.get("kinematics", "holonomic"),
                             max_speed=float(item.get("max_speed", 0.5)),
                             radius=float(item.get("radius", 0.2)))
        except (ValueError, P.ProtocolError) as exc:
            raise InvalidRequest(f"{where}: {exc}") from exc
        tasks.append(FleetTask(robot, (float(item["goal"][0]), float(item["goal"][1]))))
    if len({t.robot.id for t in tasks}) != len(tasks):
        raise InvalidRequest(f"{os.fspath(path)}: robot ids must be unique")
    return tasks


# --------------------------------------------------------------------------- the run


class _Inbox:
    """Latest payload per key, filled by Zenoh callbacks (store and return)."""

    def __init__(self) -> None:
        self.items: dict[str, tuple[bytes, float]] = {}
        self.controller_appeared = threading.Event()

    def store(self, sample: Any) -> None:
        self.items[str(sample.key_expr)] = (sample.payload.to_bytes(), time.monotonic())

    def on_alive(self, sample: Any) -> None:
        if sample.kind == _sample_put():
            self.controller_appeared.set()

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


def run_fleet(session: Any, tasks: Sequence[FleetTask], *, grid: OccupancyGrid | None, map_id: str | None,
              duration: float, rate_hz: float = 50.0, cmd_timeout: float = 0.5, batched: bool = False,
              fleet_id: str | None = None, progress: Callable[[FleetProgress], None] | None = None,
              progress_every_s: float = 5.0, stop: threading.Event | None = None,
              goal_delay_s: float = 0.3, record_every: int = 2,
              wait_controller_s: float = 0.0) -> FleetResult:
    """Run ``tasks`` against the controller reachable over ``session`` until all are done or time runs out.

    Parameters
    ----------
    session : zenoh.Session
        Open session (the caller closes it).
    tasks : sequence of FleetTask
    grid : OccupancyGrid or None
        The map, for collision bookkeeping against blocked cells (None: skipped).
    map_id : str or None
        Sent with each goal (None: the controller's default map).
    duration : float
        Wall-time limit [s].
    rate_hz : float
        The robots' integration and publication rate [Hz].
    cmd_timeout : float
        A robot with no command for this long [s] stops by itself.
    batched : bool
        Batched poses on ``lodestar/poses/{fleet}`` and batched commands back.
    progress : callable, optional
        Called with a `FleetProgress` every ``progress_every_s`` seconds.
    stop : threading.Event, optional
        Ends the run early when set.
    goal_delay_s : float
        Poses are published this long before the first goals go out.
    record_every : int
        Keep every k-th tick of the trajectories (for pictures).
    wait_controller_s : float
        Wait up to this long [s] for a controller's liveliness token before the
        robots start (a fleet started together with its controller then does not
        count the controller's start-up as a command gap); none by then: start anyway.

    Returns
    -------
    FleetResult
    """
    robots = [t.robot for t in tasks]
    ids = [r.id for r in robots]
    n = len(robots)
    goals = np.array([t.goal for t in tasks], dtype=float)
    radius = np.array([r.radius for r in robots])
    fleet_id = fleet_id or ("fleet-" + uuid.uuid4().hex[:8]) if batched else None
    inbox = _Inbox()
    subs = [session.declare_subscriber(P.STATUS_SUB, inbox.store),
            session.declare_subscriber(P.TRACKS_SUB, inbox.store),
            session.declare_subscriber(P.PATH_SUB, inbox.store)]
    goal_pubs = [session.declare_publisher(P.goal_key(rid)) for rid in ids]
    goal_ids = [f"{rid}-{uuid.uuid4().hex[:6]}" for rid in ids]
    goal_msgs = [P.Goal(float(goals[k, 0]), float(goals[k, 1]), map_id, float(robots[k].radius),
                        float(robots[k].max_speed), robots[k].kinematics, goal_ids[k]).encode()
                 for k in range(n)]
    # State per robot.
    state = ["none"] * n
    code: list[str | None] = [None] * n
    acked = np.zeros(n, bool)
    done = np.zeros(n, bool)
    reached = np.zeros(n, bool)
    collided = np.zeros(n, bool)
    t_goal = np.full(n, np.nan)
    t_last_send = np.full(n, -np.inf)
    ttg = np.full(n, np.nan)
    min_sep = np.full(n, np.inf)
    min_clear = np.full(n, np.inf)
    travelled = np.zeros(n)
    tracks: dict[str, tuple[np.ndarray, float]] = {}   # key -> (M x 5 [x y vx vy r], rx monotonic)
    paths: dict[str, list[tuple[float, float]]] = {}
    traj: list[np.ndarray] = []
    obst_traj: dict[str, list[tuple[float, float]]] = {}
    dropped = 0
    last_drop_log = 0.0
    alive_sub = None
    try:
        alive_sub = session.liveliness().declare_subscriber(P.ALIVE_CONTROLLER_SUB, inbox.on_alive,
                                                            history=True)
    except Exception as exc:  # liveliness is a convenience here (restarts), not required
        log.debug("no liveliness subscriber: %s", exc)

    if wait_controller_s > 0 and not inbox.controller_appeared.wait(wait_controller_s):
        log.warning("fleet: no controller liveliness token within %.0f s; starting anyway", wait_controller_s)
    inbox.controller_appeared.clear()
    sim = SimFleet(session, robots, rate_hz=rate_hz, cmd_timeout=cmd_timeout, fleet=fleet_id,
                   batched_replies=batched)
    t0 = time.monotonic()
    last_progress = t0
    prev_pos = sim.positions.copy()
    tick = 0

    def send_goals(now: float, which: np.ndarray) -> None:
        for k in np.flatnonzero(which):
            goal_pubs[k].put(goal_msgs[k])
            t_last_send[k] = now
            if math.isnan(t_goal[k]):
                t_goal[k] = now
                sim.set_active(ids[k], True, now=now)

    def on_tick(fleet: SimFleet, now: float) -> None:
        nonlocal dropped, last_drop_log, last_progress, prev_pos, tick
        tick += 1
        # 1. goals: first send after the poses had a head start, then re-send unacknowledged ones
        if now - t0 >= goal_delay_s:
            if inbox.controller_appeared.is_set():
                inbox.controller_appeared.clear()
                acked[~done] = False
                t_last_send[~done] = -np.inf
            send_goals(now, ~done & ~acked & (now - t_last_send >= GOAL_RESEND_S))
        # 2. messages heard
        for key, (payload, rx) in inbox.take().items():
            try:
                if key.startswith(P.STATUS_PREFIX + "/"):
                    k = sim.index.get(P.robot_from_key(key, P.STATUS_PREFIX))
                    if k is None:
                        continue
                    st = P.Status.decode(payload)
                    if st.goal_id is not None and st.goal_id != goal_ids[k]:
                        continue  # about an older goal of this robot id
                    acked[k] = True
                    state[k], code[k] = st.state, st.code
                    if not done[k] and st.state == "reached":
                        done[k] = reached[k] = True
                        ttg[k] = rx - t_goal[k]
                        sim.set_active(ids[k], False, now=rx)
                    elif not done[k] and st.state == "failed":
                        done[k] = True
                        sim.set_active(ids[k], False, now=rx)
                elif key.startswith(P.TRACKS_PREFIX + "/"):
                    tr = P.Tracks.decode(payload)
                    tracks[key] = (np.array([[x.x, x.y, x.vx, x.vy, x.radius] for x in tr.tracks],
                                            dtype=float).reshape(-1, 5), rx)
                elif key.startswith(P.PATH_PREFIX + "/"):
                    rid = P.robot_from_key(key, P.PATH_PREFIX)
                    if rid in sim.index:
                        paths[rid] = list(P.PathMsg.decode(payload).waypoints)
            except P.ProtocolError as exc:
                dropped += 1
                if now - last_drop_log >= 1.0:
                    last_drop_log = now
                    log.warning("fleet: dropped a malformed message on %s: %s", key, exc)
        # 3. ground truth: separations and collisions
        pos = fleet.positions
        travelled[:] += np.hypot(*(pos - prev_pos).T)
        prev_pos = pos.copy()
        sep = pair_separation(pos, radius, cutoff=1e9 if n <= 64 else 10.0)
        live = []
        for key, (arr, rx) in list(tracks.items()):
            if now - rx > 1.0:
                del tracks[key]
                continue
            if len(arr):
                xy = arr[:, :2] + arr[:, 2:4] * (now - rx)
                live.append(np.column_stack([xy, arr[:, 4]]))
                if tick % record_every == 0:
                    for m, p in enumerate(xy):
                        obst_traj.setdefault(f"{key}#{m}", []).append((float(p[0]), float(p[1])))
        if live:
            obs = np.concatenate(live)
            d = np.linalg.norm(pos[:, None, :] - obs[None, :, :2], axis=2) - radius[:, None] - obs[None, :, 2]
            sep = np.minimum(sep, d.min(axis=1))
        np.minimum(min_sep, sep, out=min_sep)
        if grid is not None:
            cl = clearance(grid, pos, max_range=float(radius.max()) + 1.0) - radius
            np.minimum(min_clear, cl, out=min_clear)
            collided[cl < 0] = True
        collided[sep < 0] = True
        if tick % record_every == 0:
            traj.append(pos.copy())
        # 4. progress
        if progress is not None and now - last_progress >= progress_every_s:
            last_progress = now
            counts: dict[str, int] = {}
            for s in state:
                counts[s] = counts.get(s, 0) + 1
            ms = float(min_sep.min())
            progress(FleetProgress(now - t0, counts, int(reached.sum()), int(collided.sum()), n,
                                   ms if math.isfinite(ms) else None))

    def finished() -> bool:
        return bool(done.all()) or (stop is not None and stop.is_set())

    try:
        with sim:
            sim.run(duration=duration, stop=finished, on_tick=on_tick)
            end = time.monotonic()
            gaps = [sim.current_gap(rid, end) for rid in ids]
    finally:
        for ent in [*subs, *goal_pubs, *([alive_sub] if alive_sub is not None else [])]:
            with contextlib.suppress(Exception):
                ent.undeclare()
    traj.append(sim.positions.copy())
    stack = np.stack(traj)  # (K, N, 2)
    outcomes = []
    for k, r in enumerate(robots):
        lat = sim.latencies[k]
        outcomes.append(RobotOutcome(
            id=r.id, reached=bool(reached[k]), collided=bool(collided[k]),
            time_to_goal=float(ttg[k]) if ttg[k] == ttg[k] else None,
            min_separation=float(min_sep[k]) if math.isfinite(min_sep[k]) else None,
            min_clearance=float(min_clear[k]) if math.isfinite(min_clear[k]) else math.inf,
            max_cmd_gap_s=float(gaps[k]), path_length=float(travelled[k]), state=state[k], code=code[k],
            cmd_latency_ms=_percentile(lat, 50), cmd_latency_p99_ms=_percentile(lat, 99),
            final_distance=float(math.dist(sim.positions[k], goals[k])),
            start=(r.x, r.y), goal=(float(goals[k, 0]), float(goals[k, 1]))))
    return FleetResult(tuple(outcomes), end - t0, dropped + sim.dropped,
                       {rid: stack[:, k, :] for k, rid in enumerate(ids)}, paths,
                       {key: np.array(v) for key, v in obst_traj.items()})


def format_table(result: FleetResult) -> str:
    """The per-robot summary as a fixed-width text table (robot, reached, time, path, separation, ...)."""
    head = ("robot", "reached", "time s", "path m", "min sep m", "clear m", "collided", "max gap s",
            "lat p50 ms", "lat p99 ms", "state")
    rows = []

    def f(v: float | None, spec: str) -> str:
        return "-" if v is None or not math.isfinite(v) else format(v, spec)

    for r in result.robots:
        rows.append((r.id, "yes" if r.reached else "NO", f(r.time_to_goal, ".1f"), f(r.path_length, ".1f"),
                     f(r.min_separation, ".2f"), f(r.min_clearance, ".2f"), "YES" if r.collided else "no",
                     f(r.max_cmd_gap_s, ".3f"), f(r.cmd_latency_ms, ".1f"), f(r.cmd_latency_p99_ms, ".1f"),
                     r.state + (f" ({r.code})" if r.code else "")))
    widths = [max(len(h), *(len(row[c]) for row in rows)) for c, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    s = result.summary()
    lines.append(f"{s['reached']}/{s['robots']} reached, {s['collided']} collided, "
                 f"{s['duration_s']:.1f} s; min separation {f(s['min_separation'], '.2f')} m, "
                 f"max command gap {s['max_cmd_gap_s']:.3f} s, command latency p50 "
                 f"{f(s['cmd_latency_p50_ms'], '.1f')} ms / p99 {f(s['cmd_latency_p99_ms'], '.1f')} ms")
    return "\n".join(lines)


def format_progress(p: FleetProgress) -> str:
    """One progress line: elapsed time, states, reached, collisions, least separation so far."""
    states = ", ".join(f"{k} {v}" for k, v in sorted(p.states.items()))
    sep = "-" if p.min_separation is None else f"{p.min_separation:.2f} m"
    return (f"[{p.elapsed_s:5.1f} s] {p.reached}/{p.robots} reached, {p.collided} collided, "
            f"min separation {sep} ({states})")
