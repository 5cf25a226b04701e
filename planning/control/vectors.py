"""Small vector helpers of the control law: row norms and the speed clamp, over (N, 2) arrays [m, m/s]."""

from __future__ import annotations

import numpy as np

__all__ = ["EPS", "finite", "norm", "within"]

#: Below this a length counts as zero.
EPS = 1e-12


def norm(v: np.ndarray) -> np.ndarray:
    """Row lengths (N,) of vectors (N, 2)."""
    return np.hypot(v[:, 0], v[:, 1])


def within(v: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Velocities (N, 2) [m/s] scaled into |v| <= vmax (N,); non-finite rows become 0."""
    s = norm(v)
    ok = np.isfinite(s)
    scale = vmax / np.maximum(np.where(ok, s, 1.0), np.maximum(vmax, 1e-12))
    return np.where(ok[:, None], v * scale[:, None], 0.0)


def finite(v: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(v)`` (NaN -> 0, +-inf -> the largest finite floats), without its cost when every value
    is finite already (the usual case: ``v`` itself is returned, not a copy; do not write into it).

    >>> finite(np.array([1.0, np.nan])).tolist(), finite(np.array([2.0])).tolist()
    ([1.0, 0.0], [2.0])
    """
    return v if np.isfinite(v).all() else np.nan_to_num(v)
