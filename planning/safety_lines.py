"""The safety layer's neighbour half-planes: velocity obstacles of robots and tracks, and the contact rule.

`planning.safety` solves, per robot, a 2-D program over half-planes; this module writes the rows that
come from a neighbour (the walls' rows are `planning.safety._walls`). A line k is row k of an (K, 4)
array: a point (x, y) and a unit direction (dx, dy); the feasible side is on its left:
det(d, p - v) <= 0.

- `_vo_line`: the truncated velocity obstacle (Fiorini and Shiller, "Motion planning in dynamic
  environments using velocity obstacles", IJRR 17(7), 1998) of a neighbour over a horizon tau, as ORCA's
  half-plane (van den Berg, Guy, Lin, Manocha, "Reciprocal n-body collision avoidance", ISRR 2011): the
  robot takes ``resp`` of the smallest change of the relative velocity out of it (0.5 against a driving
  robot; 1 against a parked robot or a track, a non-reactive agent).
- **Tracks: pass on your own side, never cut across in front** (``own`` of `_vo_line`). ORCA's line
  is the one through the *nearest* point of the VO's boundary. Against a track that is the leg on the
  side the relative velocity happens to point, or the truncation arc; for a walker faster than the robot
  both go wrong (docs/obstacles.md "Robots raced the walkers"): a robot beside a lane, moving a little
  towards it, got the leg that crosses the walker's path ahead of it (the head-on rule also sent a robot
  overtaken from behind to its right leg, across the lane), and a robot ahead of the walker in its lane
  got the arc, "close slower", i.e. outrun it, which a 0.5 m/s robot cannot do against 1.5 m/s. So while a
  track closes and the relative velocity lies in its cone, the line is the leg on the robot's own side of
  the track's line of travel: the robot steps out of the walker's lane on the side it is on, or waits
  beside it and crosses behind. A leg is a supporting line of the whole (convex) cone, so the half-plane
  still excludes the truncated VO: safe, only more demanding than the nearest one.
- `_contact_line`: the wall rule applied to a robot pair (docs/obstacles.md "A walker pushed one robot
  into another").

World frame; metres, m/s, seconds.

These kernels are compiled into `planning.safety._solve`, and numba's on-disk cache (``cache=True``)
keys ``_solve`` on safety.py's own source stamp only. After editing this file, touch
``planning/safety.py`` (or delete its ``__pycache__/safety.*.nb[ic]``), or a cached ``_solve`` keeps
running the old lines.
"""

from __future__ import annotations

import math

import numba

__all__ = ["LEAD_SPEED", "STANDING_SPEED", "contact_bound"]

_EPS = 1e-9
#: A track slower than this [m/s] stands: it has no line of travel, so no own side (`track_side`;
#: `planning.evasion.evade` the same)
STANDING_SPEED = 0.01
#: Within the gap (but not in contact) the layer restores it in this time [s], not in one tick.
_RECOVER_S = 0.5
#: A robot leads another (`contact_bound`) only while it drives away from it faster than this [m/s];
#: slower, the pair shares the closing, so a robot at rest head-on with another in a one-lane aisle can
#: still be pushed back
LEAD_SPEED = 0.1
#: Sine of the angle between the approach and the line of centres below which a meeting is head-on.
_HEAD_ON = 0.1


@numba.njit(cache=True, nogil=True, inline="always")
def _det(ax, ay, bx, by):  # pragma: no cover - compiled
    return ax * by - ay * bx


@numba.njit(cache=True, nogil=True)
def _halfplane(L, k, nx, ny, b):  # pragma: no cover - compiled
    """Write line k as the half-plane v . n <= b (n a unit vector)."""
    L[k, 0] = b * nx
    L[k, 1] = b * ny
    L[k, 2] = -ny
    L[k, 3] = nx

@numba.njit(cache=True, nogil=True, inline="always")
def _circle_exit(cx, cy, radius):  # pragma: no cover - compiled
    """Line direction and the smallest change u of the relative velocity out of a disc of ``radius`` [m/s].

    (cx, cy): the relative velocity minus the disc's centre (p / tau, or p / dt in contact); the
    half-plane's line is tangent to the disc where the ray from its centre through the velocity leaves it.
    """
    cl = math.sqrt(cx * cx + cy * cy)
    if cl < _EPS:
        cl = _EPS
    ux, uy = cx / cl, cy / cl
    s = radius - cl
    return uy, -ux, s * ux, s * uy


@numba.njit(cache=True, nogil=True, inline="always")
def _leg(rx, ry, wx, wy, R, dist2, left):  # pragma: no cover - compiled
    """A leg of the velocity obstacle's cone (apex 0, axis the relative position r, half-angle asin(R/|r|)):
    its unit direction (the left leg when ``left``, else the right one, walking the leg outwards) and the
    smallest change of the relative velocity w onto it, (dirx, diry, gx, gy)."""
    leg = math.sqrt(max(dist2 - R * R, 0.0))
    if left:
        dirx = (rx * leg - ry * R) / dist2
        diry = (rx * R + ry * leg) / dist2
    else:
        dirx = -(rx * leg + ry * R) / dist2
        diry = -(-rx * R + ry * leg) / dist2
    dp2 = wx * dirx + wy * diry
    return dirx, diry, dp2 * dirx - wx, dp2 * diry - wy


