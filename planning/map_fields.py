"""Shared pieces of the map loaders: the map characters, file extensions and field validators.

Every validator takes the value read from a file (or an override) and the
``source`` to name in its error, and returns the value converted or raises
`InvalidMap` naming the field and the value (`planning.errors.shown`). Used by
`planning.maps` (MovingAI, JSON, file dispatch) and `planning.ros_maps` (ROS
YAML, images, ``.npy``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from planning.errors import InvalidMap, InvalidRequest, MapTooLarge, shown

#: The maps' one logger (its name predates the split into modules).
log = logging.getLogger("planning.maps")

#: MovingAI terrain characters (movingai.com/benchmarks/formats.html) and '?' unknown.
#: '.' and 'G' are ground, 'S' swamp (passable from ground); '@' and 'O' are out of
#: bounds, 'T' trees; 'W' water is not passable from ground, so blocked here.
FREE_CHARS = frozenset(".GS")
BLOCKED_CHARS = frozenset("@OTW")
UNKNOWN_CHARS = frozenset("?")
MAP_CHARS = FREE_CHARS | BLOCKED_CHARS | UNKNOWN_CHARS

#: Extensions read as images. Whatever the name, only PNG and Netpbm (PGM, PPM, PBM) bytes are decoded.
IMAGE_EXTS = (".png", ".pgm", ".ppm", ".pbm")
YAML_EXTS = (".yaml", ".yml")

_NUMERIC_KEYS = {"resolution", "negate", "occupied_thresh", "free_thresh"}
_OVERRIDES = {"resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}

_LUT_VALID = np.zeros(256, bool)
_LUT_VALID[[ord(c) for c in MAP_CHARS]] = True
_LUT_BLOCKED = np.zeros(256, bool)
_LUT_BLOCKED[[ord(c) for c in BLOCKED_CHARS]] = True


# -- small validators ---------------------------------------------------------


def _is_number(v: Any) -> bool:
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int beyond float range
        return False


def _check_cells(w: int, h: int, max_cells: int, source: str) -> None:
    if w * h > max_cells:
        raise MapTooLarge(f"{source}: map of {w} x {h} = {w * h} cells exceeds the limit of "
                          f"{max_cells} cells")


def _resolution(v: Any, source: str) -> float:
    if not _is_number(v) or v <= 0:
        raise InvalidMap(f"{source}: resolution must be a positive number of metres per cell, got {shown(v)}")
    return float(v)


def _origin(v: Any, source: str, *, sizes: tuple[int, ...] = (2, 3)) -> tuple[float, float]:
    """(x, y) of an origin given as [x, y] or [x, y, yaw]; a non-zero yaw is ignored with a warning."""
    what = " or ".join({2: "[x, y]", 3: "[x, y, yaw]"}[n] for n in sizes)
    if not isinstance(v, list | tuple) or len(v) not in sizes or not all(_is_number(c) for c in v):
        n = "three numbers" if sizes == (3,) else "two or three numbers"
        raise InvalidMap(f"{source}: origin must be {n} {what}, got {shown(v)}")
    if len(v) == 3 and v[2] != 0:
        # Nav2's own docs: "many parts of the system currently ignore yaw"; so do we, loudly.
        log.warning("%s: origin yaw %r rad is ignored (grids are axis-aligned)", source, v[2])
    return float(v[0]), float(v[1])


def _thresholds(occupied: Any, free: Any, source: str) -> tuple[float, float]:
    for name, v in (("occupied_thresh", occupied), ("free_thresh", free)):
        if not _is_number(v) or not 0.0 <= v <= 1.0:
            raise InvalidMap(f"{source}: {name} must be a number in [0, 1], got {shown(v)}")
    if free >= occupied:
        raise InvalidMap(f"{source}: free_thresh {free} must be below occupied_thresh {occupied}")
    return float(occupied), float(free)


def _negate(v: Any, source: str) -> bool:
    if isinstance(v, bool) or (isinstance(v, int) and v in (0, 1)):
        return bool(v)
    raise InvalidMap(f"{source}: negate must be 0 or 1, got {shown(v)}")


def _mode(v: Any, source: str) -> str:
    if v not in ("trinary", "scale", "raw"):
        raise InvalidMap(f"{source}: mode must be trinary, scale or raw, got {shown(v)}")
    return v


def _check_overrides(overrides: Mapping[str, Any], allowed: set[str], kind: str) -> None:
    unknown = set(overrides) - _OVERRIDES
    if unknown:
        raise TypeError(f"unknown map override {sorted(unknown)[0]!r} (expected one of {sorted(_OVERRIDES)})")
    extra = set(overrides) - allowed
    if extra:
        raise InvalidRequest(f"{sorted(extra)[0]} does not apply to {kind} maps")
