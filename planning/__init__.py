"""Lodestar's pure planning library: grids, map formats, A*, pruning, APF control, simulation.

>>> from planning import OccupancyGrid, plan, prune
"""

from planning.anyangle import AnyAngleResult, anyangle_path
from planning.astar import PlanResult, plan, prepare, warmup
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
from planning.prune import line_of_sight, prune

__all__ = [
    "AnyAngleResult",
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
    "Unauthorized",
    "anyangle_path",
    "grid_from_image",
    "grid_from_json",
    "grid_from_npy",
    "grid_from_ros_yaml",
    "grid_to_json",
    "grid_to_ros",
    "line_of_sight",
    "load_map",
    "load_map_bytes",
    "parse_movingai",
    "path_length",
    "path_turns",
    "plan",
    "prepare",
    "prune",
    "warmup",
]
