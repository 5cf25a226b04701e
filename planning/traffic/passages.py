"""Narrow passages of a map: where two robots cannot pass each other, found from the grid's clearance.

A robot of radius r has its centre only where the clearance (distance to the nearest blocked cell's
square) exceeds r (inflation, architecture s. 2). Two robots can pass side by side only where a disc of radius
``R = 2 r + margin / 2`` fits in free space (a passage at least two diameters plus ``margin`` wide). The
**open** set is the union of all such discs, shrunk by r (the centres of robots that stand inside one):
a morphological opening of free space computed with two Euclidean distance transforms
(`scipy.ndimage.distance_transform_edt`). The robot-feasible cells outside the open set are **narrow**;
each 8-connected component of them is a passage, and each cluster of its cells touching the open set is
one of its **mouths**. A component with one mouth and almost no area is a pocket in a room's corner,
not a passage, and is dropped.

A robot's route crosses a sequence of passages (`PassageMap.crossings`), each entered by one mouth and
left by another; two robots in the same passage are compatible when they enter and leave by the same
mouths (a convoy), otherwise at most one of them may be inside (`planning.traffic.coordinator`).

Everything here is pure (numpy in, numpy out) and computed once per map and radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from scipy import ndimage

from planning.grid import OccupancyGrid
from planning.waypoints import _segments_clear

__all__ = ["Crossing", "PassageMap", "passage_map"]

_EIGHT = np.ones((3, 3), bool)


@dataclass(frozen=True, slots=True)
class Crossing:
    """One stretch of a route through a passage.

    Attributes
    ----------
    passage : int
        Passage id (1-based label of `PassageMap.label`).
    s_in, s_out : float
        Arc length [m] along the route where its centre enters and leaves the passage.
    mouth_in, mouth_out : int
        Mouth ids (labels of `PassageMap.mouth`) it enters and leaves by; 0 when the route starts
        (``mouth_in``) or ends (``mouth_out``) inside the passage.
    """

    passage: int
    s_in: float
    s_out: float
    mouth_in: int
    mouth_out: int

    @property
    def direction(self) -> tuple[int, int]:
        """(mouth_in, mouth_out): robots with equal directions may share the passage."""
        return (self.mouth_in, self.mouth_out)


@dataclass
class PassageMap:
    """The narrow passages of one grid for robots of one radius (see the module docstring).

    Attributes
    ----------
    grid : OccupancyGrid
    radius : float               robot radius r [m]
    margin : float               extra width [m] two robots need to pass (R = 2 r + margin / 2)
    clearance : ndarray (H, W)   distance [m] from each cell centre to the nearest blocked cell's square
    open : ndarray (H, W) bool   centres of robots that have room to be passed
    label : ndarray (H, W) int   passage id of each narrow cell, 0 elsewhere
    mouth : ndarray (H, W) int   mouth id of each mouth cell, 0 elsewhere
    mouth_passage : dict         mouth id -> passage id
    passages : list of int       the passage ids (pockets dropped)
    """

    grid: OccupancyGrid
    radius: float
    margin: float
    clearance: np.ndarray
    open: np.ndarray
    label: np.ndarray
    mouth: np.ndarray
    mouth_passage: dict[int, int]
    passages: list[int]
    _nearest_mouth: np.ndarray = field(repr=False, default=None)  # type: ignore[assignment]
    _slots: dict = field(repr=False, default_factory=dict)
    _centres: dict = field(repr=False, default_factory=dict)
    _zones: dict = field(repr=False, default_factory=dict)
    _boxes: list | None = field(repr=False, default=None)
    _mouth_boxes: list | None = field(repr=False, default=None)
    _geo: tuple | None = field(repr=False, default=None)   # the grid's origin x, y and resolution [m]
    _label_small: np.ndarray | None = field(repr=False, default=None)   # ``label`` as int8 (`compact_labels`)

    # ------------------------------------------------------------------ queries
    def cell_label(self, pts: np.ndarray) -> np.ndarray:
        """Passage id (0: none) at world points (P, 2) [m]; points off the map give 0."""
        g = self.grid
        if len(pts) == 1 and len(pts[0]) == 2:     # one point (the common call): no array arithmetic
            i, j = g.world_to_cell(float(pts[0][0]), float(pts[0][1]))
            ok = 0 <= i < g.width and 0 <= j < g.height
            return np.array([self.label[j, i] if ok else 0], np.int64)
        if self._geo is None:
            self._geo = (float(g.origin[0]), float(g.origin[1]), float(g.resolution))
            self._label_small = compact_labels(self.label)
        if not (isinstance(pts, np.ndarray) and pts.dtype == np.float64 and pts.ndim == 2
                and pts.shape[1] == 2 and pts.flags.c_contiguous):
            pts = np.ascontiguousarray(np.asarray(pts, float).reshape(-1, 2))
        return _labels_at(self._label_small, *self._geo, pts, 0)

    def mouth_zone(self, distance: float) -> np.ndarray:
        """The cell mask (H, W) of `near_mouths` for ``distance`` [m] (1 near some mouth; cached)."""
        key = round(float(distance), 9)
        zone = self._zones.get(key)
        if zone is None:
            self.near_mouths(np.zeros((0, 2)), distance)
            zone = self._zones[key]
        return zone

    def near_mouths(self, pts: np.ndarray, distance: float) -> np.ndarray:
        """A conservative test (P,) bool of world points (P, 2) [m] closer than ``distance`` [m] to some
        mouth's centre (`mouth_centre`): False only for points that are not (a cell mask widened by half
        a cell's diagonal, cached per distance; points off the grid give True). Cheap prefilter of
        exact distance tests."""
        key = round(float(distance), 9)
        zone = self._zones.get(key)
        if zone is None:
            g = self.grid
            zone = np.zeros(self.label.shape, self.label.dtype)   # one compiled lookup for both
            reach = float(distance) + g.resolution * 0.7072
            n = int(math.ceil(reach / g.resolution)) + 1
            cs = [c for m in self.mouth_passage if np.all(np.isfinite(c := self.mouth_centre(m)))]
            if cs:   # every cell centre closer than ``reach`` to a mouth's centre (compiled, per map)
                ij = np.asarray([g.world_to_cell(float(c[0]), float(c[1])) for c in cs], np.int64)
                _zone_fill(zone, np.asarray(cs, np.float64), ij, n, float(g.origin[0]), float(g.origin[1]),
                           float(g.resolution), reach)
            self._zones[key] = zone
        g = self.grid
        return _labels_at(zone, float(g.origin[0]), float(g.origin[1]), float(g.resolution),
                          np.ascontiguousarray(np.asarray(pts, float).reshape(-1, 2)), 1) > 0

    def mouth_at(self, pt) -> int:
        """The mouth id nearest to world point ``pt`` [m] (the mouth cell there, else the nearest one)."""
        g = self.grid
        i, j = g.world_to_cell(float(pt[0]), float(pt[1]))
        i, j = min(max(i, 0), g.width - 1), min(max(j, 0), g.height - 1)
        m = int(self.mouth[j, i])
        if m:
            return m
        if self._nearest_mouth is None:
            if not self.mouth.any():
                return 0
            _, idx = ndimage.distance_transform_edt(self.mouth == 0, return_indices=True)
            self._nearest_mouth = self.mouth[idx[0], idx[1]]
        return int(self._nearest_mouth[j, i])

    def crossings(self, route: np.ndarray, *,
                  merge_gap: float | None = None) -> tuple[list[Crossing], np.ndarray]:
        """The passages a route (K, 2) [m] crosses, in order, and its cumulative arc lengths (K,) [m].

        The route is sampled every half cell; a run of samples in one passage is one crossing, and two
        runs in the same passage less than ``merge_gap`` [m] apart (default 2 r) are merged (a route
        that grazes the open set inside a passage does not leave it). An empty route has none.
        """
        wp = np.asarray(route, float).reshape(-1, 2)
        if len(wp) == 0:
            return [], np.zeros(0)
        seg = np.hypot(*np.diff(wp, axis=0).T) if len(wp) > 1 else np.zeros(0)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        total = float(cum[-1])
        h = 0.5 * self.grid.resolution
        s = np.linspace(0.0, total, max(2, int(math.ceil(total / h)) + 1)) if total > 0 else np.zeros(1)
        pts = _points_along(wp, cum, s) if len(wp) >= 2 else point_at(wp, cum, s)
        lab = self.cell_label(pts)
        gap = 2.0 * self.radius if merge_gap is None else merge_gap
        runs: list[list] = []  # [passage, k0, k1]
        n = len(s)
        # the maximal runs of equal labels (the samples' floats as Python floats: the same values)
        cut = (np.flatnonzero(lab[1:] != lab[:-1]) + 1).tolist()
        labs, sv = lab.tolist(), s.tolist()
        for k, k1 in zip([0, *cut], [c - 1 for c in cut] + [n - 1], strict=True):
            p = labs[k]
            if p == 0:
                continue
            if runs and runs[-1][0] == p and sv[k] - sv[runs[-1][2]] < gap:
                runs[-1][2] = k1
            else:
                runs.append([p, k, k1])
        out = []
        for p, k0, k1 in runs:
            m_in = 0 if k0 == 0 else self.mouth_at(pts[k0])
            m_out = 0 if k1 == n - 1 else self.mouth_at(pts[k1])
            out.append(Crossing(int(p), float(s[k0]), float(s[k1]), m_in, m_out))
        return out, cum

    def passage_cells(self, passage: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows and columns of a passage's cells, as ``np.nonzero(label == passage)`` orders them
        (found in the passage's bounding box; the boxes of all passages computed once)."""
        if self._boxes is None:
            self._boxes = ndimage.find_objects(self.label)
        k = int(passage) - 1
        box = self._boxes[k] if 0 <= k < len(self._boxes) else None
        if box is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        jj, ii = np.nonzero(self.label[box] == passage)
        return jj + box[0].start, ii + box[1].start

    def mouth_centre(self, mouth: int) -> np.ndarray:
        """The centre (2,) [m] of a mouth's cells (cached; NaN for a mouth id without cells)."""
        got = self._centres.get(mouth)
        if got is None:
            if self._mouth_boxes is None:
                self._mouth_boxes = ndimage.find_objects(self.mouth)
            k = int(mouth) - 1
            box = self._mouth_boxes[k] if 0 <= k < len(self._mouth_boxes) else None
            if box is None:
                jj = ii = np.zeros(0, np.int64)
            else:   # the mouth's cells in its bounding box, in the order of a scan of the whole grid
                jj, ii = np.nonzero(self.mouth[box] == mouth)
                jj, ii = jj + box[0].start, ii + box[1].start
            got = (self.grid.cells_to_world(np.column_stack([ii, jj])).mean(axis=0) if len(ii)
                   else np.full(2, np.nan))
            self._centres[mouth] = got
        return got

    def wait_slots(self, mouth: int) -> np.ndarray:
        """Wait points (S, 2) [m] outside a mouth, nearest first, off the passage's axis.

        Candidates lie on a lattice ``c + a u + b v`` (c the mouth's centre, u pointing out of the
        passage, v across it) spaced ``2 r + 0.2`` m, with ``|b| >= 1.5`` spacings (a lane of 2 r +
        0.6 m stays free along the axis, so that robots leaving the passage get past the waiting ones:
        slots one spacing off the axis were measured to box an exiting robot in, a deadlock); each
        must be in the open set with ``r + 0.15`` m of clearance and in straight sight (inflated by r)
        of the mouth's centre. Cached per mouth.
        """
        got = self._slots.get(mouth)
        if got is not None:
            return got
        g = self.grid
        r = self.radius
        c = self.mouth_centre(mouth)
        if not np.isfinite(c).all():  # no such mouth
            self._slots[mouth] = np.zeros((0, 2))
            return self._slots[mouth]
        p = self.mouth_passage[mouth]
        pj, pi = self.passage_cells(p)
        pw = g.cells_to_world(np.column_stack([pi, pj]))
        near = np.hypot(*(pw - c).T) < 1.5
        inner = pw[near].mean(axis=0) if near.any() else pw.mean(axis=0)
        u = c - inner
        nu = float(np.hypot(*u))
        u = u / nu if nu > 1e-9 else np.array([1.0, 0.0])
        v = np.array([-u[1], u[0]])
        sp = 2.0 * r + 0.2
        cand = []
        for a in np.arange(0, 5) * sp + (r + 0.3):
            for b in (1.5, -1.5, 2.5, -2.5, 3.5, -3.5):
                cand.append(c + a * u + b * sp * v)
        cand = np.asarray(cand)
        cand = cand[np.argsort(np.hypot(*(cand - c).T), kind="stable")]
        ok = []
        blocked = g.inflated(r)
        for q in cand:
            i, j = g.world_to_cell(*q)
            if not g.in_bounds(i, j) or not self.open[j, i] or self.clearance[j, i] < r + 0.15:
                continue
            ok.append(q)
        ok = np.asarray(ok, np.float64).reshape(-1, 2)
        if len(ok):   # in sight of the mouth's centre (`planning.guidance.segment_clear`, all at once)
            ok = ok[segments_clear(g, c, ok, blocked)]
        self._slots[mouth] = ok
        return self._slots[mouth]


