"""Scenario files (architecture section 7): the model, its validation, and the obstacles' scripted motion.

A scenario is a JSON object::

    {"name": "head-on 0.1:0.8",
     "map": {"width": 40, "height": 20, "resolution": 1.0, "origin": [0, 0],
             "rects": [[x0, y0, x1, y1], ...]},          # or "map_file": "path"
     "dt": 0.025, "duration": 600,
     "controller": {"plugin": "improved-apf", "mode": "elliptic", "rate_hz": 40, "params": {...}},
     "robots": [{"id": "r1", "start": [2, 10], "goal": [38, 10],
                 "max_speed": 0.1, "radius": 0.2, "kinematics": "holonomic"}],
     "obstacles": [{"id": "o1", "radius": 0.2, "velocity": [-0.8, 0],
                    "trigger": {"robot": "r1", "x_ge": 8},
                    "spawn": {"relative_to": "r1", "offset": [15, 0.5]}}]}

Readings where the contract is silent (also in the README):

- ``map.width`` / ``map.height`` are the world's size in metres; the grid has
  ceil(width / resolution) x ceil(height / resolution) cells. A rect
  [x0, y0, x1, y1] (world metres) blocks every cell whose square overlaps it
  with positive area. ``map_file`` is read with `planning.maps.load_map`,
  relative to the scenario file.
- Required keys: ``name``, one of ``map`` / ``map_file``, ``robots``; per robot
  ``id``, ``start``, ``goal``; per obstacle ``id``, ``radius``, one of
  ``start`` / ``spawn`` / ``waypoints`` and one of ``velocity`` /
  (``waypoints`` + ``speed``). Defaults: dt 0.025 s, duration 600 s, mode
  "elliptic", plugin "improved-apf" (a local controller by name, `planning.control.make_controller`;
  docs/plugins.md), rate_hz = 1 / dt, robot max_speed 0.5 m/s, radius 0.2 m,
  kinematics "holonomic", loop false.
- A trigger's conditions (any of x_ge, x_le, y_ge, y_le on ``robot``'s
  position, t_ge on the time) must all hold at once. Before its trigger an
  obstacle with ``spawn`` is absent and one with ``start`` waits there,
  visible, standing still.
- ``waypoints`` are world metres: the obstacle goes from its start (or spawn
  point, or the first waypoint) through them at ``speed``; with ``loop`` it
  then cycles through the waypoints forever (last back to first), without it
  it stops at the last one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planning.controller import DEFAULT_CONTROLLER, MODES, ControllerParams, Tracks, controller_names
from planning.errors import InvalidRequest, LodestarError
from planning.grid import OccupancyGrid
from planning.planners import planner_names
from planning.scenario_schema import ObstacleSection, ScenarioFile, decode
from planning.vocabulary import Kinematics, Mode

__all__ = [
    "ObstacleScript",
    "ObstacleSpec",
    "RobotSpec",
    "Scenario",
    "Trigger",
    "grid_from_rects",
    "load_scenario",
]

_TRIGGER_KEYS = ("x_ge", "x_le", "y_ge", "y_le", "t_ge")


@dataclass(frozen=True)
class Trigger:
    """When an obstacle starts moving: every given condition holds at once.

    Attributes
    ----------
    robot : str or None
        Robot whose position the x/y conditions test.
    x_ge, x_le, y_ge, y_le : float or None
        Thresholds [m] on that robot's position.
    t_ge : float or None
        Threshold [s] on the simulation time.
    """

    robot: str | None = None
    x_ge: float | None = None
    x_le: float | None = None
    y_ge: float | None = None
    y_le: float | None = None
    t_ge: float | None = None

    def holds(self, t: float, robot_positions: Mapping[str, Any]) -> bool:
        if self.t_ge is not None and t < self.t_ge:
            return False
        if self.robot is None:
            return True
        p = robot_positions.get(self.robot)
        if p is None:
            return False
        x, y = float(p[0]), float(p[1])
        return not (
            (self.x_ge is not None and x < self.x_ge)
            or (self.x_le is not None and x > self.x_le)
            or (self.y_ge is not None and y < self.y_ge)
            or (self.y_le is not None and y > self.y_le)
        )


@dataclass(frozen=True)
class RobotSpec:
    """A robot of a scenario: disc of ``radius`` [m] from ``start`` to ``goal`` (world [m])."""

    id: str
    start: tuple[float, float]
    goal: tuple[float, float]
    max_speed: float = 0.5
    radius: float = 0.2
    kinematics: str = Kinematics.HOLONOMIC.value
    planner: str | None = None  # a registered global planner's name; None: "astar"


@dataclass(frozen=True)
class ObstacleSpec:
    """A scripted moving obstacle (a disc of ``radius`` [m]).

    Exactly one of ``start`` (world [m]) and (``relative_to``, ``offset``) gives
    where it begins (``start`` may be None with waypoints: then the first
    waypoint); exactly one of ``velocity`` [m/s] and (``waypoints``, ``speed``)
    how it moves.
    """

    id: str
    radius: float
    start: tuple[float, float] | None = None
    relative_to: str | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    velocity: tuple[float, float] | None = None
    waypoints: tuple[tuple[float, float], ...] = ()
    speed: float = 0.0
    loop: bool = False
    trigger: Trigger | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file format).

    Attributes
    ----------
    name : str
    grid : OccupancyGrid
    dt : float               simulation step [s]
    duration : float         longest simulated time [s]
    mode : str               controller mode, one of `planning.controller.MODES`
    rate_hz : float          controller rate [Hz]; the command is held between ticks
    params : dict            controller parameter overrides (validated)
    robots : tuple of RobotSpec
    obstacles : tuple of ObstacleSpec
    source : str or None     file it was read from
    rects : tuple            the map's rects [m] (for drawing), empty with map_file
    controller : str         the local controller by name (``controller.plugin``; `make_controller`)
    """

    name: str
    grid: OccupancyGrid
    dt: float
    duration: float
    mode: str
    rate_hz: float
    params: dict = field(default_factory=dict)
    robots: tuple[RobotSpec, ...] = ()
    obstacles: tuple[ObstacleSpec, ...] = ()
    source: str | None = None
    rects: tuple = ()
    controller: str = DEFAULT_CONTROLLER

    def controller_params(self, mode: str | None = None) -> ControllerParams:
        """The `ControllerParams` of this scenario, with ``mode`` overriding the file's."""
        return ControllerParams.from_dict(mode=mode or self.mode, **self.params)


