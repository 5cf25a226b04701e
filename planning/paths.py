"""Path metrics: length and number of turns (DESIGN section 3)."""

from __future__ import annotations

import numpy as np

__all__ = ["path_length", "path_turns"]

TURN_EPS = 1e-9


def path_length(path, scale: float = 1.0) -> float:
    """Sum of segment lengths of ``path`` (K points (x, y) or cells), times ``scale``.

    >>> path_length([(0, 0), (3, 4), (3, 5)])
    6.0
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum() * scale)


def path_turns(path) -> int:
    """Interior waypoints where the direction changes by more than 1e-9 rad.

    Repeated points are skipped.

    >>> path_turns([(0, 0), (1, 0), (2, 0), (2, 1), (3, 2)])
    2
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) < 3:
        return 0
    d = np.diff(p, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 0]
    if len(d) < 2:
        return 0
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(ang) + np.pi) % (2 * np.pi) - np.pi)
    return int((turn > TURN_EPS).sum())
