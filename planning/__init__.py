"""Lodestar's pure planning library: grids, map formats, A*, pruning, APF control, simulation.

A wall at x = 3 with its only gap in the top row: the shortest 8-connected
path without corner cutting must enter and leave the gap straight, so it is
2 diagonal + 2 straight moves to (2, 4), 2 straight across the gap and the
mirror image down to the goal: 6 + 4 sqrt(2) cells.

>>> import numpy as np
>>> from planning import OccupancyGrid, plan, prune
>>> occ = np.zeros((5, 7), bool)   # rows are y, columns x
>>> occ[0:4, 3] = True
>>> grid = OccupancyGrid(occ)
>>> r = plan(grid, (0, 0), (6, 0))
>>> r.status, round(r.length, 9) == round(6 + 4 * 2 ** 0.5, 9)
('OK', True)
>>> prune(grid, r.path)            # the corners of the gap are the only turns left
[(0, 0), (2, 4), (4, 4), (6, 0)]
"""

from planning.anyangle import AnyAngleResult, anyangle_path
from planning.astar import PlanResult, plan, prepare, warmup
from planning.controller import Controller, ControllerParams, Tracks
from planning.errors import (
    GoalOccupied,
    GoalOutsideMap,
    InvalidMap,
    InvalidRequest,
    LodestarError,
    MapError,
    MapNotFound,
    MapTooLarge,
    NoValidPath,
    PlannerTimedOut,
    PlanningError,
    StartOccupied,
    StartOutsideMap,
    Unauthorized,
)
from planning.grid import OccupancyGrid
from planning.guidance import plan_waypoints
from planning.maps import (
    grid_from_image,
    grid_from_json,
    grid_from_npy,
    grid_from_ros_yaml,
    grid_to_json,
    grid_to_ros,
    load_map,
    load_map_bytes,
    parse_movingai,
)
from planning.paths import path_length, path_turns
from planning.prune import invalid_waypoints, line_of_sight, prune
from planning.scenario import load_scenario
from planning.simulate import run_scenario

__all__ = [
    "AnyAngleResult",
    "Controller",
    "ControllerParams",
    "GoalOccupied",
    "GoalOutsideMap",
    "InvalidMap",
    "InvalidRequest",
    "LodestarError",
    "MapError",
    "MapNotFound",
    "MapTooLarge",
    "NoValidPath",
    "OccupancyGrid",
    "PlanResult",
    "PlannerTimedOut",
    "PlanningError",
    "StartOccupied",
    "StartOutsideMap",
    "Tracks",
    "Unauthorized",
    "anyangle_path",
    "grid_from_image",
    "grid_from_json",
    "grid_from_npy",
    "grid_from_ros_yaml",
    "grid_to_json",
    "grid_to_ros",
    "invalid_waypoints",
    "line_of_sight",
    "load_map",
    "load_map_bytes",
    "load_scenario",
    "parse_movingai",
    "path_length",
    "path_turns",
    "plan",
    "plan_waypoints",
    "prepare",
    "prune",
    "run_scenario",
    "warmup",
]