@numba.njit(cache=True, nogil=True)
def _vo_line(L, k, rx, ry, wx, wy, R, R_contact, tau, dt, resp, vx, vy, own=0.0):  # pragma: no cover
    """Write line k: the ORCA / VO half-plane against one neighbour.

    (rx, ry): neighbour minus robot position [m]; (wx, wy): robot minus
    neighbour velocity [m/s]; R: combined radius with the gap (R_contact:
    without); the robot takes
    ``resp`` of the avoidance (0.5 reciprocal, 1 full) from its velocity (vx, vy).
    ``own`` (a track: `track_side`; 0 for a robot): where the relative velocity meets the VO within
    ``tau`` (time to collision) or is head-on, the line is the leg that passes the track on that side
    (> 0: the leg rotated counter-clockwise from the line of centres), not the nearest boundary.
    """
    dist2 = rx * rx + ry * ry
    if dist2 <= R * R:
        resp = 1.0  # inside the gap the other may be pinned (by a wall, its own limits): all of it, each
    if R_contact * R_contact < dist2 <= R * R:
        # inside the gap but not in contact: no closer than halfway to contact within the horizon
        R = 0.5 * (R_contact + math.sqrt(dist2))
    R2 = R * R
    if dist2 > R2:
        inv = 1.0 / tau
        # relative velocity seen from the centre of the truncation disc at p / tau
        cx = wx - inv * rx
        cy = wy - inv * ry
        cc = cx * cx + cy * cy
        dp = cx * rx + cy * ry
        side = _det(rx, ry, cx, cy)
        # (nearly) head-on: the nearest boundary point would be on the arc, straight behind, and two robots
        # braking straight at each other deadlock. Both take the right leg instead: still a supporting
        # line of the (convex) truncated cone, so still safe, and the same choice in both robots' frames.
        # (side = det(r, w): the test is on the relative velocity w itself; a pair at rest, w = 0,
        # is not head-on: taking the leg through the current velocity there froze whole crowds)
        ww = wx * wx + wy * wy
        head_on = (ww > 1e-6 and wx * rx + wy * ry > 0.0
                   and abs(side) <= _HEAD_ON * math.sqrt(dist2 * ww))
        forced = False
        if own != 0.0:
            # a track: head-on, or a collision within the horizon (time to collision <= tau), takes the leg
            # on the robot's own side of the track's line of travel (module docstring)
            wr = wx * rx + wy * ry
            disc = wr * wr - ww * (dist2 - R2)
            forced = head_on or (wr > 0.0 and disc >= 0.0 and wr - math.sqrt(disc) <= tau * ww)
        if forced:
            dirx, diry, gx, gy = _leg(rx, ry, wx, wy, R, dist2, own > 0.0)
        elif dp < 0.0 and dp * dp > R2 * cc and not head_on:
            # nearest boundary point lies on the truncation arc
            dirx, diry, gx, gy = _circle_exit(cx, cy, R * inv)
        else:
            # nearest boundary point lies on a leg of the cone
            dirx, diry, gx, gy = _leg(rx, ry, wx, wy, R, dist2, side > 0.0 and not head_on)
    else:
        # in contact: get out of it within one tick
        inv = 1.0 / dt
        dirx, diry, gx, gy = _circle_exit(wx - inv * rx, wy - inv * ry, R * inv)
    L[k, 0] = vx + resp * gx
    L[k, 1] = vy + resp * gy
    L[k, 2] = dirx
    L[k, 3] = diry


@numba.njit(cache=True, nogil=True, inline="always")
def track_side(rx, ry, ox, oy):  # pragma: no cover - compiled
    """The leg of `_vo_line` that keeps a robot on its own side of a track's line of travel: +1, -1, or 0
    (the track stands, or the robot is on its line).

    (rx, ry): track minus robot position [m]; (ox, oy): the track's velocity [m/s]. The robot's offset
    from the line is e = -r + (r . o) o / |o|^2; the relative velocity turns towards e (passing the
    track on the robot's side) along the leg rotated counter-clockwise from r when det(r, e) > 0, and
    det(r, e) = (r . o) det(r, o) / |o|^2.
    """
    s = (rx * ox + ry * oy) * _det(rx, ry, ox, oy)
    if ox * ox + oy * oy <= STANDING_SPEED * STANDING_SPEED or abs(s) <= _EPS:
        return 0.0
    return 1.0 if s > 0.0 else -1.0


