"""The static map's repulsion field: the distance to the nearest blocked cell and its gradient
(`StaticField`), built once per grid and cached on it (`static_field`).

World frame, metres; the gradient is dimensionless (d distance / d(x, y)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.grid import OccupancyGrid

__all__ = ["StaticField", "static_field"]


@dataclass(frozen=True)
class StaticField:
    """The static map's distance field and its gradient, sampled by bilinear interpolation.

    Built once per grid by `static_field` (cached on the grid).

    Attributes
    ----------
    dist : ndarray (H, W)   distance [m] from each cell centre to the nearest blocked cell centre
    grad : ndarray (H, W, 2)  d dist / d(x, y) [-], world axes
    origin : tuple of float   world (x, y) [m] of the grid's lower-left corner
    resolution : float        [m / cell]
    """

    dist: np.ndarray
    grad: np.ndarray
    origin: tuple[float, float]
    resolution: float
    packed: np.ndarray = field(repr=False, default=None)  # (H, W, 3): dist, grad x, grad y

    def __post_init__(self) -> None:
        if self.packed is None:
            object.__setattr__(self, "packed", np.ascontiguousarray(
                np.concatenate([self.dist[..., None], self.grad], axis=-1)))

    def distance_at(self, pts: np.ndarray) -> np.ndarray:
        """Distance [m] (P,) at world points (P, 2) from the nearest cell centre (cheap look-ups)."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        H, W = self.dist.shape
        i = np.clip(((pts[:, 0] - self.origin[0]) / self.resolution).astype(np.int64), 0, W - 1)
        j = np.clip(((pts[:, 1] - self.origin[1]) / self.resolution).astype(np.int64), 0, H - 1)
        return self.dist[j, i]

    def sample(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] (P,) and gradient (P, 2) at world points (P, 2), bilinear; clamped at the edges."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        H, W = self.dist.shape
        u = (pts[:, 0] - self.origin[0]) / self.resolution - 0.5
        v = (pts[:, 1] - self.origin[1]) / self.resolution - 0.5
        i0 = np.clip(np.floor(u).astype(np.int64), 0, max(W - 2, 0))
        j0 = np.clip(np.floor(v).astype(np.int64), 0, max(H - 2, 0))
        i1 = np.minimum(i0 + 1, W - 1)
        j1 = np.minimum(j0 + 1, H - 1)
        fu = np.clip(u - i0, 0.0, 1.0)
        fv = np.clip(v - j0, 0.0, 1.0)
        w00 = (1 - fu) * (1 - fv)
        w10 = fu * (1 - fv)
        w01 = (1 - fu) * fv
        w11 = fu * fv
        F = self.packed
        v = (w00[:, None] * F[j0, i0] + w10[:, None] * F[j0, i1] + w01[:, None] * F[j1, i0]
             + w11[:, None] * F[j1, i1])
        d, g = v[:, 0], v[:, 1:]
        return d, g


def static_field(grid: OccupancyGrid, *, allow_unknown: bool = False) -> StaticField | None:
    """The grid's `StaticField`, computed once and cached on the grid; None if nothing is blocked.

    The distance field (`OccupancyGrid.distance_field`) is capped at 1e3 m and
    differentiated once with `numpy.gradient`; no per-cell loop ever runs.
    """

    def compute() -> StaticField | None:
        d = grid.distance_field(allow_unknown=allow_unknown)
        if not np.isfinite(d).any():
            return None
        d = np.minimum(d, 1e3)
        if min(d.shape) >= 2:
            gy, gx = np.gradient(d, grid.resolution)
        else:
            gy = gx = np.zeros_like(d)
        return StaticField(d, np.ascontiguousarray(np.stack([gx, gy], axis=-1)), grid.origin, grid.resolution)

    return grid.cached(("apf-static-field", allow_unknown), compute)