# --------------------------------------------------------------------------- loading


def grid_from_rects(width: float, height: float, resolution: float, origin=(0.0, 0.0),
                    rects=()) -> OccupancyGrid:
    """A grid of ``width`` x ``height`` metres with axis-aligned rectangles blocked.

    Parameters
    ----------
    width, height : float
        World size [m]; the grid has ceil(size / resolution) cells per axis.
    resolution : float
        [m / cell].
    origin : tuple of float
        World (x, y) [m] of the lower-left corner.
    rects : sequence of (x0, y0, x1, y1)
        World [m]; every cell whose square overlaps a rect with positive area is blocked.

    >>> g = grid_from_rects(4, 2, 1.0, rects=[[1, 0, 2, 1.5]])
    >>> g.occupied.astype(int).tolist()
    [[0, 1, 0, 0], [0, 1, 0, 0]]
    """
    w = max(1, int(math.ceil(width / resolution - 1e-9)))
    h = max(1, int(math.ceil(height / resolution - 1e-9)))
    occ = np.zeros((h, w), bool)
    ox, oy = float(origin[0]), float(origin[1])
    for x0, y0, x1, y1 in rects:
        xa, xb = sorted((x0, x1))
        ya, yb = sorted((y0, y1))
        i0 = max(0, int(math.floor((xa - ox) / resolution + 1e-9)))
        i1 = min(w, int(math.ceil((xb - ox) / resolution - 1e-9)))
        j0 = max(0, int(math.floor((ya - oy) / resolution + 1e-9)))
        j1 = min(h, int(math.ceil((yb - oy) / resolution - 1e-9)))
        if i1 > i0 and j1 > j0:
            occ[j0:j1, i0:i1] = True
    return OccupancyGrid(occ, resolution=resolution, origin=(ox, oy))


