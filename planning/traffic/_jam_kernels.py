"""The jam rule's compiled kernels (`planning.traffic.jams.JamRule`), one call over the fleet each.

- `jam_blockers`: the blockers of one jammed robot (`JamRule._resolve`: distance to its band, approach,
  still), one compiled pass over the fleet;
- `jam_band`, `off_passages`: the band of a jammed robot's path and the "far from every passage" test
  (`JamRule._band`, `JamRule._off_passages`);
- `pocket_pick`: the pocket for one blocker (`JamRule._pocket`: every candidate's tests, their order and
  the straight-line checks), one compiled call; `pocket_offsets` its candidates;
- `track_progress`: every robot's progress on its track (`JamRule._progress_of`, the arrays of
  `planning.traffic.jam_tracks.ProgressTracks`), one compiled pass over the fleet.

Each runs the same float operations as the numpy form it replaces (bit-identical results,
`tests/planning/test_traffic_kernels.py`). Re-exported by `planning.traffic._kernels` (the jam rule
imports them from there) and compiled in its `warm_kernels`. `pocket_pick` compiles
`planning.waypoints._segments_clear` into itself, and numba's on-disk cache keys it on this file's
source stamp only: after editing that function, touch this file (or delete its
``__pycache__/_jam_kernels.*.nb[ic]``).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from planning.waypoints import _segments_clear

__all__ = ["jam_band", "jam_blockers", "off_passages", "pocket_offsets", "pocket_pick", "track_progress"]


@numba.njit(cache=True, nogil=True)
def jam_blockers(P, R, step, still, band, k, gap, toward):  # pragma: no cover - compiled
    """Rows (ascending) of the robots blocking jammed robot row ``k`` (`planning.traffic.jams.JamRule`
    ``._resolve``, its float operations):
    disc ``R[b]`` [m] at ``P[b]`` (N, 2) [m] closer than ``R[b] + R[k] + gap``
    to the polyline ``band`` (M, 2) [m] (`planning.traffic.jams._dist_to_polyline`), and still
    (``still[b]``) or moving at it by at least ``toward`` [m] since the rule's last step (``step`` (N, 2)
    [m], projected on the direction to robot k); robot k itself left out."""
    n, m = P.shape[0], band.shape[0]
    out = np.zeros(n, np.int64)
    c = 0
    kx, ky = P[k, 0], P[k, 1]
    for b in range(n):
        if b == k:
            continue
        px, py = P[b, 0], P[b, 1]
        d = _to_band(px, py, band, m)
        if not d < R[b] + R[k] + gap:
            continue
        if not still[b]:
            tx, ty = kx - px, ky - py
            w = (step[b, 0] * tx + step[b, 1] * ty) / max(math.hypot(tx, ty), 1e-9)
            if not w >= toward:
                continue
        out[c] = b
        c += 1
    return out[:c]


@numba.njit(cache=True, nogil=True)
def _cell_at(x, y, ox, oy, res, w, h):  # pragma: no cover - compiled
    """`planning.grid.OccupancyGrid.world_to_cells` of one point and its inside test: (i, j), or (-1, -1)."""
    ci = math.floor((x - ox) / res)
    cj = math.floor((y - oy) / res)
    if not (math.isfinite(ci) and math.isfinite(cj)) or abs(ci) > 2.0**62 or abs(cj) > 2.0**62:
        return -1, -1
    i, j = int(ci), int(cj)
    if i < 0 or i >= w or j < 0 or j >= h:
        return -1, -1
    return i, j


@numba.njit(cache=True, nogil=True)
def _to_segment(px, py, ax, ay, bx, by):  # pragma: no cover - compiled
    """`planning.traffic.jams._dist_to_polyline` of one point to one segment (its float operations)."""
    ex, ey = bx - ax, by - ay
    ee = ex * ex + ey * ey
    f = ((px - ax) * ex + (py - ay) * ey) / (ee if ee > 0 else 1.0)
    f = min(max(f, 0.0), 1.0)
    return math.hypot(ax + f * ex - px, ay + f * ey - py)


@numba.njit(cache=True, nogil=True)
def _to_band(px, py, band, m):  # pragma: no cover - compiled
    """Distance [m] from (px, py) to the polyline of the first ``m`` points of ``band`` (the point itself
    when ``m`` is 1); a NaN segment distance propagates, as the callers' loops did."""
    if m == 1:
        return math.hypot(px - band[0, 0], py - band[0, 1])
    d = math.inf
    for j in range(m - 1):
        dj = _to_segment(px, py, band[j, 0], band[j, 1], band[j + 1, 0], band[j + 1, 1])
        if dj < d or dj != dj:
            d = dj
    return d


