"""Moving obstacles (walkers) as the coordinator sees them: the way each sweeps, and who it holds up.

The local controller has always been given the moving-obstacle tracks (people, forklifts: `Tracks`); the
coordinator now gets the same tracks with the robots' positions (`Coordinator.update`'s ``obstacles``, from
the simulator `planning.traffic.sim` and the node `service.coordination` alike), so its open-floor jam rule
(`planning.traffic.jams`) can tell a robot held up by a walker from one jammed among robots:

- a track's **way** is its disc carried along its velocity over ``horizon`` seconds (constant velocity,
  the prediction the controller's moving-obstacle repulsion also makes; Ge and Cui, "Dynamic motion
  planning for mobile robots using potential field method", Autonomous Robots 13, 2002), sampled every
  ``step`` metres: (Q, 2) centres and (Q,) radii (`ways`);
- a robot is **held up** by a walker when some disc of a way comes within ``near`` of its disc
  (`near_ways`), or crosses the band its path sweeps (`planning.traffic.jams.JamRule`): the controller
  yields to the walker, so the robot's lack of progress is no jam among robots and stepping others
  aside or re-planning its route does not help it;
- pockets (`JamRule._pocket`) are kept out of every way, as out of every robot's disc.

With no tracks (``None`` or none at all) nothing here is called: the coordinator behaves as without
the input, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["WalkerParams", "near_ways", "to_ways", "ways"]


@dataclass(frozen=True)
class WalkerParams:
    """How the coordinator reads moving obstacles (distances [m], times [s]).

    Attributes
    ----------
    horizon : float
        A track's way is where its disc goes over this long at its velocity (5 s: the controller's k1 of
        eq. 5-7, so the way reaches the centre of the walker's repulsive range, ``k1 * |v|`` ahead: 2.5 m
        at 0.5 m/s, 7.5 m at 1.5 m/s; the controller yields to the walker in there).
    step : float
        Spacing of the discs along a way (0.25 m: under the robots' radius, so the sampled way covers
        the swept one within a few centimetres).
    near : float
        A robot whose disc comes this close to a way's disc is held up by that walker (1.0 m: beside the
        way, within the repulsive range's half-width for a walker at 0.5 m/s).
    """

    horizon: float = 5.0
    step: float = 0.25
    near: float = 1.0


def ways(obstacles: Any, params: WalkerParams) -> tuple[np.ndarray, np.ndarray]:
    """The discs the tracks ``obstacles`` (``pos`` (M, 2) [m], ``vel`` (M, 2) [m/s], ``radius`` (M,) [m]:
    a `planning.control.batch.Tracks`) sweep over ``params.horizon`` [s]: centres (Q, 2) [m], world frame,
    and radii (Q,) [m]; a still track is its one disc."""
    pos = np.asarray(obstacles.pos, np.float64).reshape(-1, 2)
    vel = np.asarray(obstacles.vel, np.float64).reshape(-1, 2)
    rad = np.broadcast_to(np.asarray(obstacles.radius, np.float64), (len(pos),))
    centres, radii = [], []
    for q, v, r in zip(pos, vel, rad, strict=True):
        n = max(1, math.ceil(float(np.hypot(*v)) * params.horizon / params.step)) + 1
        s = np.linspace(0.0, params.horizon, n)[:, None]
        centres.append(q[None] + s * v[None])
        radii.append(np.full(n, float(r)))
    if not centres:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(centres), np.concatenate(radii)


def near_ways(P: np.ndarray, R: np.ndarray, W: np.ndarray, RW: np.ndarray, near: float) -> np.ndarray:
    """(N,) bool: robot disc ``R[k]`` [m] at ``P[k]`` (N, 2) [m] within ``near`` [m] of some way disc
    ``RW[q]`` at ``W[q]`` (Q, 2) [m] (`ways`)."""
    if len(W) == 0 or len(P) == 0:
        return np.zeros(len(P), bool)
    d = np.hypot(P[:, None, 0] - W[None, :, 0], P[:, None, 1] - W[None, :, 1])
    return (d - R[:, None] - RW[None, :] < near).any(axis=1)


def to_ways(pts: np.ndarray, W: np.ndarray, RW: np.ndarray) -> float:
    """Least gap [m] between the polyline ``pts`` (M, 2) [m] (a point if M = 1) and the way discs ``W``
    (Q, 2) [m] of radii ``RW`` (Q,) [m] (inf without discs)."""
    if len(W) == 0:
        return math.inf
    from planning.traffic.jams import _dist_to_polyline
    return float((_dist_to_polyline(W, pts) - RW).min())
