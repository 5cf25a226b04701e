"""Tracks' prediction against the map: a track heading at a wall turns round before it, so guard its return.

Every stage that predicts a track (the elliptic and predictive modes' ranges, the evasion's threat test, the
safety layer's velocity obstacles, `planning.safety_lines`) extends it at constant velocity. A walker does
not walk through a wall: where its straight run meets one, it stops or turns round there, and a robot
that follows it towards the wall, or crosses behind it there, is in the way of its return, which the
constant-velocity prediction never shows (docs/obstacles.md, the section "(laneend)").
A robot cannot know a walker's lane, but it knows the map, so the safety layer's prediction is made
map-aware (`turn_images`, called by the step's safety stage, `planning.control.pipeline.safety_layer`, on the
tracks it hands `planning.safety.safe_commands`): each track whose straight run meets a blocked cell (or the
map's edge) within reach gets an *image*, a second track that walks back along the same line, as the track
would after turning round `TURN_REACH` before the wall. The image is the method of images (a source
reflected at a boundary, here the track's straight run at its turning point): placed 2 s ahead of the
track along its velocity (s the track's distance to that turning point: twice that distance), moving at
the track's velocity reversed, it is exactly where the turned track would be at every time after the turn;
before it, it lies between the turning point and the wall, where the track itself is heading (its place is
clipped at the wall, so it never starts behind it, in the next aisle). Where the track is already within
`TURN_REACH` of the wall the image starts at the track: it may turn round now. The layer takes the image as
one more track: its velocity obstacle over ``safety_tau_obstacles``, hard as a track's, with the own-side
leg of the same line of travel (`planning.safety_lines.track_side`), for the robots its return can meet
only (`image_pairs`): a robot *ahead* of the track along its velocity, between it and the wall, has no
pair with the image. The track meets such a robot before its turn and walks away from it after, so the
track's own velocity obstacle guards it; the image, clipped at the wall beyond the robot and walking back
at it, only drove it back towards the track (the three grazes of the first form, which paired every
robot with every image; docs/obstacles.md, "(laneend2)"). Once the track is past the robot (the robot
following it or crossing behind it), the image is its pair.

Only the layer (a 2 s horizon) sees the images. Given to every stage (the obstacles stage's tracks, so the
modes' repulsion and the 12 s evasion too), they walked back up the whole lane in the evasion's horizon and
the robots crossing a lane mid-way held for them: 19 robots with a 30 s window in the first 460 s of
``runw.py warehouse 1 0`` against main's 9, and 5 with the layer alone (docs/obstacles.md, laneend).
Off by default (`ControllerParams.safety_track_turns`): on, in its first form, the seed-1 runs lost their
lane-end contacts but narrow with coordination got three at its lanes' north ends (a robot ahead of the
walker there, pressed into it by the image); the per-robot pairs remove those scenes' grazes.

This is map-aware pedestrian prediction in its simplest form: a constant-velocity model constrained by
the environment (the static map bounds where a person can go: Kitani, Ziebart, Bagnell, Hebert, "Activity
forecasting", ECCV 2012; the survey of Rudenko, Palmieri, Herman, Kitani, Gavrila, Arras, "Human motion
trajectory prediction: a survey", IJRR 39(8), 2020, files such models as physics-based with map
constraints). The image is the method of images (a source reflected at a boundary), applied to the
track's straight run; the robot then guards against the turned track as a velocity obstacle (Fiorini and
Shiller, IJRR 1998), as against any track.

World frame; metres, m/s, seconds.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

from planning.control.batch import Tracks

if TYPE_CHECKING:
    from planning.control.field import StaticField

__all__ = ["IMAGE_SUFFIX", "TURN_REACH", "image_pairs", "turn_images", "with_turns"]

#: A track heading at a wall is assumed to turn round this far [m] before its disc would touch it (the
#: bench's walkers turn 0.7-1.5 m before the end wall of their lane: docs/obstacles.md; a nearer turn is
#: met early, which is safe; a farther one late).
TURN_REACH = 1.5
#: A track slower than this [m/s] is standing: no image.
MIN_SPEED = 0.05
#: An image's track id: the track's own, with this suffix (the evasion commits a side per id).
IMAGE_SUFFIX = "~turn"


@numba.njit(cache=True, nogil=True)
def _images(tpos, tvel, trad, dist, ox, oy, res, horizon, reach):  # pragma: no cover - compiled
    """The images of the tracks (M) whose straight run meets a blocked cell within ``reach`` + speed *
    ``horizon`` [m]: their track's index, position (K, 2) [m] and velocity (K, 2) [m/s] (`with_turns`).

    ``dist`` (H, W): the distance field [m] (each cell centre to the nearest blocked cell centre, 0 on a
    blocked cell), lower-left corner (ox, oy), ``res`` [m / cell]; outside the map counts as blocked. The
    run is marched by sphere tracing on the field: each step is the free distance the field guarantees
    (the cell-centre distance less a cell diagonal and the disc), at least half a cell.
    """
    m = tpos.shape[0]
    H, W = dist.shape
    src = np.empty(m, np.int64)
    ipos = np.empty((m, 2))
    ivel = np.empty((m, 2))
    k = 0
    diag = math.sqrt(2.0) * res
    for j in range(m):
        px, py, vx, vy = tpos[j, 0], tpos[j, 1], tvel[j, 0], tvel[j, 1]
        s = math.sqrt(vx * vx + vy * vy)
        if not (s >= MIN_SPEED and math.isfinite(s) and math.isfinite(px) and math.isfinite(py)):
            continue
        ux, uy = vx / s, vy / s
        look = reach + s * horizon
        hit = -1.0
        a = 0.0
        while a <= look:
            ci = int(math.floor((px + ux * a - ox) / res))
            cj = int(math.floor((py + uy * a - oy) / res))
            if ci < 0 or ci >= W or cj < 0 or cj >= H:
                hit = a  # the map's edge is a wall
                break
            free = dist[cj, ci] - trad[j]
            if free <= 0.5 * res:  # the disc touches the blocked cell nearest this cell
                hit = a
                break
            a += max(free - diag, 0.5 * res)
        if hit < 0.0:
            continue
        ahead = min(max(2.0 * (hit - reach), 0.0), hit)  # the turned track's mirror, clipped at the wall
        src[k] = j
        ipos[k, 0], ipos[k, 1] = px + ux * ahead, py + uy * ahead
        ivel[k, 0], ivel[k, 1] = -vx, -vy
        k += 1
    return src[:k], ipos[:k], ivel[:k]


def turn_images(tracks: Tracks, field: StaticField | None, horizon: float,
                reach: float = TURN_REACH) -> tuple[Tracks, np.ndarray]:
    """``tracks`` and, after them, the image of each track that meets a wall ahead, with each image's track.

    A track at (x, y) [m] moving at v [m/s] whose disc would touch a blocked cell after a straight run of
    D [m], with D <= ``reach`` + |v| ``horizon`` (its turn, ``reach`` before the wall, falls within the
    ``horizon`` [s]), gets an image at (x, y) + min(2 max(D - ``reach``, 0), D) v / |v|, moving at -v, with
    the track's radius and group and the id ``id + IMAGE_SUFFIX``. Returns the tracks (M + K: the K images
    last) and the index (K,) of the track each image stands for, which the layer needs for its per-robot
    test (`image_pairs`). ``tracks`` itself is returned (with no index) when there is no field, no track or
    no image (so a run without walkers is unchanged).
    """
    none = np.zeros(0, np.int64)
    m = len(tracks)
    if field is None or m == 0:
        return tracks, none
    f64 = np.float64
    src, ipos, ivel = _images(np.ascontiguousarray(tracks.pos, f64), np.ascontiguousarray(tracks.vel, f64),
                              np.ascontiguousarray(tracks.radius, f64), np.ascontiguousarray(field.dist, f64),
                              float(field.origin[0]), float(field.origin[1]), float(field.resolution),
                              float(horizon), float(reach))
    if not len(src):
        return tracks, none
    ids = list(tracks.ids) + [tracks.ids[j] + IMAGE_SUFFIX for j in src]
    group = None if tracks.group is None else np.concatenate([tracks.group, tracks.group[src]])
    return Tracks(np.concatenate([tracks.pos, ipos]), np.concatenate([tracks.vel, ivel]),
                  np.concatenate([tracks.radius, tracks.radius[src]]), ids, group), src


def with_turns(tracks: Tracks, field: StaticField | None, horizon: float,
               reach: float = TURN_REACH) -> Tracks:
    """``tracks`` and, after them, the image of each track that meets a wall ahead (`turn_images`)."""
    return turn_images(tracks, field, horizon, reach)[0]


@numba.njit(cache=True, nogil=True)
def _drop_ahead(pos, start, jj, resp, tau_p, m, src, tpos, tvel):  # pragma: no cover - compiled
    """`image_pairs`' kernel: the pairs (CSR by robot, as `planning.safety_pairs._neighbour_pairs` gives
    them) without those of a robot and the image (track m - K + k) of a track it is ahead of."""
    n = start.shape[0] - 1
    m0 = m - src.shape[0]
    keep = np.ones(jj.shape[0], np.bool_)
    for i in range(n):
        for q in range(start[i], start[i + 1]):
            j = jj[q]
            if m0 <= j < m:
                s = src[j - m0]
                # ahead of the track along its velocity: its return leaves the robot, the track guards it
                if (pos[i, 0] - tpos[s, 0]) * tvel[s, 0] + (pos[i, 1] - tpos[s, 1]) * tvel[s, 1] > 0.0:
                    keep[q] = False
    k = 0
    nmax = 0
    new_start = np.empty(n + 1, np.int64)
    new_start[0] = 0
    out_j = np.empty(jj.shape[0], np.int64)
    out_r = np.empty(jj.shape[0])
    out_t = np.empty(jj.shape[0])
    for i in range(n):
        for q in range(start[i], start[i + 1]):
            if keep[q]:
                out_j[k], out_r[k], out_t[k] = jj[q], resp[q], tau_p[q]
                k += 1
        new_start[i + 1] = k
        nmax = max(nmax, k - new_start[i])
    return new_start, out_j[:k], out_r[:k], out_t[:k], nmax


def image_pairs(pos: np.ndarray, start: np.ndarray, jj: np.ndarray, resp: np.ndarray, tau_p: np.ndarray,
                m: int, src: np.ndarray, tpos: np.ndarray,
                tvel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The safety layer's pairs with an image kept only for the robots its return can meet.

    An image guards a robot against the track's return after its turn. A robot *ahead* of the track
    along its velocity, (p - x) . v > 0 (between the track and the wall it heads at), is met by the
    track itself before the turn, and the return walks away from it: the track's own velocity obstacle
    guards it, and the image, coming back from the wall at it, only presses it against the track from
    the other side (docs/obstacles.md, "(laneend2)"). So a robot ahead of the track has no pair with its
    image; once the track is past it (the robot behind it, following or crossing behind) the image is
    its pair again.

    ``pos`` (N, 2) the robots' positions [m]; ``start`` (N + 1), ``jj``, ``resp``, ``tau_p``: the pairs,
    grouped by robot, ``jj`` the neighbour (tracks 0..m-1, then robots); the images are the last K =
    len(``src``) tracks, image k standing for track ``src[k]``; ``tpos``, ``tvel`` (m, 2) the tracks'
    positions [m] and velocities [m/s]. Returns the kept pairs in the same form and the most pairs of a
    robot.
    """
    return _drop_ahead(np.ascontiguousarray(pos, np.float64), start, jj, resp, tau_p, int(m),
                       np.ascontiguousarray(src, np.int64), np.ascontiguousarray(tpos, np.float64),
                       np.ascontiguousarray(tvel, np.float64))
