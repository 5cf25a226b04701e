"""Grid A*: 8-connected, sqrt(2) diagonals, no corner cutting (docs/architecture.md section 3).

`plan` is the public wrapper: it validates the request, answers unreachable
goals from cached connected components without searching, and turns every
failure into a status code. The search itself is the compiled engine of
`planning._jps`: Jump Point Search by default (exact for these move rules),
plain A* on request, both resumable so that a time budget is honoured.

`prepare` precomputes per map and radius what makes queries fast (ALT
landmark distances; components and the kernel's padded grid); call it when a
map is stored. `warmup` loads the compiled kernels; call it at start-up.
"""

from __future__ import annotations

import math
import mmap
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from planning import _jps
from planning.errors import (
    GoalOccupied,
    GoalOutsideMap,
    InvalidRequest,
    NoValidPath,
    PlannerTimedOut,
    PlanningError,
    StartOccupied,
    StartOutsideMap,
)
from planning.grid import OccupancyGrid

__all__ = ["LANDMARK_MAX_CELLS", "PlanResult", "plan", "prepare", "warmup"]

Frame = Literal["cell", "world"]
SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one global plan.

    Attributes
    ----------
    path : list of (int, int)
        Cells (i, j) from start to goal inclusive; empty unless status is "OK".
    length : float
        Path length in the frame asked for: cells, or metres for frame="world".
    status : str
        "OK" or an error code of docs/architecture.md section 4.
    expansions : int
        Nodes taken off the open list (jump points for method="jps").
    time_ms : float
        Wall time spent planning [ms].
    frame : str
        "cell" or "world", as requested.
    detail : str
        Human-readable reason when status is not "OK".
    """

    path: list[tuple[int, int]]
    length: float
    status: str
    expansions: int = 0
    time_ms: float = 0.0
    frame: str = "cell"
    detail: str = ""
    resolution: float = field(default=1.0, repr=False)

    @property
    def ok(self) -> bool:
        """True when a path was found."""
        return self.status == "OK"


# Per-cell scratch arrays (cell -> node slot) are reused across queries: the
# sparse-set check in the kernel makes stale contents harmless, so no reset is
# needed. Each query takes one array out of the pool (thread safe) and gives it
# back; arrays of huge maps are not kept, to bound resident memory.
_POOL_LOCK = threading.Lock()
_POOL: dict[int, list[np.ndarray]] = {}
_POOL_MAX_BYTES = 64 * 2**20
_POOL_MAX_ARRAY = 16 * 2**20
_LAZY_BYTES = 4 * 2**20
_pool_bytes = 0

_HEURISTICS = {"euclidean": 0, "octile": 1}
_METHODS = {"jps": True, "astar": False}


def _take_scratch(n: int) -> np.ndarray:
    global _pool_bytes
    with _POOL_LOCK:
        arrays = _POOL.get(n)
        if arrays:
            a = arrays.pop()
            _pool_bytes -= a.nbytes
            return a
    if n * 4 >= _LAZY_BYTES:
        # An anonymous mapping: pages cost memory only once written, in 4 KiB
        # steps (numpy would ask for 2 MiB huge pages), so a search touching
        # few cells of a huge map stays small.
        return np.frombuffer(mmap.mmap(-1, n * 4), dtype=np.int32)
    return np.empty(n, np.int32)


def _give_scratch(a: np.ndarray) -> None:
    global _pool_bytes
    with _POOL_LOCK:
        if a.nbytes <= _POOL_MAX_ARRAY and _pool_bytes + a.nbytes <= _POOL_MAX_BYTES:
            _POOL.setdefault(a.shape[0], []).append(a)
            _pool_bytes += a.nbytes


class _Prepared:
    """Per-map data of the kernel: padded free cells, and landmark distances once `prepare` ran.

    ``alt`` is replaced as a whole (one attribute store), so a concurrent
    reader sees either the old or the new (landmarks, unit, margin) triple.
    """

    def __init__(self, free: np.ndarray, W2: int) -> None:
        self.free = free  # (H2 * W2,) uint8
        self.rows, self.cols = _jps.pack_bits(free, W2)
        self.alt: tuple[np.ndarray, float, float] = (np.empty((free.shape[0], 0), np.uint16), 1.0, 0.0)


def _prepared(grid: OccupancyGrid, robot_radius: float, allow_unknown: bool) -> _Prepared:
    """The cached `_Prepared` of (grid, radius, unknown policy); built without landmarks if absent."""
    key = ("planner", float(robot_radius), bool(allow_unknown))

    def compute() -> _Prepared:
        blocked = grid.inflated(robot_radius, allow_unknown=allow_unknown)
        return _Prepared(_jps.pad_free(blocked), grid.width + 2)

    return grid.cached(key, compute)


#: Landmarks consulted per query: those of `prepare` that bound the start-goal
#: distance best (fewer loads per node than all, nearly the same bound).
ACTIVE_LANDMARKS = 12

#: Largest map [cells] that gets landmark distances in `prepare` (L uint16 per cell).
LANDMARK_MAX_CELLS = 2_250_000
_LM_TOP = 65000.0  # largest stored distance, in units
_LM_NONE = 65535  # stored for "unreachable from this landmark"


def _default_landmarks(cells: int) -> int:
    # Up to about 55 MB per map: 32 landmarks (64 bytes, one cache line a
    # cell) on maps up to 700 000 cells, 24 up to 1.1 million, 12 above.
    # Each query consults the ACTIVE_LANDMARKS best of them.
    if cells <= 700_000:
        return 32
    return 24 if cells <= 1_100_000 else 12


def prepare(grid: OccupancyGrid, robot_radius: float = 0.0, *, allow_unknown: bool = False,
            landmarks: int | None = None) -> float:
    """Precompute, once per stored map and radius, what makes later plans fast; return seconds spent.

    Builds the padded free-cell array, the connected components, and (for maps
    up to `LANDMARK_MAX_CELLS` cells) exact distances from ``landmarks``
    landmark cells chosen by farthest-point selection in the largest
    component. They give the ALT lower bound |d(L, n) - d(L, goal)| on the
    remaining distance [1]_, which `plan` combines (max) with its heuristic:
    far fewer expansions, same optimal length. Kept in the grid's cache;
    `plan` works without it.

    Parameters
    ----------
    grid : OccupancyGrid
        The map.
    robot_radius : float
        Robot radius [m] the plans will use.
    allow_unknown : bool
        Unknown-cell policy the plans will use.
    landmarks : int, optional
        Number of landmarks, >= 0; memory is 2 bytes per cell per landmark.
        Default: 32 up to 700 000 cells, 24 up to 1.1 million, else 12
        (none above `LANDMARK_MAX_CELLS`). Time: one Dijkstra over the map
        per landmark (about a second for 32 on a 512 x 512 map); a service
        may run it in a background thread, as plans stay valid meanwhile.

    References
    ----------
    .. [1] A. V. Goldberg and C. Harrelson, "Computing the Shortest Path: A*
       Search Meets Graph Theory", SODA 2005, pp. 156-165.

    Examples
    --------
    Landmarks only speed the search up; the optimum stays (7 diagonal moves here):

    >>> import numpy as np
    >>> g = OccupancyGrid(np.zeros((8, 8), bool))
    >>> seconds = prepare(g, landmarks=2)
    >>> _prepared(g, 0.0, False).alt[0].shape[1]   # two landmarks' distance tables
    2
    >>> round(plan(g, (0, 0), (7, 7)).length, 9) == round(7 * 2 ** 0.5, 9)
    True
    """
    t0 = time.perf_counter()
    r = float(robot_radius)
    base = _prepared(grid, r, allow_unknown)
    labels = grid.components(r, allow_unknown=allow_unknown)
    k = _default_landmarks(grid.width * grid.height) if landmarks is None else int(landmarks)
    if k <= 0 or grid.width * grid.height > LANDMARK_MAX_CELLS or base.alt[0].shape[1] >= k:
        return time.perf_counter() - t0
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    if counts.max() < 2:
        return time.perf_counter() - t0
    W2 = grid.width + 2
    jj, ii = np.nonzero(labels == int(np.argmax(counts)))
    seed = (jj[0] + 1) * W2 + ii[0] + 1
    far = _jps.distances(base.free, W2, seed)
    far[~np.isfinite(far)] = -1.0
    cols = []
    nearest = None
    for _ in range(k):
        src = int(np.argmax(far if nearest is None else nearest))
        d = _jps.distances(base.free, W2, src)
        cols.append(d)
        fin = np.where(np.isfinite(d), d, -1.0)
        nearest = fin if nearest is None else np.minimum(nearest, fin)
    # Distances are stored as uint16 multiples of ``unit`` (rounded down), so
    # 16 landmarks take 32 bytes a cell; a stored bound is then low by less
    # than one unit, which `margin` takes off to keep it admissible.
    top = max(float(d[np.isfinite(d)].max()) for d in cols)
    unit = max(top, 1.0) / _LM_TOP
    lm = np.empty((base.free.shape[0], k), np.uint16)
    for a, d in enumerate(cols):
        lm[:, a] = np.where(np.isfinite(d), np.floor(np.where(np.isfinite(d), d, 0.0) / unit), _LM_NONE)
    base.alt = (lm, unit, unit * (1 + 1e-6) + 1e-9)
    return time.perf_counter() - t0


#: Initial node and heap capacity: most searches never come back to grow them.
_CAP0 = 8192


def _grown(a: np.ndarray, used: int) -> np.ndarray:
    """A twice larger copy of ``a`` holding its first ``used`` entries."""
    b = np.empty(2 * a.shape[0], a.dtype)
    b[:used] = a[:used]
    return b


def _search(prep: _Prepared, W2, s, t, *, jps, heur, deadline, max_expansions):
    """Drive the resumable kernel; returns (code, expansions, cells (K, 2), straight, diagonal)."""
    ncell = np.empty(_CAP0, np.int32)
    ng = np.empty(_CAP0, np.float64)
    npar = np.empty(_CAP0, np.int32)
    nclosed = np.empty(_CAP0, np.uint8)
    hf = np.empty(_CAP0, np.float64)
    hh = np.empty(_CAP0, np.float64)
    hn = np.empty(_CAP0, np.int32)
    succ = np.empty(16, np.int64)
    cnt = np.zeros(4, np.int64)
    free = prep.free
    lm, unit, margin = prep.alt
    lmt = lm[t].astype(np.float64)
    cols = np.flatnonzero(lmt != _LM_NONE)
    if cols.shape[0] > ACTIVE_LANDMARKS:
        # Only the landmarks that bound the start best are consulted: each
        # costs a memory load per generated node (the "active landmarks" of ALT).
        bound = np.abs(lm[s, cols].astype(np.float64) - lmt[cols])
        cols = np.sort(cols[np.argsort(-bound, kind="stable")[:ACTIVE_LANDMARKS]])
    lmt = lmt[cols]
    idx = _take_scratch(free.shape[0])
    try:
        idx[s] = 0
        ncell[0], ng[0], npar[0], nclosed[0] = s, 0.0, -1, 0
        hf[0], hh[0], hn[0] = 0.0, 0.0, 0
        cnt[_jps.N_NODES] = cnt[_jps.HEAP_SIZE] = 1
        # Without a deadline one call does it all; with one, run in chunks of
        # expansions that grow while a chunk stays under ~1 ms, and look at the
        # clock between chunks.
        chunk = 256 if deadline is not None else 0
        while True:
            budget = chunk
            if max_expansions is not None:
                left = max_expansions - int(cnt[_jps.EXPANSIONS])
                budget = left if budget == 0 else min(budget, left)
            c0 = time.perf_counter()
            code = _jps.search(
                free, prep.rows, prep.cols, W2, s, t, idx, ncell, ng, npar, nclosed, hf, hh, hn, cnt, budget,
                jps, heur, lm, cols, lmt, unit, margin, succ)
            if code == _jps.NEED_ROOM:
                n, h = int(cnt[_jps.N_NODES]), int(cnt[_jps.HEAP_SIZE])
                if n + 8 > ncell.shape[0]:
                    ncell, ng, npar, nclosed = (_grown(a, n) for a in (ncell, ng, npar, nclosed))
                if h + 8 > hf.shape[0]:
                    hf, hh, hn = (_grown(a, h) for a in (hf, hh, hn))
                continue
            if code != _jps.PAUSED:
                break
            now = time.perf_counter()
            if max_expansions is not None and cnt[_jps.EXPANSIONS] >= max_expansions:
                break
            if deadline is not None and now >= deadline:
                break
            if now - c0 < 1e-3 and chunk < 1 << 16:
                chunk *= 2
    finally:
        _give_scratch(idx)
    expansions = int(cnt[_jps.EXPANSIONS])
    if code != _jps.FOUND:
        return code, expansions, None, 0, 0
    cells, straight, diagonal = _jps.trace(ncell, npar, int(cnt[_jps.GOAL_NODE]), W2)
    return code, expansions, cells, int(straight), int(diagonal)


def warmup() -> float:
    """Compile (or load from numba's on-disk cache) every A* kernel; return seconds spent.

    Call once at start-up so that no plan or `prepare` pays for JIT compilation.
    Afterwards each kernel of `planning._jps` the search uses has its compiled
    signature (tests/planning/test_astar.py checks it in a fresh interpreter):

    >>> from planning import _jps
    >>> seconds = warmup()
    >>> all(k.signatures for k in (_jps.search, _jps.trace, _jps.pad_free, _jps.distances, _jps.pack_bits))
    True
    """
    t0 = time.perf_counter()
    occ = np.zeros((4, 5), bool)
    occ[1, 1:4] = True
    g = OccupancyGrid(occ)
    prepare(g, landmarks=1)
    for method in _METHODS:
        for heuristic in _HEURISTICS:
            plan(g, (0, 0), (4, 3), method=method, heuristic=heuristic)
            plan(g, (0, 0), (4, 3), method=method, heuristic=heuristic, timeout_ms=1e4, max_expansions=100)
    return time.perf_counter() - t0


def _to_cell(grid: OccupancyGrid, point, frame: Frame, what: str, outside) -> tuple[int, int]:
    try:
        x, y = (float(v) for v in point)
    except (TypeError, ValueError) as exc:
        raise outside(f"{what} must be two numbers, got {point!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise outside(f"{what} {point!r} is not finite")
    if frame == "world":
        i, j = grid.world_to_cell(x, y)
    else:
        if x != int(x) or y != int(y):
            raise outside(f"{what} {point!r} must be integer cell indices in frame 'cell'")
        i, j = int(x), int(y)
    if not grid.in_bounds(i, j):
        raise outside(f"{what} {tuple(point)} (cell {(i, j)}) is outside the "
                      f"{grid.width} x {grid.height} map")
    return i, j


def plan(
    grid: OccupancyGrid,
    start,
    goal,
    frame: Frame = "cell",
    robot_radius: float = 0.0,
    *,
    allow_unknown: bool = False,
    timeout_ms: float | None = None,
    max_expansions: int | None = None,
    heuristic: Literal["euclidean", "octile"] = "euclidean",
    method: Literal["jps", "astar"] = "jps",
) -> PlanResult:
    """Plan a shortest grid path from ``start`` to ``goal``.

    Parameters
    ----------
    grid : OccupancyGrid
        The map; inflated by ``robot_radius`` before the search.
    start, goal : tuple of float
        Cell (i, j) when ``frame="cell"``; world (x, y) [m] when ``frame="world"``.
    frame : {"cell", "world"}
        Frame of ``start``, ``goal`` and of the returned ``length``.
    robot_radius : float
        Robot radius [m]; cells whose centre is within it of a blocked cell
        centre are blocked (docs/architecture.md section 2).
    allow_unknown : bool
        Treat unknown cells as free.
    timeout_ms : float, optional
        Wall-time budget [ms] for the search, > 0; running out gives status
        "TIMEOUT". The clock is read between chunks of expansions sized to
        about a millisecond, so the overshoot is about a millisecond (more
        only if one jump scan is itself longer, on huge open maps).
    max_expansions : int, optional
        Budget in expanded nodes, >= 1; running out gives status "TIMEOUT".
    heuristic : {"euclidean", "octile"}
        Euclidean is the seed paper's eq. (9); octile is also admissible and
        consistent, and tighter. Both give optimal lengths.
    method : {"jps", "astar"}
        Jump Point Search (default) or plain A*. Both are exact and return the
        full cell path; they may return different paths of equal length.

    Returns
    -------
    PlanResult
        ``status`` "OK" with the path (consecutive cells one legal move
        apart), or an error code with an empty path.

    Raises
    ------
    InvalidRequest
        ``frame``, ``heuristic``, ``method``, ``robot_radius`` or a budget is
        not one of the accepted values. Problems with start, goal or the
        search are statuses, not exceptions.

    Notes
    -----
    8-connected moves costing 1 and sqrt(2), no corner cutting (a diagonal
    move needs both orthogonal neighbours free): these rules reproduce the
    MovingAI benchmark optimal lengths exactly. ``length`` is counted from
    the moves of the path (straight + sqrt(2) * diagonal), times the
    resolution in the world frame. When start and goal lie in different
    connected components (computed once per map and radius) the answer is
    NO_VALID_PATH without a search. After `prepare` the search also uses
    landmark (ALT) lower bounds: fewer expansions, same lengths. Thread
    safe; the kernel releases the GIL.

    References
    ----------
    D. Harabor and A. Grastien, "Online Graph Pruning for Pathfinding on Grid
    Maps", AAAI 2011, doi:10.1609/aaai.v25i1.7994 (Jump Point Search).

    Examples
    --------
    >>> import numpy as np
    >>> from planning.grid import OccupancyGrid
    >>> g = OccupancyGrid(np.zeros((3, 4), bool))
    >>> r = plan(g, (0, 0), (3, 2))
    >>> r.status, r.path, round(r.length, 4)
    ('OK', [(0, 0), (1, 1), (2, 2), (3, 2)], 3.8284)
    >>> plan(g, (0, 0), (9, 9)).status
    'GOAL_OUTSIDE_MAP'
    """
    t0 = time.perf_counter()
    if frame not in ("cell", "world"):
        raise InvalidRequest(f"frame must be 'cell' or 'world', got {frame!r}")
    if heuristic not in _HEURISTICS:
        raise InvalidRequest(f"heuristic must be 'euclidean' or 'octile', got {heuristic!r}")
    if method not in _METHODS:
        raise InvalidRequest(f"method must be 'jps' or 'astar', got {method!r}")
    try:
        r = float(robot_radius)
    except (TypeError, ValueError):
        r = math.nan
    if not (math.isfinite(r) and r >= 0):
        raise InvalidRequest(f"robot_radius must be a finite number >= 0 [m], got {robot_radius!r}")
    if timeout_ms is not None and not (float(timeout_ms) > 0):
        raise InvalidRequest(f"timeout_ms must be > 0, got {timeout_ms!r}")
    if max_expansions is not None and not (int(max_expansions) >= 1):
        raise InvalidRequest(f"max_expansions must be >= 1, got {max_expansions!r}")
    kw = dict(frame=frame, resolution=grid.resolution)
    done = 0
    scale = grid.resolution if frame == "world" else 1.0
    try:
        si, sj = _to_cell(grid, start, frame, "start", StartOutsideMap)
        gi, gj = _to_cell(grid, goal, frame, "goal", GoalOutsideMap)
        blocked = grid.inflated(r, allow_unknown=allow_unknown)
        if blocked[sj, si]:
            raise StartOccupied(f"start cell {(si, sj)} is occupied (robot_radius {r} m)")
        if blocked[gj, gi]:
            raise GoalOccupied(f"goal cell {(gi, gj)} is occupied (robot_radius {r} m)")
        if (si, sj) == (gi, gj):
            return PlanResult([(si, sj)], 0.0, "OK", 0, (time.perf_counter() - t0) * 1e3, **kw)
        labels = grid.components(r, allow_unknown=allow_unknown)
        if labels[sj, si] != labels[gj, gi]:
            raise NoValidPath(f"goal cell {(gi, gj)} is not reachable from start cell {(si, sj)} "
                              "(different connected components)")
        prep = _prepared(grid, r, allow_unknown)
        W2 = grid.width + 2
        deadline = None if timeout_ms is None else t0 + float(timeout_ms) / 1e3
        code, expansions, cells, straight, diagonal = _search(
            prep, W2, (sj + 1) * W2 + si + 1, (gj + 1) * W2 + gi + 1, jps=_METHODS[method],
            heur=_HEURISTICS[heuristic], deadline=deadline,
            max_expansions=None if max_expansions is None else int(max_expansions))
        done = expansions
        if code == _jps.PAUSED:
            raise PlannerTimedOut(
                f"no path within the budget ({expansions} expansions, "
                f"{(time.perf_counter() - t0) * 1e3:.1f} ms; timeout_ms={timeout_ms}, "
                f"max_expansions={max_expansions})")
        if code == _jps.EXHAUSTED:
            raise NoValidPath(f"goal cell {(gi, gj)} is not reachable from start cell {(si, sj)}")
        path = list(zip(cells[:, 0].tolist(), cells[:, 1].tolist(), strict=True))
        length = (straight + SQRT2 * diagonal) * scale
        return PlanResult(path, length, "OK", expansions, (time.perf_counter() - t0) * 1e3, **kw)
    except PlanningError as exc:
        return PlanResult([], 0.0, exc.code, done, (time.perf_counter() - t0) * 1e3, detail=exc.detail, **kw)
