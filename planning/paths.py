"""Path metrics: length and number of turns (docs/architecture.md section 3)."""

from __future__ import annotations

import numpy as np

__all__ = ["TURN_EPS", "path_length", "path_turns"]

#: Smallest change of direction [rad] counted as a turn.
TURN_EPS = 1e-9


def _points(path) -> np.ndarray:
    p = np.asarray(path, dtype=float)
    if p.size == 0:
        return p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"a path must be a sequence of (x, y) points, got shape {p.shape}")
    return p


def path_length(path, scale: float = 1.0) -> float:
    """Sum of the segment lengths of a polyline.

    Parameters
    ----------
    path : sequence of (float, float)
        K points: cells (i, j) or world (x, y) [m].
    scale : float
        Multiplies the result: ``grid.resolution`` turns a cell path's length
        into metres.

    Returns
    -------
    float
        The length in the points' unit times ``scale``; 0 for fewer than two points.

    Examples
    --------
    >>> path_length([(0, 0), (3, 4), (3, 5)])
    6.0
    >>> path_length([(0, 0), (1, 1)], scale=0.5) == 0.5 * 2 ** 0.5
    True
    """
    p = _points(path)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum() * scale)


def path_turns(path) -> int:
    """Number of interior waypoints where the direction changes by more than `TURN_EPS` rad.

    Parameters
    ----------
    path : sequence of (float, float)
        K points: cells (i, j) or world (x, y) [m].

    Returns
    -------
    int
        Turns of the polyline. Repeated points are skipped (they have no
        direction); a reversal counts as one turn; collinear waypoints do not
        count. This is the "number of turns" of the seed paper's Table 2.

    Examples
    --------
    >>> path_turns([(0, 0), (1, 0), (2, 0), (2, 1), (3, 2)])
    2
    >>> path_turns([(0, 0), (1, 1), (1, 1), (2, 2)])
    0
    """
    p = _points(path)
    if len(p) < 3:
        return 0
    d = np.diff(p, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 0]
    if len(d) < 2:
        return 0
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(ang) + np.pi) % (2 * np.pi) - np.pi)
    return int((turn > TURN_EPS).sum())
