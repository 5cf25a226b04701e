"""Arrive beside a walker: a robot held just off its goal by a moving obstacle's repulsion has arrived.

The attraction of eq. 1-2 is ``xi * d`` near the goal, so it fades to 0 there, while eq. 3-7's repulsion of
a moving obstacle reaches far ahead of it: the range is an ellipse with the obstacle at a focus and its
centre ``k1 * |v|`` ahead (eq. 5-7; 7.5 m for a person at 1.5 m/s with the default k1 = 5). A robot whose
goal lies in or beside a walkers' lane is then balanced a few centimetres outside ``goal_tolerance``
(0.1 m) by a walker still 4-7 m away, and before it settles the next walker pushes it further off: it
dances round its goal and never arrives. Measured in `lodestar bench traffic --only lifelong --robots 60
--duration 600 --obstacles 8 --maps narrow` (seed 1, coordination on, docs/obstacles.md "Walker runs' 30 s
windows, classified"): 8 of the run's 21 windows of 30 s without progress were robots within 2 m (median)
of their goal, 1-7.5 s of each window within 0.25 m of it (r040: 0.11-0.12 m for a second, a walker 6 m
away).

The rule: a navigating robot within ``track_goal_tolerance`` of its goal (default 0.25 m, the xy goal
tolerance of ROS 2 Nav2's ``SimpleGoalChecker``), inside a moving obstacle's repulsive range (rho < rho0
of eq. 5-7 for the elliptic and predictive modes, b for the classic ones) and whose total force (eq. 1-7
and the walls') no longer points towards its goal (held or pushed off it) has reached its goal. A robot
still closing on its goal goes on to ``goal_tolerance`` as before.
It then parks there like any robot on its goal (command 0, the safety layer still stepping it aside from
whatever would hit it, `planning.safety`), and the repulsion cannot push it off any more. Robots are not
counted (only tracks, the owner -1 obstacles), so without moving obstacles nothing changes; nor with the
safety layer off (the paper's modes as published).

A stage of `planning.control.pipeline.step` (``arrival``, after ``forces``, before ``command``, which then
gives the arrived robots no command): the one control law of the simulator and the Zenoh node.
Stateless (the state's ``reached`` keeps it, as for any arrival); vectorised over the robot-track pairs.
World frame, metres, m/s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planning import apf

if TYPE_CHECKING:
    from planning.control.pipeline import Tick

__all__ = ["arrival", "held_off_goal"]


def held_off_goal(pos: np.ndarray, rad: np.ndarray, to_goal: np.ndarray, goal: np.ndarray,
                  force: np.ndarray, active: np.ndarray, elliptic: np.ndarray, ii: np.ndarray, jj: np.ndarray,
                  opos: np.ndarray, ovel: np.ndarray, orad: np.ndarray, owner: np.ndarray, *,
                  tolerance: float, k1: float, b: float) -> np.ndarray:
    """Which robots are within ``tolerance`` of their goal and inside a moving obstacle's repulsive range.

    Parameters
    ----------
    pos : ndarray (N, 2)
        Robot positions [m].
    rad, to_goal : ndarray (N,)
        Radii and distances to the goal (the path's last waypoint) [m].
    goal, force : ndarray (N, 2)
        The goals [m]; each robot's total force (attraction, repulsion, escape, walls; any scale).
    active, elliptic : ndarray (N,) bool
        Navigating robots; robots with eq. 7's elliptic range (else the fixed range ``b``).
    ii, jj : ndarray (P,) int
        Robot-obstacle pairs (robot ii[k], obstacle jj[k] of ``opos``).
    opos, ovel : ndarray (O, 2)
        Obstacle positions [m] and velocities [m/s].
    orad, owner : ndarray (O,)
        Obstacle radii [m]; the robot each obstacle is (-1: a track).
    tolerance : float
        Distance to the goal [m] within which such a robot has arrived.
    k1, b : float
        Eq. 5-7's velocity gain [s] and a still obstacle's range [m].

    Returns
    -------
    ndarray (N,) bool
    """
    closing = np.einsum("nk,nk->n", force, goal - pos) > 0.0
    near = active & (to_goal <= tolerance) & ~closing
    out = np.zeros(len(pos), bool)
    if not np.count_nonzero(near) or not len(ii):
        return out
    sel = (owner[jj] < 0) & near[ii]
    if not np.count_nonzero(sel):
        return out
    i, j = ii[sel], jj[sel]
    rel = pos[i] - opos[j]
    rho = np.hypot(rel[:, 0], rel[:, 1]) - rad[i] - orad[j]
    rho0 = np.where(elliptic[i], apf.elliptic_rho0(rel, ovel[j], k1=k1, b=b), b)
    out[i[rho < rho0]] = True
    return out


def arrival(c: Tick) -> None:
    """The ``arrival`` stage: robots held just off their goal by a moving obstacle have reached it.

    Reads ``active``, ``to_goal``, ``ell_r``, the pairs and the forces; sets ``reached`` and clears
    ``active`` and the forces of the robots that arrive so (the command then leaves them parked).
    """
    p = c.p
    if not (p.safety and c.m and c.n) or p.track_goal_tolerance <= p.goal_tolerance:
        return
    # the common tick: nobody near a goal
    if not np.count_nonzero(c.active & (c.to_goal <= p.track_goal_tolerance)):
        return
    rows = np.arange(c.n)
    goal = c.robots.waypoints[rows, np.maximum(c.robots.n_waypoints - 1, 0)]
    force = c.f_att + c.f_rep + c.f_esc + c.f_static
    held = held_off_goal(c.pos, c.rad, c.to_goal, goal, force, c.active, c.ell_r, c.ii, c.jj, c.opos, c.ovel,
                         c.orad, c.owner, tolerance=p.track_goal_tolerance, k1=p.k1, b=p.b)
    if not np.count_nonzero(held):
        return
    c.reached = c.reached | held
    c.active = c.active & ~held
    for name in ("f_att", "f_rep", "f_esc", "f_static"):
        f = getattr(c, name).copy()
        f[held] = 0.0
        setattr(c, name, f)
