"""Latency compensation: each robot's reported pose predicted forward to the moment its next command acts.

The control law (`planning.control.pipeline.step`, its safety layer `planning.safety`) assumes the positions
it is given are the robots' positions when its command starts to act, as they are in the scenario simulator
(synchronous: pose, step, command, integrate). A live robot's pose reaches the Zenoh node one transport hop
after it was measured, waits up to one tick in the node's inbox, and the command computed from it reaches the
robot a compute time and a hop later, where it acts from the robot's next control cycle: meanwhile the robot
keeps moving under its previous command. With two robots closing at 2 x 0.4 m/s, 50-100 ms of that is
40-80 mm, more than the safety layer's 0.05 m gaps (docs/traffic-rounds.md, "Live").

`predict_poses` is the classic dead-time compensation (the prediction step of a Smith predictor, O. J. M.
Smith, "Closer control of loops with dead time", Chem. Eng. Progress 53, 1957): each pose is advanced at the
velocity the robot reported over the horizon ``age + delay``, where ``age`` is the time since the node
received the pose (its own monotonic clock: no clock sync with the robots needed) and ``delay`` the expected
time until the command acts. A constant-velocity prediction over at most a few ticks is what the safety
layer's half-planes already assume about the robot within one tick. The simulator passes no latency, so
simulated runs and their figures are unchanged.

Frames and units: world frame; metres, m/s, seconds.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["MAX_HORIZON_S", "predict_poses"]

#: Longest prediction [s]: an older pose is advanced by this much only (the node calls a robot stale after
#: ``pose_timeout_s`` anyway; extrapolating a pose from a stalled transport far ahead is a guess).
MAX_HORIZON_S = 0.25


def predict_poses(poses: np.ndarray, age_s: np.ndarray | float, delay_s: float,
                  max_horizon_s: float = MAX_HORIZON_S) -> np.ndarray:
    """Poses advanced at their reported velocity to the moment their robots' commands will act.

    Parameters
    ----------
    poses : ndarray, shape (N, 5)
        Rows ``[x, y, yaw, vx, vy]`` as the robots reported them: position [m], heading [rad], velocity
        [m/s], world frame.
    age_s : ndarray, shape (N,), or float
        Time since each pose was received [s], on the receiver's clock (negative values count as 0).
    delay_s : float
        Expected time from now until the command computed from these poses acts on the robots [s]
        (compute, transport, the robot's wait for its next control cycle); 0 with ``age_s`` 0 returns the
        poses unchanged (the simulator's case).
    max_horizon_s : float, optional
        Cap on each robot's horizon ``age + delay`` [s].

    Returns
    -------
    ndarray, shape (N, 5)
        A new array: ``x + vx h, y + vy h`` with ``h = clip(age + delay, 0, max_horizon_s)``; heading and
        velocity as reported (a pose carries no yaw rate; a differential-drive robot turns at most
        ``max_yaw_rate h``, 0.19 rad over the cap at 0.75 rad/s, and its velocity vector already points
        where it moves).

    Raises
    ------
    ValueError
        ``poses`` not of shape (N, 5), ``age_s`` of another length, or a non-finite or negative delay/cap.
    """
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 5:
        raise ValueError(f"poses must have shape (N, 5) [x, y, yaw, vx, vy], got {p.shape}")
    if not (np.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f"delay_s must be a finite number >= 0 [s], got {delay_s!r}")
    if not (np.isfinite(max_horizon_s) and max_horizon_s >= 0.0):
        raise ValueError(f"max_horizon_s must be a finite number >= 0 [s], got {max_horizon_s!r}")
    age = np.broadcast_to(np.asarray(age_s, dtype=np.float64), (len(p),)) if np.ndim(age_s) == 0 \
        else np.asarray(age_s, dtype=np.float64)
    if age.shape != (len(p),):
        raise ValueError(f"age_s must be a number or have shape ({len(p)},), got {age.shape}")
    # one compiled loop: the arithmetic of np.clip(np.nan_to_num(age, nan=0.0) + delay_s, 0, cap) and
    # out[:, 0:2] += p[:, 3:5] * h, bit for bit (tests/planning/test_latency.py)
    return _advance(np.ascontiguousarray(p), np.ascontiguousarray(age), float(delay_s), float(max_horizon_s))


@numba.njit(cache=True, nogil=True)
def _advance(p, age, delay, cap):  # pragma: no cover - compiled
    """Rows ``[x, y, yaw, vx, vy]`` (N, 5) advanced by ``h = clip(age + delay, 0, cap)`` [s] each (a NaN age
    counts 0, an infinite one the largest float of its sign, as ``np.nan_to_num``)."""
    out = p.copy()
    big = 1.7976931348623157e308
    for i in range(p.shape[0]):
        a = age[i]
        if a != a:
            a = 0.0
        elif a == np.inf:
            a = big
        elif a == -np.inf:
            a = -big
        h = a + delay
        h = h if (h >= 0.0 or h != h) else 0.0  # np.clip: maximum, then minimum
        h = h if (h <= cap or h != h) else cap
        out[i, 0] = p[i, 0] + p[i, 3] * h
        out[i, 1] = p[i, 1] + p[i, 4] * h
    return out