@numba.njit(cache=True, nogil=True)
def off_passages(to_passage, ox, oy, res, pts, dist):  # pragma: no cover - compiled
    """`planning.traffic.jams.JamRule._off_passages`: (N,) bool, point ``pts[k]`` [m] on a cell whose
    distance to the nearest passage cell ``to_passage`` [m] is at least ``dist`` [m] (off the grid: False)."""
    h, w = to_passage.shape
    out = np.zeros(pts.shape[0], np.bool_)
    for k in range(pts.shape[0]):
        i, j = _cell_at(pts[k, 0], pts[k, 1], ox, oy, res, w, h)
        if i >= 0:
            out[k] = to_passage[j, i] >= dist
    return out


@numba.njit(cache=True, nogil=True)
def jam_band(path, px, py, look_ahead):  # pragma: no cover - compiled
    """`planning.traffic.jams.JamRule._band` (its float operations): the first ``look_ahead`` [m] of the
    polyline ``path`` (K, 2) [m] from the robot at (``px``, ``py``) [m], from the path point nearest it
    on (the next one when that is within 0.3 m), (M, 2) [m] starting at the robot; only the robot's
    point for a path of fewer than two points."""
    n = path.shape[0]
    out = np.empty((n + 1, 2))
    out[0, 0], out[0, 1] = px, py
    m = 1
    if n >= 2:
        best, k0 = math.inf, 0
        for i in range(n):
            d = math.hypot(path[i, 0] - px, path[i, 1] - py)
            if d < best:
                best, k0 = d, i
        if math.hypot(path[k0, 0] - px, path[k0, 1] - py) < 0.3:
            k0 = min(k0 + 1, n - 1)
        left, lx, ly = look_ahead, px, py
        for i in range(k0, n):
            qx, qy = path[i, 0], path[i, 1]
            seg = math.hypot(qx - lx, qy - ly)
            if seg >= left:
                f = left / max(seg, 1e-9)
                out[m, 0], out[m, 1] = lx + (qx - lx) * f, ly + (qy - ly) * f
                m += 1
                break
            out[m, 0], out[m, 1] = qx, qy
            m += 1
            left -= seg
            lx, ly = qx, qy
    return out[:m]


@functools.lru_cache(maxsize=8)
def pocket_offsets(radii: tuple[float, ...]) -> np.ndarray:
    """The jam rule's pocket candidates around a blocker at the origin (`planning.traffic.jams.JamRule
    ._pocket`): 16 directions on each ring of ``radii`` [m], ring by ring, (16 len(radii), 2) [m]."""
    ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    out = np.concatenate([r * np.column_stack([np.cos(ang), np.sin(ang)]) for r in radii])
    out.flags.writeable = False
    return out