def segments_clear(grid: OccupancyGrid, a, b: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    """`planning.guidance.segment_clear` of the segments from ``a`` (2,) [m] to each of ``b`` (S, 2) [m] on
    the inflated grid ``blocked``, in one compiled call: (S,) bool. The same samples (every quarter cell,
    both ends, as `numpy.linspace` spaces them) and cells, so the same answers."""
    b = np.ascontiguousarray(b, np.float64).reshape(-1, 2)
    return _segments_clear(np.ascontiguousarray(blocked), float(grid.origin[0]), float(grid.origin[1]),
                           float(grid.resolution), float(a[0]), float(a[1]), b)


def point_at(wp: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (P, 2) [m] at arc lengths ``s`` (P,) [m] along a polyline ``wp`` (K, 2) with cumulative
    lengths ``cum`` (K,); clipped to its ends."""
    if type(s) is list and len(s) == 1 and len(wp) >= 2:
        return _point_at_one(wp, cum, float(s[0]))
    s = np.clip(np.asarray(s, float), 0.0, cum[-1] if len(cum) else 0.0)
    if len(wp) == 1:
        return np.repeat(wp, len(np.atleast_1d(s)), axis=0)
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(wp) - 2)
    L = cum[k + 1] - cum[k]
    f = np.where(L > 0, (s - cum[k]) / np.where(L > 0, L, 1.0), 0.0)
    return wp[k] + f[:, None] * (wp[k + 1] - wp[k])


@numba.njit(cache=True, nogil=True)
def _points_along(wp, cum, s):  # pragma: no cover - compiled
    """`point_at` of arc lengths ``s`` (P,) sorted ascending along a polyline ``wp`` (K >= 2, 2) [m]
    (cumulative lengths ``cum`` (K,), non-decreasing), compiled: the same operations per point (the clip
    to [0, cum[-1]], the segment ``searchsorted(cum, s, "right") - 1`` clipped to [0, K - 2], found by
    walking on since ``s`` ascends, and the interpolation ``a + f (b - a)``), (P, 2)."""
    n, kmax = s.shape[0], wp.shape[0] - 2
    end = cum[wp.shape[0] - 1]
    out = np.empty((n, 2))
    k = 0            # the last index with cum[k] <= x (searchsorted "right" - 1), before the clip
    for q in range(n):
        x = min(max(s[q], 0.0), end)
        while k + 1 < cum.shape[0] and cum[k + 1] <= x:
            k += 1
        kk = min(k, kmax)
        c0 = cum[kk]
        L = cum[kk + 1] - c0
        f = (x - c0) / L if L > 0 else 0.0
        out[q, 0] = wp[kk, 0] + f * (wp[kk + 1, 0] - wp[kk, 0])
        out[q, 1] = wp[kk, 1] + f * (wp[kk + 1, 1] - wp[kk, 1])
    return out


def _point_at_one(wp: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """`point_at` of one arc length (a route of two points or more), on Python floats: the same
    operations (clip, search, interpolation), (1, 2)."""
    end = float(cum[-1])
    s = min(max(s, 0.0), end)            # np.clip's, NaN kept
    k = min(max(int(np.searchsorted(cum, s, side="right")) - 1, 0), len(wp) - 2)
    c0, c1 = float(cum[k]), float(cum[k + 1])
    L = c1 - c0
    f = (s - c0) / L if L > 0 else 0.0
    (ax, ay), (bx, by) = wp[k].tolist(), wp[k + 1].tolist()
    return np.array([[ax + f * (bx - ax), ay + f * (by - ay)]])


def passage_map(grid: OccupancyGrid, radius: float, *, margin: float = 0.1) -> PassageMap:
    """The `PassageMap` of ``grid`` for robots of ``radius`` [m] (cached on the grid).

    Parameters
    ----------
    grid : OccupancyGrid
    radius : float
        Robot radius r [m] (the fleet's largest).
    margin : float
        Extra width [m] beyond two diameters that two robots need to pass each other.

    Examples
    --------
    A 0.9 m corridor between two rooms is one passage with two mouths for 0.25 m robots:

    >>> from planning.scenario import grid_from_rects
    >>> g = grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])
    >>> pm = passage_map(g, 0.25)
    >>> pm.passages, sorted(pm.mouth_passage.values())
    ([1], [1, 1])
    """
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"radius must be > 0 m, got {radius!r}")

    def compute() -> PassageMap:
        res = grid.resolution
        clear = grid.distance_field() - 0.5 * res
        feasible = clear > radius
        R = 2.0 * radius + 0.5 * margin
        wide = clear >= R
        if wide.any():
            d_wide = ndimage.distance_transform_edt(~wide) * res
            open_ = feasible & (d_wide <= (R - radius) + 0.5 * res)
        else:
            open_ = np.zeros_like(feasible)
        narrow = feasible & ~open_
        lab, n = ndimage.label(narrow, structure=_EIGHT)
        touch = narrow & ndimage.binary_dilation(open_, structure=_EIGHT)
        mlab, nm = ndimage.label(touch, structure=_EIGHT)
        mouth_passage: dict[int, int] = {}
        if nm:
            idx = ndimage.labeled_comprehension(lab, mlab, np.arange(1, nm + 1), np.max, np.int64, 0)
            mouth_passage = {int(m): int(p) for m, p in zip(range(1, nm + 1), idx, strict=True)}
        n_mouths = np.zeros(n + 1, np.int64)
        for p in mouth_passage.values():
            n_mouths[p] += 1
        area = np.bincount(lab.ravel(), minlength=n + 1) * res * res
        keep = [p for p in range(1, n + 1) if n_mouths[p] >= 2 or area[p] >= 0.5 * (2 * radius) ** 2]
        drop = np.ones(n + 1, bool)
        drop[keep] = False
        drop[0] = True
        lab[drop[lab]] = 0
        for m in [m for m, p in mouth_passage.items() if drop[p]]:
            del mouth_passage[m]
        mlab[~np.isin(mlab, list(mouth_passage))] = 0
        return PassageMap(grid, float(radius), float(margin), clear, open_, lab, mlab, mouth_passage, keep)

    return grid.cached(("traffic-passages", round(float(radius), 6), round(float(margin), 6)), compute)


def compact_labels(label: np.ndarray) -> np.ndarray:
    """``label`` (H, W) as int8 when its values fit (the same values; an eighth of the memory, so the
    per-update lookups of a whole fleet's cells stay in cache), else as it is."""
    if label.size and int(label.min()) >= -128 and int(label.max()) <= 127:
        return np.ascontiguousarray(label, dtype=np.int8)
    return label


@numba.njit(cache=True, nogil=True)
def _labels_at(label, ox, oy, res, pts, outside):  # pragma: no cover - compiled
    """``label`` (H, W) at world points (P, 2) [m] of a grid with origin (ox, oy) and cell ``res`` [m];
    ``outside`` off the grid. The cell of a point as `planning.grid.OccupancyGrid.world_to_cells` finds
    it."""
    h, w = label.shape
    out = np.full(pts.shape[0], outside, np.int64)
    for k in range(pts.shape[0]):
        ci = (pts[k, 0] - ox) / res
        cj = (pts[k, 1] - oy) / res
        if not (math.isfinite(ci) and math.isfinite(cj)) or abs(ci) > 2.0**62 or abs(cj) > 2.0**62:
            continue
        i, j = math.floor(ci), math.floor(cj)
        if 0 <= i < w and 0 <= j < h:
            out[k] = label[j, i]
    return out


@numba.njit(cache=True, nogil=True)
def _zone_fill(zone, centres, ij, n, ox, oy, res, reach):  # pragma: no cover - compiled
    """Set ``zone`` (H, W) to 1 at every cell whose centre is closer than ``reach`` [m] to a centre (M, 2)
    [m], searched within ``n`` cells of its cell ``ij`` (M, 2) = (i, j); the cell centres as
    `planning.grid.OccupancyGrid.cells_to_world` computes them."""
    h, w = zone.shape
    for m in range(centres.shape[0]):
        cx, cy = centres[m, 0], centres[m, 1]
        i0, j0 = ij[m, 0], ij[m, 1]
        for j in range(max(j0 - n, 0), min(j0 + n + 1, h)):
            wy = oy + (j + 0.5) * res
            for i in range(max(i0 - n, 0), min(i0 + n + 1, w)):
                wx = ox + (i + 0.5) * res
                if math.hypot(wx - cx, wy - cy) < reach:
                    zone[j, i] = 1
