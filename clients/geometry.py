"""Disc-robot geometry on an occupancy grid: clearance, collisions, free-space sampling.

Shared by the fleet runner (collision bookkeeping in real time) and the demo
(start and goal placement). World frame, metres (docs/architecture.md section 2).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid

__all__ = ["clearance", "pair_separation", "sample_free_points"]


def clearance(grid: OccupancyGrid, xy: np.ndarray, *, max_range: float = 2.0) -> np.ndarray:
    """Distance [m] from each point to the nearest blocked cell *square* (not its centre).

    Parameters
    ----------
    grid : OccupancyGrid
        Unknown cells count as blocked; the outside of the map counts as blocked.
    xy : ndarray of shape (N, 2)
        World points [m].
    max_range : float, optional
        Distances beyond this [m] are reported as ``max_range`` (they only need
        to be "large"); keeps the exact check local.

    Returns
    -------
    ndarray of shape (N,), dtype float
        0 for a point inside a blocked cell or outside the map. A disc robot of
        radius r at the point overlaps a blocked cell exactly when the value is < r.

    Examples
    --------
    >>> occ = np.zeros((5, 5), bool)
    >>> occ[2, 4] = True
    >>> g = OccupancyGrid(occ, resolution=1.0)
    >>> clearance(g, np.array([[2.5, 2.5], [4.5, 2.5]])).round(3).tolist()
    [1.5, 0.0]
    """
    pts = np.asarray(xy, dtype=float).reshape(-1, 2)
    res = grid.resolution
    blocked = grid.blocked()
    out = np.full(len(pts), float(max_range))
    cells = grid.world_to_cells(pts)
    ii, jj = cells[:, 0], cells[:, 1]
    inside = (ii >= 0) & (ii < grid.width) & (jj >= 0) & (jj < grid.height)
    out[~inside] = 0.0
    # The distance field (centre to centre) bounds the exact distance from below by
    # d - res * sqrt(2): the point is within res/sqrt(2) of its cell centre and a
    # blocked square within res/sqrt(2) of its own. Only points near walls get the
    # exact local check.
    dfield = grid.distance_field()
    idx = np.flatnonzero(inside)
    d = dfield[cells[idx, 1], cells[idx, 0]]
    near = idx[d - res * math.sqrt(2.0) < max_range]
    k = int(math.ceil(max_range / res)) + 1
    for n in near:
        i, j = int(cells[n, 0]), int(cells[n, 1])
        i0, i1 = max(i - k, 0), min(i + k + 1, grid.width)
        j0, j1 = max(j - k, 0), min(j + k + 1, grid.height)
        jj, ii = np.nonzero(blocked[j0:j1, i0:i1])
        best = float(max_range)
        # Edges of the map behave as walls.
        x, y = pts[n]
        ox, oy = grid.origin
        best = min(best, x - ox, y - oy, ox + grid.width * res - x, oy + grid.height * res - y)
        if len(ii):
            lo_x = ox + (ii + i0) * res
            lo_y = oy + (jj + j0) * res
            dx = np.maximum(np.maximum(lo_x - x, 0.0), x - (lo_x + res))
            dy = np.maximum(np.maximum(lo_y - y, 0.0), y - (lo_y + res))
            best = min(best, float(np.sqrt(dx * dx + dy * dy).min()))
        out[n] = max(best, 0.0)
    return out


def pair_separation(xy: np.ndarray, radius: np.ndarray, *, cutoff: float = 5.0) -> np.ndarray:
    """For each disc, the least centre distance to any other disc minus both radii [m].

    Parameters
    ----------
    xy : ndarray of shape (N, 2)
        Centres [m].
    radius : ndarray of shape (N,)
        Radii [m].
    cutoff : float, optional
        Pairs farther apart than this (centre distance, m) are not examined;
        their entry is +inf when no pair is closer.

    Returns
    -------
    ndarray of shape (N,)
        Negative values mean overlap (a collision).

    Examples
    --------
    >>> xy, r = np.array([[0.0, 0], [1.0, 0], [5.0, 0]]), np.array([0.2, 0.2, 0.2])
    >>> pair_separation(xy, r, cutoff=3.0).round(3).tolist()
    [0.6, 0.6, inf]
    """
    pts = np.asarray(xy, dtype=float).reshape(-1, 2)
    r = np.asarray(radius, dtype=float).reshape(-1)
    n = len(pts)
    out = np.full(n, np.inf)
    if n < 2:
        return out
    if n <= 64:
        centre = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        d = centre - r[:, None] - r[None, :]
        np.fill_diagonal(d, np.inf)
        d[centre > cutoff] = np.inf
        return d.min(axis=1)
    pairs = cKDTree(pts).query_pairs(cutoff, output_type="ndarray")
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        sep = np.linalg.norm(pts[a] - pts[b], axis=1) - r[a] - r[b]
        np.minimum.at(out, a, sep)
        np.minimum.at(out, b, sep)
    return out


def sample_free_points(grid: OccupancyGrid, n: int, *, radius: float, spacing: float,
                       rng: np.random.Generator, component: int | None = None,
                       avoid: np.ndarray | None = None, avoid_distance: float = 0.0,
                       max_tries: int = 20000) -> np.ndarray:
    """Draw ``n`` world points [m] at cell centres where a disc of ``radius`` fits.

    Parameters
    ----------
    grid : OccupancyGrid
    n : int
        How many points.
    radius : float
        Robot radius [m]; points lie on cells free in ``grid.inflated(radius)``
        with a further half-cell margin.
    spacing : float
        Least distance [m] between any two drawn points.
    rng : numpy.random.Generator
    component : int, optional
        Restrict to one connected component label of ``grid.components(radius)``
        (so every point can reach every other).
    avoid : ndarray of shape (K, 2), optional
        Points to stay ``avoid_distance`` [m] away from (for example obstacle lanes).
    max_tries : int, optional

    Returns
    -------
    ndarray of shape (n, 2)

    Raises
    ------
    InvalidRequest
        If the free space cannot hold ``n`` points so spaced.
    """
    free = ~grid.inflated(radius + 0.5 * grid.resolution)
    if component is not None:
        free &= grid.components(radius) == component
    jj, ii = np.nonzero(free)
    if len(ii) == 0:
        raise InvalidRequest(f"the map has no free cell for a robot of radius {radius:g} m")
    centres = grid.cells_to_world(np.column_stack([ii, jj]))
    if avoid is not None and len(avoid) and avoid_distance > 0:
        d = cKDTree(np.asarray(avoid, float).reshape(-1, 2)).query(centres)[0]
        centres = centres[d >= avoid_distance]
        if len(centres) == 0:
            raise InvalidRequest("no free cell is far enough from the points to avoid")
    chosen: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(chosen) == n:
            break
        p = centres[rng.integers(len(centres))]
        if all(np.hypot(*(p - q)) >= spacing for q in chosen):
            chosen.append(p)
    if len(chosen) < n:
        raise InvalidRequest(f"could not place {n} points {spacing:g} m apart in the map's free space")
    return np.array(chosen)