def _load_map(f: ScenarioFile, base: Path | None) -> tuple[OccupancyGrid, tuple]:
    if f.map is not None and f.map_file is not None:
        raise InvalidRequest("map_file: give either map or map_file, not both")
    if f.map_file is not None:
        from planning.maps import load_map

        path = Path(f.map_file)
        if not path.is_absolute() and base is not None:
            path = base / path
        try:
            return load_map(str(path)), ()
        except LodestarError as exc:
            raise InvalidRequest(f"map_file: {exc.detail}") from exc
        except OSError as exc:
            raise InvalidRequest(f"map_file: cannot read {str(path)!r}: {exc.strerror or exc}") from exc
    m = f.map
    if m is None:
        raise InvalidRequest("map: missing required key (or give map_file)")
    cells = math.ceil(m.width / m.resolution) * math.ceil(m.height / m.resolution)
    if cells > 16_000_000:
        raise InvalidRequest(f"map: {cells} cells is more than the 16000000 allowed")
    rects = tuple(tuple(r) for r in m.rects)
    return grid_from_rects(m.width, m.height, m.resolution, m.origin, rects), rects


def _check_free(grid: OccupancyGrid, p: tuple[float, float], radius: float, path: str) -> None:
    i, j = grid.world_to_cell(*p)
    if not grid.in_bounds(i, j):
        raise InvalidRequest(f"{path}: {list(p)} lies outside the map")
    if grid.inflated(radius)[j, i]:
        raise InvalidRequest(f"{path}: {list(p)} is within the robot radius {radius} m of a blocked cell")


def _unique(ids: list[str], what: str) -> None:
    seen: set[str] = set()
    for k, i in enumerate(ids):
        if i in seen:
            raise InvalidRequest(f"{what}[{k}].id: duplicate id {i!r}")
        seen.add(i)


def _controller(f: ScenarioFile) -> tuple[str, float, dict, str]:
    c = f.controller
    if c is None:
        return Mode.ELLIPTIC.value, 1.0 / f.dt, {}, DEFAULT_CONTROLLER
    plugin = c.plugin or DEFAULT_CONTROLLER
    if plugin not in controller_names():
        raise InvalidRequest(f"controller.plugin: unknown controller {plugin!r} "
                             f"(known: {', '.join(controller_names())})")
    if c.mode not in MODES:
        raise InvalidRequest(f"controller.mode: {c.mode!r} is not one of {', '.join(MODES)}")
    try:
        ControllerParams.from_dict(mode=c.mode, **c.params)
    except InvalidRequest as exc:
        raise InvalidRequest(f"controller.params.{exc.detail}") from exc
    return c.mode, c.rate_hz if c.rate_hz is not None else 1.0 / f.dt, dict(c.params), plugin


def _obstacle(k: int, o: ObstacleSection, rids: set[str]) -> ObstacleSpec:
    """The rules of an obstacle that tie keys together (the schema checked each key alone)."""
    p = f"obstacles[{k}]"
    if o.start is not None and o.spawn is not None:
        raise InvalidRequest(f"{p}.spawn: give either start or spawn, not both")
    if o.spawn is not None and o.spawn.relative_to not in rids:
        raise InvalidRequest(f"{p}.spawn.relative_to: no robot {o.spawn.relative_to!r}")
    if o.velocity is not None and o.waypoints is not None:
        raise InvalidRequest(f"{p}.waypoints: give either velocity or waypoints, not both")
    if o.waypoints is not None and o.speed is None:
        raise InvalidRequest(f"{p}.speed: missing required key (needed by waypoints)")
    if o.waypoints is None and o.speed is not None:
        raise InvalidRequest(f"{p}.speed: only valid with waypoints")
    if o.velocity is None and o.waypoints is None:
        raise InvalidRequest(f"{p}.velocity: missing required key (or give waypoints and speed)")
    if o.start is None and o.spawn is None and o.waypoints is None:
        raise InvalidRequest(f"{p}.start: missing required key (or give spawn)")
    trigger = None
    if o.trigger is not None:
        t = o.trigger
        conds = {key: getattr(t, key) for key in _TRIGGER_KEYS}
        if t.robot is not None and t.robot not in rids:
            raise InvalidRequest(f"{p}.trigger.robot: no robot {t.robot!r}")
        xy = [key for key in _TRIGGER_KEYS[:4] if conds[key] is not None]
        if xy and t.robot is None:
            raise InvalidRequest(f"{p}.trigger.robot: missing required key (needed by {xy[0]})")
        if all(val is None for val in conds.values()):
            raise InvalidRequest(f"{p}.trigger: needs one of {', '.join(_TRIGGER_KEYS)}")
        trigger = Trigger(t.robot, **conds)
    return ObstacleSpec(o.id, o.radius, o.start, o.spawn.relative_to if o.spawn else None,
                        o.spawn.offset if o.spawn else (0.0, 0.0), o.velocity, tuple(o.waypoints or ()),
                        o.speed or 0.0, o.loop, trigger)


