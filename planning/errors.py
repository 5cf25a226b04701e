"""Lodestar's exceptions, one tree for the library and the service.

::

    LodestarError                  base of everything Lodestar raises on purpose
    ├── PlanningError              a plan request cannot be answered with a path
    │   ├── StartOutsideMap        START_OUTSIDE_MAP
    │   ├── GoalOutsideMap         GOAL_OUTSIDE_MAP
    │   ├── StartOccupied          START_OCCUPIED
    │   ├── GoalOccupied           GOAL_OCCUPIED
    │   ├── NoValidPath            NO_VALID_PATH
    │   └── PlannerTimedOut        TIMEOUT
    ├── MapError                   a map cannot be used
    │   ├── InvalidMap             INVALID_MAP
    │   ├── MapNotFound            MAP_NOT_FOUND
    │   └── MapTooLarge            MAP_TOO_LARGE
    ├── InvalidRequest             INVALID_REQUEST (bad arguments, bad scenario files)
    └── Unauthorized               UNAUTHORIZED

Each class carries the error ``code`` of DESIGN section 4 (Nav2's planner
names); the message names the offending value. Codes are turned into HTTP
statuses only at the service's edge.
"""

from __future__ import annotations

__all__ = [
    "GoalOccupied",
    "GoalOutsideMap",
    "InvalidMap",
    "InvalidRequest",
    "LodestarError",
    "MapError",
    "MapNotFound",
    "MapTooLarge",
    "NoValidPath",
    "PlannerTimedOut",
    "PlanningError",
    "StartOccupied",
    "StartOutsideMap",
    "Unauthorized",
]


class LodestarError(Exception):
    """Base of every error Lodestar raises on purpose; ``code`` names it on the wire."""

    code: str = "INTERNAL_ERROR"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class PlanningError(LodestarError):
    """A plan request that cannot be answered with a path."""


class StartOutsideMap(PlanningError):
    code = "START_OUTSIDE_MAP"


class GoalOutsideMap(PlanningError):
    code = "GOAL_OUTSIDE_MAP"


class StartOccupied(PlanningError):
    code = "START_OCCUPIED"


class GoalOccupied(PlanningError):
    code = "GOAL_OCCUPIED"


class NoValidPath(PlanningError):
    code = "NO_VALID_PATH"


class PlannerTimedOut(PlanningError):
    code = "TIMEOUT"


class MapError(LodestarError):
    """A map that cannot be loaded, found or accepted."""


class InvalidMap(MapError):
    code = "INVALID_MAP"


class MapNotFound(MapError):
    code = "MAP_NOT_FOUND"


class MapTooLarge(MapError):
    code = "MAP_TOO_LARGE"


class InvalidRequest(LodestarError):
    code = "INVALID_REQUEST"


class Unauthorized(LodestarError):
    code = "UNAUTHORIZED"