@numba.njit(cache=True, nogil=True)
def pocket_pick(offsets, P, R, b, k, band, taken, df, to_passage, blocked, ox, oy, res, wall_clearance,
                passage_distance, gap, cost):  # pragma: no cover - compiled
    """`planning.traffic.jams.JamRule._pocket`, with its float operations and order: the index into
    ``offsets`` (C, 2) [m] (the rings' points around the blocker, ring by ring) of the pocket for blocker
    row ``b`` out of the way of jammed robot row ``k`` (positions ``P`` (N, 2) [m], radii ``R`` (N,) [m],
    the jammed robot's band (M, 2) [m], pockets already given ``taken`` (T, 2) [m]), or -1: on the grid,
    ``wall_clearance`` beyond the radius from walls (``df``, `planning.grid.OccupancyGrid.distance_field`),
    ``passage_distance`` from passages (``to_passage``, per cell [m]), clear of the band, of every other
    robot and pocket, no nearer robot k, nearest first (a stable order; or, with ``cost`` (C,) given, the
    cheapest by it first: `JamParams.along_route`; empty: none), the straight line there not passing robot
    k and clear on the inflated grid ``blocked`` (`passages.segments_clear`)."""
    h, w = df.shape
    hx, hy = P[b, 0], P[b, 1]
    kx, ky = P[k, 0], P[k, 1]
    nc, m = offsets.shape[0], band.shape[0]
    d_k = math.hypot(hx - kx, hy - ky)
    wall = R[b] + wall_clearance
    clear_band = R[b] + R[k] + gap + 0.1
    apart = 2 * R[b] + gap
    ok = np.zeros(nc, np.int64)
    dist = np.zeros(nc)
    no = 0
    for j in range(nc):
        cx, cy = hx + offsets[j, 0], hy + offsets[j, 1]
        ci, cj = _cell_at(cx, cy, ox, oy, res, w, h)
        if ci < 0 or not df[cj, ci] > wall or not to_passage[cj, ci] >= passage_distance:
            continue
        db = _to_band(cx, cy, band, m)
        if not db >= clear_band:
            continue
        good = True
        for o in range(P.shape[0]):
            if o != b and not math.hypot(cx - P[o, 0], cy - P[o, 1]) >= R[b] + R[o] + gap:
                good = False
                break
        if good:
            for o in range(taken.shape[0]):
                if not math.hypot(cx - taken[o, 0], cy - taken[o, 1]) >= apart:
                    good = False
                    break
        if not good or not math.hypot(cx - kx, cy - ky) >= d_k:
            continue
        ok[no] = j
        dist[no] = math.hypot(cx - hx, cy - hy) if cost.shape[0] == 0 else cost[j]
        no += 1
    near = min(d_k, R[b] + R[k] + gap) - 1e-6
    seg = np.zeros((1, 2))
    for q in np.argsort(dist[:no], kind="mergesort"):
        j = ok[q]
        cx, cy = hx + offsets[j, 0], hy + offsets[j, 1]
        if _to_segment(kx, ky, hx, hy, cx, cy) < near:
            continue
        seg[0, 0], seg[0, 1] = cx, cy
        if _segments_clear(blocked, ox, oy, res, hx, hy, seg)[0]:
            return j
    return -1


@numba.njit(cache=True, nogil=True)
def track_progress(ks, has, goal, best, left, t_at, held_s, t_restart, ref, last, G, P, D, L, held, use_held,
                   t, dt, progress, prev, new):  # pragma: no cover - compiled
    """`planning.traffic.jams.JamRule._progress_of` on the track arrays (slot ``ks[k]`` of robot k): the
    position at the previous step into ``prev[k]`` (the track's last, or ``P[k]`` without a track); a
    robot without a track or with another goal than its track's (``G[k]``, compared as ``==``) starts one
    (best ``D[k]``, least route length ``L[k]``, clock ``t``, nothing held); else progress when ``D[k] <=
    best - progress`` or ``L[k] <= left - progress`` (best and left then their ``min`` with the new
    values, as Python's ``min(new, old)``: the old one only when smaller), or ``dt`` more held time when
    ``use_held`` and ``held[k]``; then the track's last position is ``P[k]``. ``new[k]``: robot k's track
    was started; returns how many were. The same float operations as the loop over records it
    replaces."""
    started = 0
    for k in range(ks.shape[0]):
        j = ks[k]
        px, py = P[k, 0], P[k, 1]
        if has[j]:
            prev[k, 0], prev[k, 1] = last[j, 0], last[j, 1]
        else:
            prev[k, 0], prev[k, 1] = px, py
        new[k] = not (has[j] and goal[j, 0] == G[k, 0] and goal[j, 1] == G[k, 1])
        if new[k]:
            goal[j, 0], goal[j, 1] = G[k, 0], G[k, 1]
            best[j], left[j], t_at[j], t_restart[j], held_s[j] = D[k], L[k], t, -np.inf, 0.0
            ref[j, 0], ref[j, 1] = px, py
            has[j] = True
            started += 1
        else:
            b, lf = best[j], left[j]
            if D[k] <= b - progress or L[k] <= lf - progress:
                best[j] = b if b < D[k] else D[k]
                left[j] = lf if lf < L[k] else L[k]
                ref[j, 0], ref[j, 1] = px, py
                t_at[j], held_s[j] = t, 0.0
            elif use_held and held[k]:
                held_s[j] += dt
        last[j, 0], last[j, 1] = px, py
    return started
