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

Each class carries the error ``code`` of docs/architecture.md section 4 (Nav2's planner
names); the message names the offending value. Codes are turned into HTTP
statuses only at the service's edge.
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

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
    "shown",
]

#: Longest text `shown` gives for one value quoted in an error message [characters].
SHOWN_CHARS = 200


class _Shown(reprlib.Repr):
    """`reprlib.Repr` with bounded work for any value, huge integers included."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel, self.maxlist, self.maxtuple, self.maxdict, self.maxset = 3, 6, 6, 6, 6
        self.maxstring = self.maxother = 80
        self.maxlong = 40

    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 128:  # repr() of a 5000-digit int raises, and is slow long before that
            return f"<an integer of {int(x.bit_length() * math.log10(2)) + 1} digits>"
        return super().repr_int(x, level)


_SHOWN = _Shown()


def shown(value: Any, limit: int = SHOWN_CHARS) -> str:
    """``repr(value)`` for an error message, bounded in length and in the work it takes.

    Every value quoted in a Lodestar error goes through here: nested lists
    are cut at 3 levels and 6 items, strings at 80 characters, integers of
    more than 38 digits are described by their length, and the result is at
    most ``limit`` characters.

    >>> shown([[1, 2, 3, 4, 5, 6, 7, 8]] * 3)
    '[[1, 2, 3, 4, 5, 6, ...], [1, 2, 3, 4, 5, 6, ...], [1, 2, 3, 4, 5, 6, ...]]'
    >>> shown(10 ** 400)
    '<an integer of 401 digits>'
    >>> len(shown("x" * 10_000)) <= 200
    True
    """
    text = _SHOWN.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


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
