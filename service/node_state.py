"""What the controller node holds per robot and per map, and the plan jobs it runs off the tick thread.

`RobotEntry` is the node's record of one robot (goal, parameters, state, latest pose, declared publisher and
token); `PlanJob` / `PlanDone` are a global plan's request and answer between the tick thread and the planner
thread (`run_plan_job` does the planning: A* + pruning of ``planning.guidance``, with the controller's path
clearance, else with the bare radius, as the simulator plans); `MapControl` is one
``planning.controller.Controller`` per map with the robots on it. `warm_up` compiles the kernels once before
the first tick; `grid_id` names a grid loaded from a file.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from clients import protocol as wire
from planning.errors import InvalidRequest, LodestarError
from planning.vocabulary import RobotState

__all__ = ["MapControl", "PlanDone", "PlanJob", "RobotEntry", "grid_id", "run_plan_job", "warm_up"]

#: Replans of stuck robots per tick and map (they run on the tick thread, a plan each); the others wait.
MAX_REPLANS_PER_TICK = 2


@dataclass
class RobotEntry:
    """The node's record of one robot it holds a goal for (radius [m], max_speed [m/s], pose in the map's
    world frame ``[x, y, yaw, vx, vy]``, receive times on the node's monotonic clock [s])."""

    id: str
    goal: wire.Goal
    map_id: str
    radius: float
    max_speed: float
    kinematics: str
    generation: int = 0
    state: str = RobotState.PLANNING
    code: str | None = None
    detail: str | None = None
    planned: bool = False
    pose: Any = None  # [x, y, yaw, vx, vy] (list or ndarray row)
    pose_t: float = math.nan
    pose_rx: float = -math.inf
    answered_t: float = math.nan
    #: sub-period ticks (`service.node_tick`): the receive time of the pose last stepped [monotonic s], and
    #: the robot's theoretical next step time (GCRA; a step at most once a control period on average)
    stepped_rx: float = -math.inf
    step_tat: float = -math.inf
    fleet: str | None = None
    publisher: Any = None  # declared on lodestar/cmd/{id} while served
    status_pub: Any = None  # declared on lodestar/status/{id} while served
    token: Any = None
    seq: int = 0
    status_state: str | None = None
    status_at: float = -math.inf
    served: bool = False  # has sent a pose: counts against max_robots, publisher and token declared
    established: bool = False  # had a path: its later plans go first


@dataclass
class PlanJob:
    """A global plan to run on the planner thread (start and goal in the map's world frame [m])."""

    robot: str
    generation: int
    grid: Callable[[str], Any]  # map_id -> OccupancyGrid (the store's read runs on the planner thread)
    map_id: str
    start: tuple[float, float]
    goal: tuple[float, float]
    radius: float
    clearance: float = 0.0
    planner: str | None = None  # a registered global planner's name (the goal's); None: "astar"


@dataclass
class PlanDone:
    """A plan's outcome: pruned waypoints [m] and length [m], or an error code and detail."""

    robot: str
    generation: int
    map_id: str
    waypoints: list[tuple[float, float]] | None
    length: float
    code: str | None
    detail: str | None
    grid: Any = None


class MapControl:
    """One local controller per map (``planning.control.make_controller``: by default the improved-APF
    ``planning.controller.Controller``) and the robots on it."""

    def __init__(self, grid: Any, params: Any, controller: str | None = None) -> None:
        from planning.control import make_controller

        self.grid = grid
        self.ctrl = make_controller(controller, params, grid, max_replans=MAX_REPLANS_PER_TICK)
        # a plugin's step may not take the poses' ages (planning.control.Controller.step does)
        params = inspect.signature(self.ctrl.step).parameters
        self.takes_age = "pose_age" in params
        self.takes_rows = "rows" in params  # the poses packed by the node (planning.control.Controller.step)
        #: `sync_peers`' last poses of the peers rows, (M, 5) [x, y, 0, vx, vy], in its dict's order
        self.peer_poses = np.zeros((0, 5))
        self.robots: set[str] = set()
        self.peers: set[str] = set()  # other workers' robots, as "~{id}" (ids never hold "~")
        self.vmax = 0.0  # the fastest robot's speed limit [m/s] and the largest radius [m] seen on this map
        self.rmax = 0.0

    def set_robot(self, r: RobotEntry) -> None:
        self.ctrl.set_robot(r.id, radius=r.radius, max_speed=r.max_speed, kinematics=r.kinematics)
        self.robots.add(r.id)
        self.vmax = max(self.vmax, float(r.max_speed))  # the peers' reach (service.node_tick)
        self.rmax = max(self.rmax, float(r.radius))

    def set_path(self, rid: str, waypoints: list[tuple[float, float]]) -> None:
        self.ctrl.set_path(rid, np.asarray(waypoints, dtype=np.float64))

    def remove(self, rid: str) -> None:
        if rid in self.robots:
            self.robots.discard(rid)
            self.ctrl.remove_robot(rid)

    def sync_peers(self, ids: list[str], rows: np.ndarray, max_speed: float) -> dict[str, list[float]]:
        """Other workers' robots as robots of this controller, without a path (their commands are dropped).

        ``rows`` are ``[x, y, vx, vy, radius]`` (world frame, m and m/s) as their owners published them. So
        robot pairs across workers are taken as within one worker: reciprocally by the safety layer (each
        owner takes half), keep-right, robot gains; not as the large elliptic ranges of moving obstacles.
        Returns their poses for `step`.
        """
        ctrl = self.ctrl
        pids = ["~" + i for i in ids]
        new = set(pids)
        have = self.peers
        fresh = [k for k, pid in enumerate(pids) if pid not in have]
        bulk = getattr(ctrl, "set_obstacle_robots", None)  # the built-in controller: slots kept, no churn
        if bulk is not None:
            bulk([pids[k] for k in fresh], rows[fresh, 4], max_speed)
        else:
            for pid in have - new:
                ctrl.remove_robot(pid)
            for k in fresh:
                ctrl.set_robot(pids[k], radius=float(rows[k, 4]), max_speed=max_speed)
        # poses [x, y, yaw 0, vx, vy]: one array, one tolist (the same Python floats as row by row)
        poses = np.zeros((len(pids), 5))
        poses[:, 0:2], poses[:, 3:5] = rows[:, 0:2], rows[:, 2:4]
        out = dict(zip(pids, poses.tolist(), strict=True))
        self.peers = new
        self.peer_poses = poses if len(out) == len(pids) else None  # an id twice: the dict has fewer
        return out

    def step(self, t: float, poses: dict[str, np.ndarray], tracks: Any, dt: float,
             pose_age: dict[str, float] | None = None, rows: np.ndarray | None = None) -> Any:
        """The controller's step; ``rows``: ``poses``' values packed (float64 (N, 5), in order), passed on
        to a controller that takes them (else dropped: it packs the poses itself)."""
        try:
            kw = {"rows": rows} if rows is not None and self.takes_rows else {}
            if pose_age and self.takes_age:
                return self.ctrl.step(t, poses, tracks, dt, pose_age=pose_age, **kw)
            return self.ctrl.step(t, poses, tracks, dt, **kw)
        except LodestarError:
            raise
        except Exception as exc:  # a plugin's bug costs this map's tick, not every map's
            name = type(self.ctrl).__name__
            raise InvalidRequest(f"{name}.step failed: {type(exc).__name__}: {exc}") from exc


