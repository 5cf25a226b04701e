"""Closed-loop replay of the safety layer alone on a scene cut from a walker run (the narrow map).

Each robot keeps its mode's command, `planning.safety.safe_commands` makes it safe, the robot drives the
safe command (holonomic, the simulator's integration; with ``accel`` the step's acceleration limit
applies first) and the walkers walk on at constant velocity.
"""

from __future__ import annotations

import numpy as np

from planning import safety
from planning.controller import ControllerParams, RobotBatch, Tracks, static_field
from planning.warehouse import generate_warehouse

DT = 0.05
RADIUS = 0.25


def replay(scene: np.ndarray, walkers: np.ndarray, names: list[str], seconds: float, *,
           accel: bool, params: ControllerParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robot positions (T, N, 2) and walker positions (T, W, 2) [m] over ``seconds``.

    ``scene`` rows are x, y [m], vx, vy [m/s] (the layer's input), ux, uy [m/s] (the mode's command);
    ``walkers`` rows x, y [m], vx, vy [m/s]; ``names`` the walkers' track ids; ``params`` the layer's
    (default: the predictive mode's defaults)."""
    grid = generate_warehouse(1, aisle_width=0.9, cross_aisles=3).grid  # bench.traffic's narrow map
    field = static_field(grid)
    p = ControllerParams(mode="predictive") if params is None else params
    n = len(scene)
    pos, vel, u = scene[:, :2].copy(), scene[:, 2:4].copy(), scene[:, 4:6].copy()
    wpos = walkers[:, :2].copy()
    traj, wtraj = [pos.copy()], [wpos.copy()]
    lim = p.max_accel * DT
    for _ in range(int(round(seconds / DT))):
        robots = RobotBatch(pos, vel, np.zeros(n), radius=np.full(n, RADIUS), max_speed=np.full(n, 0.5),
                            diff_drive=np.zeros(n, bool), waypoints=np.zeros((n, 1, 2)),
                            n_waypoints=np.zeros(n, np.int64), remaining=np.zeros((n, 1)),
                            failed=np.zeros(n, bool), key=np.arange(n))
        tracks = Tracks(wpos.copy(), walkers[:, 2:].copy(), np.full(len(walkers), 0.3), names)
        cmd, _, _ = safety.safe_commands(p, robots, vel, u, np.ones(n, bool), tracks, field, DT)
        if accel:
            du = cmd - vel
            dn = np.hypot(du[:, 0], du[:, 1])
            vel = vel + du * np.minimum(1.0, lim / np.maximum(dn, 1e-12))[:, None]
        else:
            vel = cmd
        pos = pos + vel * DT
        wpos = wpos + walkers[:, 2:] * DT
        traj.append(pos.copy())
        wtraj.append(wpos.copy())
    return np.array(traj), np.array(wtraj)


def closest_robots(traj: np.ndarray) -> float:
    """The smallest distance between two robots' centres over a replay [m]."""
    d = traj[:, :, None, :] - traj[:, None, :, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    n = traj.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    return float(dist.min())
