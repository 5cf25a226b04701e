"""Give way to the right instead of pushing: a robot does not drive on into a robot it carries backwards.

The safety layer (`planning.safety`) takes robot pairs reciprocally, ORCA-style (van den Berg, Guy, Lin and
Manocha, "Reciprocal n-body collision avoidance", ISRR 2011): each robot's half-plane is built around the
pair's *current* velocities. Once a robot B that wants to come towards robot A is moving away from A at A's
speed, their relative velocity is zero, A's constraint allows A's preferred velocity, and B's keeps B from
slowing down: A pushes B backwards, at full speed, for as long as A's path goes B's way. van den Berg et al.
(section 5.2) note that the optimisation velocity is a choice and that the current velocity makes dense
crowds unresponsive; Guy et al. ("ClearPath", SCA 2009) and the social-force model's give-way behaviour
(Helbing and Molnar, Phys. Rev. E 51, 1995) have the robot that meets another head-on yield rather than
drive through. Measured in 60-robot lifelong runs on the bundled warehouse without coordination
(docs/crowd.md): robots carried 4-11 m backwards down a two-way aisle in front of another robot, pushed out
of their cross aisle at a rack end, until their 30 s without progress.

The rule, per robot pair (i, j) in range, both navigating: j is within ``give_way_gap`` of i (between the
discs), i's command closes on j, j's measured velocity moves it away from i faster than `AWAY_SPEED` and
j's attraction points back towards i (within `AGAINST_COS` of the line of centres): i is pushing j. Then the
component of i's command towards j is turned to i's right of the line of centres (same speed; its other
sideways part stays): i steps aside and passes j on its right, the passing side of the keep-right bias
(`planning.evasion.keep_right`) and of the traffic rule, and j is no longer carried. Where a wall or
another robot is on i's right, the safety layer stops that part and the pair stands; the progress checker's
replanning (`planning.parked`) or the fleet coordination decides. Dropping the part instead of turning it
left such pairs standing face to face (docs/crowd.md: more 30 s stalls than without the stage).
Stateless: nothing is kept between ticks.

**Off by default** (``ControllerParams.give_way``): in the 30-minute lifelong runs it removed the carried
robots but not the stalls, which moved to crowds at rack ends, and with fleet coordination on it added
30 s stalls (docs/crowd.md has the figures). It stays for scenes like the tested one and for measurement.

A stage of `planning.control.pipeline.step` (``give_way``, before ``safety``): the one control law of the
simulator and the Zenoh node; only with ``give_way`` and the safety layer on (where robots do not repel each
other, ``robot_repulsion`` 0). Vectorised over the pairs. World frame; metres, m/s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from planning.control.pipeline import Tick

__all__ = ["AGAINST_COS", "AWAY_SPEED", "give_way", "pushing"]

#: j moves away from i faster than this [m/s] along the line of centres: it is being carried.
AWAY_SPEED = 0.05
#: ... and its attraction points towards i within acos(AGAINST_COS) of the line of centres (60 degrees).
AGAINST_COS = 0.5


def pushing(pos: np.ndarray, rad: np.ndarray, u: np.ndarray, vel: np.ndarray, f_att: np.ndarray,
            active: np.ndarray, i: np.ndarray, j: np.ndarray, gap: float) -> np.ndarray:
    """Which robot pairs (i, j) are i pushing j backwards (module doc).

    Parameters
    ----------
    pos, u, vel, f_att : ndarray (N, 2)
        Positions [m], commands so far [m/s], measured velocities [m/s], attractions (any scale).
    rad : ndarray (N,)
        Radii [m].
    active : ndarray (N,) bool
        Navigating robots.
    i, j : ndarray (P,) int
        Robot pairs (robot indices, i != j).
    gap : float
        Largest gap [m] between the discs at which i is said to push j.

    Returns
    -------
    ndarray (P,) bool
    """
    rel = pos[j] - pos[i]
    d = np.hypot(rel[:, 0], rel[:, 1])
    e = rel / np.maximum(d, 1e-9)[:, None]
    closing = np.einsum("pk,pk->p", u[i], e)
    away = np.einsum("pk,pk->p", vel[j], e)
    aj = f_att[j]
    naj = np.hypot(aj[:, 0], aj[:, 1])
    towards_i = -np.einsum("pk,pk->p", aj, e)
    return (active[i] & active[j] & (d - rad[i] - rad[j] < gap) & (closing > 0.0) & (away > AWAY_SPEED)
            & (towards_i > AGAINST_COS * naj) & (naj > 1e-9))


def give_way(c: Tick) -> None:
    """The ``give_way`` stage: a robot pushing another backwards turns its command's part towards it to its
    right.

    Reads ``u``, ``f_att``, ``active``, the pairs ``ii``, ``jj`` and ``owner``; replaces ``u`` of the robots
    that give way and sets ``giving_way`` (N,) bool.
    """
    p, n = c.p, c.n
    c.giving_way = np.zeros(n, bool)
    if not (p.give_way and p.safety) or not n or not len(c.ii):
        return
    rob = c.owner[c.jj] >= 0
    if not np.count_nonzero(rob):
        return
    i, j = c.ii[rob], c.owner[c.jj[rob]]
    push = pushing(c.pos, c.rad, c.u, c.vel, c.f_att, c.active, i, j, p.give_way_gap)
    if not np.count_nonzero(push):
        return
    i, j = i[push], j[push]
    rel = c.pos[j] - c.pos[i]
    e = rel / np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-9)[:, None]
    u = c.u.copy()
    for _ in range(2):  # a robot pushing two robots loses both parts (two passes settle it)
        closing = np.einsum("pk,pk->p", u[i], e)
        # per robot, its pair closing fastest
        order = np.lexsort((-closing, i))
        first = np.ones(len(order), bool)
        first[1:] = i[order][1:] != i[order][:-1]
        q = order[first]
        q = q[closing[q] > 0.0]
        if not len(q):
            break
        # the part towards j turns to i's right of the line of centres: i steps aside and passes j on
        # its right (the passing side of keep_right and of the traffic rule), instead of carrying j
        right = np.stack([e[q, 1], -e[q, 0]], axis=1)
        u[i[q]] += closing[q, None] * (right - e[q])
    c.u = u
    c.giving_way[i] = True
