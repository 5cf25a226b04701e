"""Keep the attraction anchor in sight: a robot pushed back behind a rack end aims along its path again.

The guided method aims each robot at its current pruned waypoint (the anchor, eq. 1-2; `planning.anchors`)
and advances the anchor within ``switch_radius`` of it: half a metre before a corner the anchor is already
the next waypoint, round the corner. A robot that another robot then pushes back (the safety layer's
reciprocal avoidance, `planning.safety`) is left with its anchor behind the rack it was rounding, and the
attraction pulls it straight at the rack: the wall's repulsion and the layer cancel the normal part, the
tangential rest slides it along the rack face the wrong way, and in a crowd at a rack end it pins the
robots behind it. Measured in `lodestar bench traffic --only lifelong --robots 60 --full --no-coordination`
style runs on the bundled warehouse (docs/crowd.md): the 30 s stalls began with robots whose attraction
pointed into a rack.

The remedy is the carrot of path tracking: pure pursuit (Coulter, "Implementation of the pure pursuit path
tracking algorithm", CMU-RI-TR-92-01, 1992) and Nav2's regulated pure pursuit aim at a point *on the path*
the robot can drive to, never through a wall. Here, for a robot whose straight line to its anchor comes
within ``sightline_clearance`` of a blocked cell, the attraction (eq. 1-2, same gains and cap) aims instead
at the first point in sight walking back along its path from the anchor: points at 3/4, 1/2, 1/4 and 0 of
each of the last `BACK_SEGMENTS` segments. It retraces its path to where the corner is in sight, then rounds
it. The anchor index itself is not changed (the robot is back on its anchor as soon as it is in sight),
nothing is kept between ticks, and a robot with no point in sight keeps its anchor (the progress checker
and its replanning take over, `planning.parked`).

It is a stage of `planning.control.pipeline.step` (``sightline``, after ``anchors``): the one control law
of the simulator and the Zenoh node. It runs with the safety layer on (where robots push robots) and a
static map; the paper's modes as published (``safety=False``) and robots without walls are untouched.
Vectorised over robots; the line test is compiled (numba), sphere tracing on the static map's distance
field (Hart, "Sphere tracing", 1996). World frame, metres.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from planning import apf
from planning.evasion import _dist_at

if TYPE_CHECKING:
    from planning.control.field import StaticField
    from planning.control.pipeline import Tick

__all__ = ["BACK_SEGMENTS", "FRACTIONS", "in_sight", "sightline"]

#: Path segments walked back from the anchor for a point in sight.
BACK_SEGMENTS = 3
#: Points tried on each segment, as fractions from its start waypoint (1 would be its end: tried before).
FRACTIONS = (0.75, 0.5, 0.25, 0.0)


def in_sight(field: StaticField, pos: np.ndarray, target: np.ndarray, clearance: float) -> np.ndarray:
    """Whether the straight line from each point to its target keeps ``clearance`` from every blocked cell.

    Parameters
    ----------
    field : StaticField
        The static map's distance field (`planning.control.field.static_field`).
    pos, target : ndarray (P, 2)
        Start and end points [m], world frame.
    clearance : float
        Least distance [m] between the line and a blocked cell's square.

    Returns
    -------
    ndarray (P,) bool
        True when the line is clear. The line is marched by the clearance left above ``clearance`` (never
        less than a quarter cell), so no blocked cell is stepped over.
    """
    pos = np.ascontiguousarray(pos, float).reshape(-1, 2)
    target = np.ascontiguousarray(target, float).reshape(-1, 2)
    out = np.empty(len(pos), np.bool_)
    _in_sight(field.dist, float(field.origin[0]), float(field.origin[1]), float(field.resolution), pos,
              target, float(clearance), out)
    return out


@numba.njit(cache=True, nogil=True)
def _in_sight(dist, ox, oy, res, pos, target, clearance, out):  # pragma: no cover - compiled
    half = 0.5 * res
    least = 0.25 * res
    for p in range(pos.shape[0]):
        x, y = pos[p, 0], pos[p, 1]
        dx, dy = target[p, 0] - x, target[p, 1] - y
        length = np.sqrt(dx * dx + dy * dy)
        ok = True
        if length > 1e-9:
            dx, dy = dx / length, dy / length
            s = 0.0
            while True:
                c = _dist_at(dist, ox, oy, res, x + dx * s, y + dy * s) - half
                if c < clearance:
                    ok = False
                    break
                if s >= length:
                    break
                s = min(s + max(c - clearance, least), length)
        out[p] = ok


def sightline(c: Tick) -> None:
    """The ``sightline`` stage: re-aim the attraction of robots whose anchor is out of sight (module doc).

    Reads the anchors stage's ``anchor_idx``, ``anchor``, ``active``, ``goal_only``; replaces ``f_att`` and
    ``dist_to_go`` of the re-aimed robots and sets ``aim`` (N, 2) [m], the point each robot is attracted to
    (its anchor, or the point in sight on its path), and ``out_of_sight`` (N,) bool.
    """
    p, field, n = c.p, c.field, c.n
    c.aim = c.anchor
    c.out_of_sight = np.zeros(n, bool)
    if not (p.sightline and p.safety) or field is None or not n:
        return
    follow = c.active & ~c.goal_only & (c.anchor_idx >= 1)
    cand = np.flatnonzero(follow)
    if not len(cand):
        return
    hidden = cand[~in_sight(field, c.pos[cand], c.anchor[cand], p.sightline_clearance)]
    if not len(hidden):
        return
    robots = c.robots
    k = c.anchor_idx[hidden]
    fr = np.asarray(FRACTIONS)
    # candidates, in order of progress along the path, backwards from the anchor: (H, BACK_SEGMENTS * F)
    seg = k[:, None] - np.arange(BACK_SEGMENTS)[None, :]            # segment j runs from waypoint j-1 to j
    valid = np.repeat(seg >= 1, len(fr), axis=1)
    seg = np.maximum(seg, 1)
    rows = hidden[:, None]
    a, b = robots.waypoints[rows, seg - 1], robots.waypoints[rows, seg]  # (H, S, 2)
    f = fr[None, None, :, None]
    pts = (a[:, :, None, :] + f * (b - a)[:, :, None, :]).reshape(len(hidden), -1, 2)
    seg_len = np.hypot(*(b - a).transpose(2, 0, 1))                     # (H, S)
    rem = (robots.remaining[rows, seg][:, :, None] + (1.0 - fr)[None, None, :] * seg_len[:, :, None])
    rem = rem.reshape(len(hidden), -1)
    K = pts.shape[1]
    seen = in_sight(field, np.repeat(c.pos[hidden], K, axis=0), pts.reshape(-1, 2),
                    p.sightline_clearance).reshape(len(hidden), K) & valid
    has = seen.any(axis=1)
    if not has.any():
        return
    first = np.argmax(seen, axis=1)
    sel = hidden[has]
    pick = first[has]
    aim = pts[has, pick]
    remaining = rem[has, pick]
    f_att = c.f_att.copy()
    f_att[sel] = apf.attraction(c.pos[sel], aim, xi=p.xi, d_star=p.d_star, remaining=remaining)
    c.f_att = f_att
    c.dist_to_go = c.dist_to_go.copy()
    c.dist_to_go[sel] = np.hypot(*(aim - c.pos[sel]).T) + remaining
    c.aim = c.anchor.copy()
    c.aim[sel] = aim
    c.out_of_sight[sel] = True
