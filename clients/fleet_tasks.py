"""Fleet tasks: robots with starts and goals, random or from a file, and new goals for lifelong tasks.

`random_tasks` places robots and their first goals in the free space of a map,
`load_tasks` reads them from a JSON goals file, and `GoalSampler` draws the
next goal of a robot that arrived (``--tasks lifelong`` of `lodestar fleet`
and `lodestar demo`). World frame, metres (docs/architecture.md section 2).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from clients.geometry import sample_free_points
from clients.sim_robot import SimRobot
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from planning.parsers import parse_json
from planning.scenario_schema import TaskFile, decode

__all__ = ["FleetTask", "GoalSampler", "load_tasks", "random_tasks"]


@dataclass(frozen=True)
class FleetTask:
    """One robot of a fleet and its (first) goal (world frame, metres)."""

    robot: SimRobot
    goal: tuple[float, float]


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
    world frame in metres, checked by the schema `planning.scenario_schema.TaskFile`
    (docs/scenario-format.md). ``limit`` keeps the first robots only (the rest are not read).

    Raises
    ------
    InvalidRequest
        Naming the bad entry or key.
    """
    where = os.fspath(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise InvalidRequest(f"cannot read goals file {where!r}: {exc.strerror or exc}") from exc
    doc = parse_json(data, source=where, error=InvalidRequest)
    if isinstance(doc, list):
        doc = {"robots": doc}
    if isinstance(doc, dict) and isinstance(doc.get("robots"), list) and limit is not None:
        doc = {**doc, "robots": doc["robots"][:limit]}  # the robots left out are not read
    try:
        items = decode(doc, TaskFile).robots  # the one schema of task files (planning.scenario_schema)
    except InvalidRequest as exc:
        raise InvalidRequest(f"{where}: {exc.detail}") from exc
    tasks = []
    for k, item in enumerate(items):
        try:
            robot = SimRobot(item.id or f"robot{k + 1}", item.start[0], item.start[1], yaw=item.yaw,
                             kinematics=item.kinematics, max_speed=item.max_speed, radius=item.radius)
        except (ValueError, P.ProtocolError) as exc:
            raise InvalidRequest(f"{where}: robots[{k}]: {exc}") from exc
        tasks.append(FleetTask(robot, item.goal))
    if len({t.robot.id for t in tasks}) != len(tasks):
        raise InvalidRequest(f"{os.fspath(path)}: robot ids must be unique")
    return tasks


class GoalSampler:
    """Random goals for lifelong tasks, in the free space of a map (world frame, metres).

    Candidates are the cell centres where a disc of ``radius`` fits with
    ``wall_clearance`` to spare, in the largest connected free region (every
    goal is reachable from every other), ``avoid_distance`` from the ``avoid``
    points; at most ``max_candidates`` of them, drawn once.

    Parameters
    ----------
    grid : OccupancyGrid
    radius, wall_clearance : float
        Robot radius and extra distance from blocked cells [m].
    spacing : float
        Least distance [m] of a new goal from the other robots' goals.
    min_travel, max_travel : float
        Straight-line range of a new goal from the robot's position [m] (the
        closest candidate to the range when none is in it).
    seed : int
    avoid : ndarray of shape (K, 2), optional
    avoid_distance : float
    """

    def __init__(self, grid: OccupancyGrid, *, radius: float, wall_clearance: float = 0.0,
                 spacing: float = 1.0, min_travel: float = 0.0, max_travel: float = math.inf, seed: int = 0,
                 avoid: np.ndarray | None = None, avoid_distance: float = 0.0,
                 max_candidates: int = 8000) -> None:
        free = ~grid.inflated(radius + wall_clearance + 0.5 * grid.resolution)
        labels = grid.components(radius + 0.5 * grid.resolution)
        counts = np.bincount(labels.ravel())
        counts[0] = 0
        free &= labels == int(counts.argmax())
        jj, ii = np.nonzero(free)
        pts = grid.cells_to_world(np.column_stack([ii, jj])) if len(ii) else np.zeros((0, 2))
        if avoid is not None and len(avoid) and avoid_distance > 0 and len(pts):
            pts = pts[cKDTree(np.asarray(avoid, float).reshape(-1, 2)).query(pts)[0] >= avoid_distance]
        if len(pts) == 0:
            raise InvalidRequest(f"the map has no free place for a goal of a robot of radius {radius:g} m")
        self.rng = np.random.default_rng(seed)
        if len(pts) > max_candidates:
            pts = pts[self.rng.choice(len(pts), max_candidates, replace=False)]
        self.candidates = pts
        self.spacing, self.lo, self.hi = float(spacing), float(min_travel), float(max(max_travel, min_travel))

    def sample(self, start: Sequence[float], others: np.ndarray | None = None) -> tuple[float, float]:
        """A new goal for a robot at ``start``, ``spacing`` from each of ``others`` (M, 2) where possible."""
        c = self.candidates
        d = np.hypot(c[:, 0] - start[0], c[:, 1] - start[1])
        ok = np.ones(len(c), bool)
        if others is not None and len(others):
            o = np.asarray(others, float).reshape(-1, 2)
            near = np.hypot(c[:, None, 0] - o[None, :, 0], c[:, None, 1] - o[None, :, 1]).min(axis=1)
            ok = near >= self.spacing
            if not ok.any():
                ok = near >= near.max()
        inside = np.flatnonzero(ok & (d >= self.lo) & (d <= self.hi))
        if len(inside):
            m = int(self.rng.choice(inside))
        else:
            miss = np.where(ok, np.maximum(self.lo - d, d - self.hi), np.inf)
            m = int(np.argmin(miss))
        return float(c[m, 0]), float(c[m, 1])
