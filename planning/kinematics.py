"""Robot kinematics: one integration step for holonomic and differential-drive discs.

Shared by the scenario simulator (`planning.simulate`) and the simulated robots
of ``clients/``, so a simulated robot moves the same way everywhere.

Frames and units: world frame (docs/architecture.md section 2), positions in metres, yaw in
radians counter-clockwise from +x, velocities in m/s, yaw rates in rad/s,
times in seconds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["KinematicState", "integrate", "heading_command"]


class KinematicState(NamedTuple):
    """Robot states after one step (a named tuple: ``pos, yaw, vel = integrate(...)``).

    Attributes
    ----------
    pos : ndarray of shape (N, 2)
        World position [m].
    yaw : ndarray of shape (N,)
        Heading [rad], wrapped to (-pi, pi].
    vel : ndarray of shape (N, 2)
        World velocity [m/s] held during the step.
    """

    pos: np.ndarray
    yaw: np.ndarray
    vel: np.ndarray


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


def _per_robot(value, n: int, name: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    arr = np.full(n, float(arr)) if arr.ndim == 0 else arr.reshape(n)
    if np.isnan(arr).any() or (arr < 0).any():
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return arr


def integrate(
    pos: np.ndarray,
    yaw: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    dt: float,
    *,
    diff_drive: np.ndarray | bool = False,
    max_speed: np.ndarray | float | None = None,
    max_accel: np.ndarray | float | None = None,
    max_yaw_rate: np.ndarray | float | None = None,
) -> KinematicState:
    """Advance N robots by one step of ``dt`` under a held command.

    Parameters
    ----------
    pos : ndarray of shape (N, 2)
        World position [m].
    yaw : ndarray of shape (N,)
        Heading [rad].
    vel : ndarray of shape (N, 2)
        World velocity [m/s] before the step (used by the acceleration limit).
    cmd : ndarray of shape (N, 2)
        Row n is the world velocity ``(vx, vy)`` [m/s] for a holonomic robot,
        or ``(v, w)`` (forward speed [m/s], yaw rate [rad/s]) for a
        differential-drive robot.
    dt : float
        Step [s], > 0.
    diff_drive : ndarray of shape (N,) of bool, or bool
        True where the robot is differential-drive.
    max_speed : float or ndarray of shape (N,), optional
        Speed limit [m/s] (|(vx, vy)| for holonomic, |v| for diff-drive).
    max_accel : float or ndarray of shape (N,), optional
        Limit on the change of velocity [m/s^2] (vector change for holonomic,
        change of v for diff-drive).
    max_yaw_rate : float or ndarray of shape (N,), optional
        Limit on |w| [rad/s] of differential-drive robots.

    Returns
    -------
    KinematicState
        New ``pos``, ``yaw`` and the ``vel`` held during the step.

    Notes
    -----
    Holonomic robots translate without turning (their yaw is kept). A
    differential-drive robot follows the exact unicycle arc for constant
    (v, w) over the step, so a pure rotation (v = 0) leaves it in place.

    Examples
    --------
    >>> p, y, v = integrate(np.zeros((2, 2)), np.zeros(2), np.zeros((2, 2)),
    ...                     np.array([[1.0, 0.0], [1.0, 0.0]]), 0.5,
    ...                     diff_drive=np.array([False, True]))
    >>> p.round(3).tolist(), v.round(3).tolist()
    ([[0.5, 0.0], [0.5, 0.0]], [[1.0, 0.0], [1.0, 0.0]])
    """
    pos = np.asarray(pos, dtype=float).reshape(-1, 2)
    n = len(pos)
    yaw = np.asarray(yaw, dtype=float).reshape(n)
    vel = np.asarray(vel, dtype=float).reshape(n, 2)
    cmd = np.asarray(cmd, dtype=float).reshape(n, 2)
    dt = float(dt)
    if not dt > 0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    dd = np.asarray(diff_drive, dtype=bool)
    dd = np.full(n, bool(dd)) if dd.ndim == 0 else dd.reshape(n)
    vmax = _per_robot(max_speed, n, "max_speed")
    amax = _per_robot(max_accel, n, "max_accel")
    wmax = _per_robot(max_yaw_rate, n, "max_yaw_rate")

    new_pos = pos.copy()
    new_yaw = yaw.copy()
    new_vel = vel.copy()

    h = ~dd
    if h.all():
        u = cmd
        if vmax is not None:
            s = np.hypot(u[:, 0], u[:, 1])
            u = u * np.minimum(1.0, vmax / np.maximum(s, 1e-12))[:, None]
        if amax is not None:
            du = u - vel
            s = np.hypot(du[:, 0], du[:, 1])
            u = vel + du * np.minimum(1.0, amax * dt / np.maximum(s, 1e-12))[:, None]
        return KinematicState(pos + u * dt, yaw.copy(), u)
    if h.any():
        u = cmd[h]
        if vmax is not None:
            s = np.hypot(u[:, 0], u[:, 1])
            scale = np.minimum(1.0, vmax[h] / np.maximum(s, 1e-12))
            u = u * scale[:, None]
        if amax is not None:
            du = u - vel[h]
            s = np.hypot(du[:, 0], du[:, 1])
            lim = amax[h] * dt
            scale = np.minimum(1.0, lim / np.maximum(s, 1e-12))
            u = vel[h] + du * scale[:, None]
        new_vel[h] = u
        new_pos[h] = pos[h] + u * dt

    if dd.any():
        v = cmd[dd, 0].copy()
        w = cmd[dd, 1].copy()
        th = yaw[dd]
        if vmax is not None:
            v = np.clip(v, -vmax[dd], vmax[dd])
        if amax is not None:
            v0 = vel[dd, 0] * np.cos(th) + vel[dd, 1] * np.sin(th)
            v = np.clip(v, v0 - amax[dd] * dt, v0 + amax[dd] * dt)
        if wmax is not None:
            w = np.clip(w, -wmax[dd], wmax[dd])
        th1 = th + w * dt
        small = np.abs(w) < 1e-9
        ws = np.where(small, 1.0, w)
        dx = np.where(small, v * np.cos(th) * dt, v / ws * (np.sin(th1) - np.sin(th)))
        dy = np.where(small, v * np.sin(th) * dt, -v / ws * (np.cos(th1) - np.cos(th)))
        new_pos[dd] = pos[dd] + np.stack([dx, dy], axis=1)
        new_yaw[dd] = _wrap(th1)
        new_vel[dd] = np.stack([v * np.cos(th1), v * np.sin(th1)], axis=1)

    return KinematicState(new_pos, new_yaw, new_vel)


def heading_command(
    desired: np.ndarray,
    yaw: np.ndarray,
    *,
    k_heading: float,
    max_yaw_rate: float | np.ndarray,
) -> np.ndarray:
    """Turn desired world velocities into differential-drive (v, w) commands.

    Parameters
    ----------
    desired : ndarray of shape (N, 2)
        Desired world velocity [m/s].
    yaw : ndarray of shape (N,)
        Current heading [rad].
    k_heading : float
        Proportional heading gain [1/s]: w = k_heading * heading error.
    max_yaw_rate : float or ndarray of shape (N,)
        Limit on |w| [rad/s].

    Returns
    -------
    ndarray of shape (N, 2)
        (v [m/s], w [rad/s]); v = |desired| * cos(error) when the error is
        below 90 degrees, else 0 (turn in place first).

    Examples
    --------
    >>> heading_command(np.array([[0.0, 1.0]]), np.zeros(1), k_heading=2.0,
    ...                 max_yaw_rate=1.0).round(3).tolist()
    [[0.0, 1.0]]
    """
    desired = np.asarray(desired, dtype=float).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=float).reshape(len(desired))
    speed = np.hypot(desired[:, 0], desired[:, 1])
    target = np.arctan2(desired[:, 1], desired[:, 0])
    err = np.where(speed > 1e-9, _wrap(target - yaw), 0.0)
    w = np.clip(k_heading * err, -np.asarray(max_yaw_rate), np.asarray(max_yaw_rate))
    v = speed * np.maximum(np.cos(err), 0.0)
    return np.stack([v, w], axis=1)