def load_scenario(source: str | Path | Mapping[str, Any]) -> Scenario:
    """Read and validate a scenario from a JSON file path or an already parsed dict.

    The file's structure is checked by the schema of `planning.scenario_schema`
    (published in docs/scenario-format.md); then what needs the map or ties
    keys together: start and goal cells free, unique ids, an obstacle's robot
    references, one of velocity / waypoints, the controller's mode and
    parameters.

    Raises
    ------
    InvalidRequest
        One error naming the bad key by its path, e.g.
        ``obstacles[0].trigger.x_gee: unknown key`` or
        ``robots[1].goal: missing required key``.

    Examples
    --------
    >>> sc = load_scenario({"name": "empty", "map": {"width": 10, "height": 4, "resolution": 0.5},
    ...                     "robots": [{"id": "r1", "start": [1, 2], "goal": [9, 2]}]})
    >>> sc.grid.shape, sc.mode, sc.robots[0].max_speed
    ((8, 20), 'elliptic', 0.5)
    >>> load_scenario({"name": "x", "map": {"width": 4, "height": 1, "resolution": 1}, "speed": 1,
    ...                "robots": [{"id": "r1", "start": [0.5, 0.5], "goal": [3.5, 0.5]}]})
    Traceback (most recent call last):
    ...
    planning.errors.InvalidRequest: speed: unknown key
    """
    base: Path | None = None
    src: str | None = None
    if isinstance(source, Mapping):
        doc: Any = dict(source)
    else:
        path = Path(source)
        src, base = str(path), path.parent
        try:
            doc = path.read_bytes()
        except OSError as exc:
            raise InvalidRequest(f"cannot read scenario {src!r}: {exc.strerror or exc}") from exc
    f = decode(doc, ScenarioFile, source=src)
    grid, rects = _load_map(f, base)
    if f.duration / f.dt > 5_000_000:
        raise InvalidRequest(f"duration: {f.duration} s at dt {f.dt} s is more than 5000000 steps")
    mode, rate_hz, params, plugin = _controller(f)
    _unique([r.id for r in f.robots], "robots")
    robots = []
    for k, r in enumerate(f.robots):
        if r.planner is not None and r.planner not in planner_names():
            raise InvalidRequest(f"robots[{k}].planner: unknown planner {r.planner!r} "
                                 f"(known: {', '.join(planner_names())})")
        _check_free(grid, r.start, r.radius, f"robots[{k}].start")
        _check_free(grid, r.goal, r.radius, f"robots[{k}].goal")
        robots.append(RobotSpec(r.id, r.start, r.goal, r.max_speed, r.radius, r.kinematics, r.planner))
    rids = {r.id for r in robots}
    for k, o in enumerate(f.obstacles):
        if o.id in rids:
            raise InvalidRequest(f"obstacles[{k}].id: duplicate id {o.id!r}")
    _unique([o.id for o in f.obstacles], "obstacles")
    obstacles = [_obstacle(k, o, rids) for k, o in enumerate(f.obstacles)]
    return Scenario(f.name, grid, f.dt, f.duration, mode, rate_hz, params, tuple(robots), tuple(obstacles),
                    src, rects, plugin)


# --------------------------------------------------------------------------- obstacle motion