def run_plan_job(job: PlanJob) -> PlanDone:
    """Plan ``job`` with its global planner (default A* + pruning); errors become a `PlanDone` with a code.

    An unknown planner name is INVALID_REQUEST, its detail naming the known ones.
    """
    from planning import guidance
    from planning.controller import static_field

    try:
        grid = job.grid(job.map_id)
        static_field(grid)  # cached on the grid: the tick thread's Controller(...) then finds it ready
        # as the simulator plans: with the controller's path clearance, else with the bare radius
        res = guidance.plan_with_clearance(grid, job.start, job.goal, radius=job.radius,
                                           clearance=job.clearance, planner=job.planner)
    except LodestarError as exc:
        return PlanDone(job.robot, job.generation, job.map_id, None, 0.0, exc.code, exc.detail)
    if not res.ok:
        return PlanDone(job.robot, job.generation, job.map_id, None, 0.0, res.status,
                        res.detail or f"planner returned {res.status}")
    wps = [(float(x), float(y)) for x, y in res.waypoints]
    return PlanDone(job.robot, job.generation, job.map_id, wps, float(res.length), None, None, grid)


def warm_up() -> None:
    """Import and run the planner and the controller once, so the first goal and tick pay no JIT/import."""
    from planning.control.latency import predict_poses
    from planning.control.spatial_hash import near_rows, pairs
    from planning.controller import Controller, ControllerParams, Tracks
    from planning.grid import OccupancyGrid
    from planning.guidance import plan_waypoints
    from planning.safety import command_horizon

    g = OccupancyGrid(np.zeros((4, 4), bool))
    wp = plan_waypoints(g, (0.5, 0.5), (3.5, 2.5), robot_radius=0.0)
    c = Controller(ControllerParams(), g)
    c.set_robot("warm", radius=0.2, max_speed=0.5)
    c.set_path("warm", wp.waypoints)
    c.step(0.0, {"warm": np.array([0.5, 0.5, 0.0, 0.0, 0.0])}, Tracks.empty(), 0.05)
    # two robots in reach of each other beside a wall, a walker heading at them: the stages that act only near
    # others (the evasion, the sightline, the walls' repulsion, the safety layer past its early returns);
    # compiling those in a live tick stalled it > 1 s (a robot alone with nothing in reach never reaches them)
    occ = np.zeros((12, 12), bool)
    occ[6, 2:10] = True
    gw = OccupancyGrid(occ, resolution=0.25)
    cw = Controller(ControllerParams(), gw)
    poses = {}
    for k, x in enumerate((0.6, 1.1)):
        cw.set_robot(f"warm{k}", radius=0.2, max_speed=0.5)
        cw.set_path(f"warm{k}", plan_waypoints(gw, (x, 0.6), (2.5, 2.6), robot_radius=0.2).waypoints)
        poses[f"warm{k}"] = np.array([x, 0.6, 0.0, 0.1, 0.0])
    walker = Tracks(np.array([[2.2, 0.7]]), np.array([[-1.0, 0.0]]), np.array([0.3]), ["warm-walker"])
    for k in range(3):
        cw.step(0.05 * k, poses, walker, 0.05)
    # the pair finder's grid path too (many robots): compiled, or loaded from the cache, here once
    pairs(np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2), np.full(2, -1, np.int64), True)
    near_rows(np.zeros((2, 5)), np.zeros((2, 2)), 1.0)  # the look over other workers' rows (`node_peers`)
    # and the tick's own compiled parts outside the step: the poses' aging and the commands' horizons (the
    # first live tick of the narrow 100-robot instance took 573 ms, 13 ticks missed, compiling `_clip_age`)
    predict_poses(np.zeros((2, 5)), np.full(2, 0.01), 0.01)
    command_horizon(0.05, 1.0, np.full(2, 0.01))



def grid_id(grid: Any, fallback: str) -> str:
    try:
        return str(grid.digest())
    except Exception:
        return wire.check_id(fallback.replace(".", "_")[:64] or "default", "map id")