@numba.njit(cache=True, nogil=True)
def _contact_line(L, k, rx, ry, vx, vy, wx, wy, Rc, resp, vmax, ab, dt, hold, alead,
                  lead):  # pragma: no cover - compiled
    """Write line k, the robot-robot contact rule, if it can bind; returns the line count after it.

    The wall rule applied to a pair: the two robots may close at most at ``c = b(D)``, the speed
    from which they still stop before contact (`_wall_b`: held for ``hold`` [s], then braked), D
    [m] the free distance d - Rc (inside it, c = D / `_RECOVER_S` < 0: open it). Who takes the
    closing is `contact_bound`'s responsibility rule. n is the unit vector towards the neighbour;
    (rx, ry): neighbour minus robot position [m]; (vx, vy), (wx, wy): the robots' velocities [m/s];
    ``resp`` 0.5 when the neighbour drives (and runs this rule), 1 when it is parked; ``ab``
    [m/s^2] the robot's braking, ``alead`` [m/s^2] the hardest a driving neighbour can brake (the
    step's ``max_accel``); ``lead``: `contact_bound`'s responsibility rule on
    (`ControllerParams.safety_pair_responsibility`). It is written only where some velocity within
    ``vmax`` breaks it, so it costs nothing away from a neighbour.
    """
    d = math.sqrt(rx * rx + ry * ry)
    if d < _EPS:
        return k
    nx, ny = rx / d, ry / d
    b = contact_bound(vx * nx + vy * ny, wx * nx + wy * ny, d - Rc, resp, ab, dt, hold, alead, lead)
    if b >= vmax:
        return k
    _halfplane(L, k, nx, ny, b)
    return k + 1


@numba.njit(cache=True, nogil=True, inline="always")
def contact_bound(vn, wn, D, resp, ab, dt, hold, alead, lead):  # pragma: no cover - compiled
    """The contact rule's bound on a robot's speed towards a neighbour, ``v . n <= bound`` [m/s].

    ``vn``, ``wn``: the robot's and the neighbour's velocities along n, the unit vector from the robot
    to the neighbour [m/s]; ``D`` the free distance [m]; ``resp``, ``ab``, ``dt``, ``hold``, ``alead``
    as in `_contact_line`; ``lead`` False: every pair as the last case (off by default,
    `ControllerParams.safety_pair_responsibility`). Responsibility-Sensitive Safety's rule for a pair
    driving the same way along their line of centres (Shalev-Shwartz, Shammah, Shashua, "On a Formal
    Model of Safe and Scalable Self-driving Cars", 2017, the safe longitudinal distance and its
    responsibility):

    - **the robot behind** (``vn > 0``, ``wn > LEAD_SPEED``: both move towards +n, the one ahead faster than
      `LEAD_SPEED`, below which a robot stands for this rule) takes the whole closing, and
      keeps the distance its own braking needs against a leader that brakes as hard as it can: its
      stop (``hold`` at v, then braked at ``ab``) within D plus the leader's braking distance
      ``wn^2 / (2 alead)``: ``v . n <= b(D + wn^2 / (2 alead))``, never more than the constant-velocity
      rule with the whole closing, ``wn + b(D)``;
    - **the robot ahead** (``vn < -LEAD_SPEED``, ``wn < 0``) may brake to a stop along n, never back into
      the robot behind: its reciprocal bound, raised to 0;
    - any other pair (head-on, parting, a parked neighbour, ``resp`` 1) shares the closing as ORCA does
      (van den Berg et al. 2011): ``v . n <= vn + resp (b(D) - (vn - wn))``; two robots that both brake
      close at ``ab / resp``.

    A chain nose to tail (docs/obstacles.md "A robot chain brakes from its front") so stops from its
    front: under the reciprocal rule a robot with another 1 cm behind it could brake by only half what
    its own rule asked, so the chain braked each other slowly into the robot ahead. Below `LEAD_SPEED`
    the reciprocal rule still lets a robot push a standing one back (two at rest head-on in a one-lane
    aisle, each commanded through the other, froze without it).
    """
    c = _wall_b(D, ab, dt, hold)
    if lead and resp < 1.0 and vn > 0.0 and wn > LEAD_SPEED:
        return min(wn + c, _wall_b(D + wn * wn / (2.0 * alead), ab, dt, hold))
    b = vn + resp * (c - (vn - wn))
    if lead and resp < 1.0 and vn < -LEAD_SPEED and wn < 0.0:
        return max(b, 0.0)
    return b


@numba.njit(cache=True, nogil=True, inline="always")
def _wall_b(D, amax, dt, hold):  # pragma: no cover - compiled
    """`wall_speed` for one wall: ``b^2 / (2 amax) + b hold = D`` (D >= 0), else D / `_RECOVER_S`."""
    if D >= 0.0:
        return amax * (-hold + math.sqrt(hold * hold + 2.0 * D / amax))
    return D / max(_RECOVER_S, dt)