class ObstacleScript:
    """The scripted motion of a scenario's obstacles, as `Tracks` at any time.

    Shared by the simulator and the live obstacle publisher of ``clients/``.
    Call `tracks_at` with non-decreasing times: triggers are latched the
    first time their condition holds (and a spawn point is fixed then).

    Parameters
    ----------
    scenario : Scenario

    Examples
    --------
    >>> sc = load_scenario({"name": "s", "map": {"width": 40, "height": 20, "resolution": 1},
    ...     "robots": [{"id": "r1", "start": [2, 10], "goal": [38, 10]}],
    ...     "obstacles": [{"id": "o1", "radius": 0.2, "velocity": [-1, 0],
    ...                    "trigger": {"robot": "r1", "x_ge": 8},
    ...                    "spawn": {"relative_to": "r1", "offset": [15, 0.2]}}]})
    >>> script = ObstacleScript(sc)
    >>> len(script.tracks_at(0.0, {"r1": (2, 10)}))
    0
    >>> script.tracks_at(10.0, {"r1": (8, 10)}).pos.tolist()
    [[23.0, 10.2]]
    >>> script.tracks_at(12.0, {"r1": (8.2, 10)}).pos.tolist(), script.start_time
    ([[21.0, 10.2]], {'o1': 10.0})
    """

    def __init__(self, scenario: Scenario) -> None:
        self.specs = scenario.obstacles
        self._t0: dict[str, float] = {}
        self._p0: dict[str, np.ndarray] = {}

    @property
    def start_time(self) -> dict[str, float]:
        """Obstacle id -> time [s] it started moving (its trigger), for those that have."""
        return dict(self._t0)

    def tracks_at(self, t: float, robot_positions: Mapping[str, Any]) -> Tracks:
        """Obstacles present at time ``t`` [s], robots at ``robot_positions`` (id -> (x, y) [m])."""
        pos, vel, rad, ids = [], [], [], []
        for o in self.specs:
            if o.id not in self._t0:
                fire = o.trigger is None or o.trigger.holds(t, robot_positions)
                if fire:
                    if o.relative_to is not None:
                        rp = robot_positions.get(o.relative_to)
                        if rp is None:
                            fire = False
                        else:
                            self._p0[o.id] = np.asarray(rp[:2], float) + np.asarray(o.offset)
                    else:
                        self._p0[o.id] = np.asarray(o.start if o.start is not None else o.waypoints[0], float)
                if fire:
                    self._t0[o.id] = float(t) if o.trigger is not None else 0.0
            if o.id in self._t0:
                p, v = self._motion(o, self._p0[o.id], t - self._t0[o.id])
            elif o.relative_to is None:
                p, v = np.asarray(o.start if o.start is not None else o.waypoints[0], float), np.zeros(2)
            else:
                continue
            pos.append(p)
            vel.append(v)
            rad.append(o.radius)
            ids.append(o.id)
        if not ids:
            return Tracks.empty()
        return Tracks(np.asarray(pos), np.asarray(vel), np.asarray(rad), ids)

    @staticmethod
    def _motion(o: ObstacleSpec, p0: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
        tau = max(float(tau), 0.0)
        if o.velocity is not None:
            v = np.asarray(o.velocity, float)
            return p0 + v * tau, v
        pts = [p0] + [np.asarray(w, float) for w in o.waypoints]
        s = o.speed * tau
        # the lead-in from p0 to the first waypoint, then the waypoint cycle
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            seg = float(np.hypot(*(b - a)))
            if s <= seg and seg > 0:
                d = (b - a) / seg
                return a + d * s, d * o.speed
            s -= seg
        if not o.loop or len(o.waypoints) < 2:
            return pts[-1].copy(), np.zeros(2)
        # after the first pass it stands at the last waypoint: last -> first -> ... -> last, repeated
        cyc = [np.asarray(o.waypoints[-1], float)] + [np.asarray(w, float) for w in o.waypoints]
        lens = [float(np.hypot(*(b - a))) for a, b in zip(cyc[:-1], cyc[1:], strict=True)]
        total = sum(lens)
        if total <= 0:
            return pts[-1].copy(), np.zeros(2)
        s = s % total
        for a, b, seg in zip(cyc[:-1], cyc[1:], lens, strict=True):
            if s <= seg and seg > 0:
                d = (b - a) / seg
                return a + d * s, d * o.speed
            s -= seg
        return cyc[-1].copy(), np.zeros(2)
