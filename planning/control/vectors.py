"""Small vector helpers of the control law: row norms and the speed clamp, over (N, 2) arrays [m, m/s]."""

from __future__ import annotations

import numpy as np

__all__ = ["EPS", "norm", "within"]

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
