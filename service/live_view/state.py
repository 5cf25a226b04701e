"""What the live view knows about the fleet, and the compact snapshot it sends per frame.

`FleetView` is fed decoded wire messages (`clients.protocol`) by the feed and
answers two things per frame: `FleetView.frame`, the dynamic part every viewer
gets (robot poses, states, anchors, tracks with their repulsive ranges), and
`FleetView.static_payload`, what changes rarely (pruned paths, timed plans), versioned
so that each viewer is sent only what it has not seen yet.

Derived quantities come from the controller's own functions, never a second
copy of a formula:

- the active anchor: `planning.anchors.advance_anchors` with the controller's
  ``switch_radius`` (the seed paper's successive anchors, section 3.2);
- the repulsive range of a moving obstacle: `planning.apf.elliptic_rho0`
  (eq. 5-7, a conic with the obstacle at a focus, stretched along its
  velocity) sampled around the obstacle, or the fixed ``b`` of the classic
  modes (`planning.controller.MODE_REGISTRY`).

Pure Python and numpy (no Zenoh, no FastAPI). Frames and units: world frame,
metres, m/s, radians; times on this process's monotonic clock unless named
``wall``.
"""

from __future__ import annotations

import collections
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clients import protocol as wire
from planning import apf
from planning.anchors import advance_anchors, first_anchor

__all__ = ["RANGE_POINTS", "TRAIL_POINTS", "TRAIL_STEP", "FleetView", "range_outline", "warm_up"]

#: Points of each obstacle's range outline.
RANGE_POINTS = 36
#: A trail keeps a point each time the robot moved this far [m], at most `TRAIL_POINTS` of them.
TRAIL_STEP = 0.1
TRAIL_POINTS = 300


def range_outline(pos: np.ndarray, vel: np.ndarray, radius: np.ndarray, *, k1: float, b: float,
                  elliptic: bool, n: int = RANGE_POINTS) -> np.ndarray:
    """Outline of each obstacle's repulsive range: where a robot's rim enters it.

    The controller repels a robot from an obstacle while their clearance
    rho = |q - q_obs| - r_robot - r_obs is below rho0 (eq. 3-4), with rho0 of
    eq. 5-7 depending on the direction of q - q_obs (`planning.apf.elliptic_rho0`);
    the outline is q_obs + (r_obs + rho0(theta)) u(theta) for ``n`` directions.

    Parameters
    ----------
    pos, vel : ndarray of shape (M, 2)
        Obstacle centres [m] and velocities [m/s].
    radius : ndarray of shape (M,)
        Obstacle radii [m].
    k1 : float
        Stretch per unit speed [s] (eq. 5).
    b : float
        Range of a still obstacle [m] (b = k2 * eta).
    elliptic : bool
        The controller's mode uses the elliptic range; else rho0 = b everywhere.
    n : int
        Directions sampled.

    Returns
    -------
    ndarray of shape (M, n, 2)
        Outline points [m], counter-clockwise from +x.

    Examples
    --------
    >>> out = range_outline(np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([0.5]), k1=1.0, b=1.0,
    ...                     elliptic=True, n=4)
    >>> out.round(3).tolist()  # ahead a(1 + e) = 2.414, aside b^2 / a = 0.707, behind a(1 - e) = 0.414
    [[[2.914, 0.0], [0.0, 1.207], [-0.914, 0.0], [-0.0, -1.207]]]
    """
    pos = np.asarray(pos, float).reshape(-1, 2)
    m = len(pos)
    theta = np.arange(n) * (2.0 * math.pi / n)
    u = np.column_stack([np.cos(theta), np.sin(theta)])                       # (n, 2)
    if elliptic and m:
        rel = np.tile(u, (m, 1))                                              # (m n, 2)
        v = np.repeat(np.asarray(vel, float).reshape(-1, 2), n, axis=0)
        rho0 = apf.elliptic_rho0(rel, v, k1=k1, b=b).reshape(m, n)
    else:
        rho0 = np.full((m, n), float(b))
    reach = rho0 + np.asarray(radius, float).reshape(m, 1)
    return pos[:, None, :] + reach[:, :, None] * u[None, :, :]


@dataclass
class _Robot:
    """One robot as the view sees it (every field optional until its message came)."""

    id: str
    seen: float                                   # monotonic time of its last message [s]
    pose: tuple[float, float, float, float, float] | None = None   # x, y, yaw, vx, vy
    radius: float | None = None
    kinematics: str | None = None
    goal: tuple[float, float] | None = None
    state: str | None = None
    distance: float | None = None
    waiting_for: str | None = None
    code: str | None = None
    worker: str | None = None
    map_id: str | None = None
    path: np.ndarray | None = None                # (K, 2)
    anchor: int = 0
    plan: np.ndarray | None = None                # (P, 3): x, y, controller wall time
    version: int = 0                              # of path and plan, from `FleetView._version`
    trail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TRAIL_POINTS))


def warm_up() -> None:
    """Compile the anchor rule `advance_anchors` (numba), or load it from numba's cache, on a one-robot input.

    A view's first frame would otherwise pay it: 1.6 CPU s cold, about 0.5 s from the cache.
    """
    advance_anchors(np.zeros((1, 2, 2)), np.array([2]), np.zeros((1, 2)), np.array([1]), switch_radius=0.5)


class FleetView:
    """The fleet as the viewers see it, built from wire messages; one thread uses it at a time.

    Parameters
    ----------
    params : planning.controller.ControllerParams
        The controller's parameters (mode, ``k1``, ``b``, ``switch_radius``):
        anchors and ranges are computed as the controller computes them.
    default_radius : float
        Footprint radius of a robot whose goal did not give one [m] (the
        node's default).
    track_ttl_s : float
        A track source not heard for this long is dropped [s] (as the node does).
    forget_after_s : float
        A robot not heard of (any message) for this long is dropped [s].
    """

    def __init__(self, params: Any, *, default_radius: float = 0.2, track_ttl_s: float = 1.0,
                 forget_after_s: float = 60.0) -> None:
        from planning.controller import MODE_REGISTRY

        spec = MODE_REGISTRY[params.mode]
        self.mode = str(params.mode)
        self.anchors = bool(spec.anchors)
        self.elliptic = bool(spec.elliptic)
        self.k1, self.b, self.switch_radius = float(params.k1), float(params.b), float(params.switch_radius)
        self.default_radius = float(default_radius)
        self.track_ttl_s = float(track_ttl_s)
        self.forget_after_s = float(forget_after_s)
        self.robots: dict[str, _Robot] = {}
        self.tracks: dict[str, tuple[float, wire.Tracks]] = {}   # source -> (receive time, tracks)
        self._version = 0
        self._padded: tuple | None = None   # (robots and versions, (N, K, 2) paths, (N,) lengths)
        self._order: tuple[set[str], list[str]] | None = None   # robot ids in natural order (r2 < r10)

    # ------------------------------------------------------------------ intake

    def _robot(self, rid: str, rx: float) -> _Robot:
        r = self.robots.get(rid)
        if r is None:
            r = self.robots[rid] = _Robot(rid, rx)
        r.seen = rx
        return r

    def pose(self, rid: str, x: float, y: float, yaw: float, vx: float, vy: float, rx: float) -> None:
        """A robot's pose [m, rad] and velocity [m/s] received at ``rx``."""
        r = self._robot(rid, rx)
        r.pose = (x, y, yaw, vx, vy)
        t = r.trail
        if not t or math.hypot(x - t[-1][0], y - t[-1][1]) >= TRAIL_STEP:
            t.append((round(x, 3), round(y, 3)))

    def poses(self, batch: wire.BatchedPoses, rx: float) -> None:
        """Every pose of a `BatchedPoses`."""
        for rid, row in zip(batch.ids, batch.poses.tolist(), strict=True):
            self.pose(rid, *row, rx)

    def goal(self, rid: str, goal: wire.Goal, rx: float) -> None:
        """A goal: the robot's footprint radius and kinematics, when it gives them."""
        r = self._robot(rid, rx)
        r.goal = (goal.x, goal.y)
        if goal.radius is not None:
            r.radius = goal.radius
        if goal.kinematics is not None:
            r.kinematics = str(goal.kinematics)

    def path(self, rid: str, msg: wire.PathMsg, rx: float) -> None:
        """A new pruned path: the anchor restarts as the controller's does (`first_anchor`)."""
        r = self._robot(rid, rx)
        r.path = np.asarray(msg.waypoints, float).reshape(-1, 2)
        r.map_id = msg.map_id
        r.anchor = first_anchor(len(r.path))
        self._version += 1
        r.version = self._version

    def plan(self, rid: str, msg: wire.TimedPlan, rx: float) -> None:
        """A timed plan (fleet coordination): points (x, y, t), t on the controller's wall clock."""
        r = self._robot(rid, rx)
        r.plan = np.asarray(msg.points, float).reshape(-1, 3)
        r.map_id = r.map_id or msg.map_id
        self._version += 1
        r.version = self._version

    def status(self, rid: str, msg: wire.Status, rx: float) -> None:
        r = self._robot(rid, rx)
        r.state, r.distance, r.waiting_for, r.code = msg.state, msg.distance, msg.waiting_for, msg.code

    def command(self, rid: str, msg: wire.Command, rx: float) -> None:
        """A command: the worker that sent it (and the state, if the status has not come yet)."""
        r = self._robot(rid, rx)
        if msg.worker is not None:
            r.worker = msg.worker
        if r.state is None and msg.state is not None:
            r.state = msg.state

    def tracks_from(self, source: str, msg: wire.Tracks, rx: float) -> None:
        """A source's tracks replace its previous ones (as the node merges them)."""
        self.tracks[source] = (rx, msg)

    def expire(self, now: float) -> None:
        """Drop track sources older than the TTL and robots not heard of for ``forget_after_s``."""
        for src in [s for s, (rx, _) in self.tracks.items() if now - rx > self.track_ttl_s]:
            del self.tracks[src]
        for rid in [k for k, r in self.robots.items() if now - r.seen > self.forget_after_s]:
            del self.robots[rid]

    # ------------------------------------------------------------------ output

    def _advance_anchors(self, robots: list[_Robot], pose: np.ndarray) -> np.ndarray:
        """Advance each anchor (`planning.anchors.advance_anchors`): the (N, 2) anchors [m], NaN for none."""
        out = np.full((len(robots), 2), np.nan)
        rows = [n for n, r in enumerate(robots) if r.path is not None and len(r.path) and r.pose is not None]
        if not rows:
            return out
        key = tuple((robots[n].id, robots[n].version) for n in rows)
        if self._padded is None or self._padded[0] != key:  # rebuilt only when a path changed
            k = max(len(robots[n].path) for n in rows)
            wp = np.zeros((len(rows), k, 2))
            for m, n in enumerate(rows):
                path = robots[n].path
                wp[m, : len(path)] = path
                wp[m, len(path):] = path[-1]
            self._padded = (key, wp, np.array([len(robots[n].path) for n in rows]))
        _, wp, nwp = self._padded
        idx = advance_anchors(wp, nwp, pose[rows, :2], np.array([robots[n].anchor for n in rows]),
                              switch_radius=self.switch_radius, follow=self.anchors)
        for n, i in zip(rows, idx.tolist(), strict=True):
            robots[n].anchor = i
        out[rows] = wp[np.arange(len(rows)), idx]
        return out

    def frame(self, now: float, wall: float) -> dict[str, Any]:
        """The dynamic snapshot of one frame, columnar and rounded (mm, mrad, mm/s).

        Parameters
        ----------
        now : float
            This process's monotonic clock [s] (for expiry).
        wall : float
            Wall clock [s] (the timed plans' clock: where each robot is due now).

        Returns
        -------
        dict
            ``robots``: columns ``id, x, y, yaw, v`` (speed [m/s]), ``r`` (footprint
            radius), ``st`` (state), ``ax, ay`` (active anchor), ``d`` (distance
            to goal, `Status.distance`), ``w`` (worker), ``map``, ``wf``
            (waiting for), ``px, py`` (where the timed plan has it due now), ``ver``
            (version of its path and plan); ``tracks``: rows ``[id, x, y, vx, vy,
            r, outline]`` with the range outline flattened ``[x0, y0, x1, ...]``.
            Missing values are None (numbers: NaN, which the JSON encoder, orjson,
            writes as null).
        """
        self.expire(now)
        if self._order is None or self._order[0] != self.robots.keys():  # re-sorted when robots come or go
            self._order = (set(self.robots), sorted(self.robots, key=_natural))
        robots = [self.robots[k] for k in self._order[1]]
        nan5 = (math.nan,) * 5
        pose = np.array([r.pose or nan5 for r in robots], float).reshape(-1, 5)
        anchor = self._advance_anchors(robots, pose)
        due = np.array([_due(r.plan, wall) or (math.nan, math.nan) for r in robots], float).reshape(-1, 2)
        nums = np.column_stack([pose[:, :3], np.hypot(pose[:, 3], pose[:, 4]), anchor, due,
                                [math.nan if r.distance is None else r.distance for r in robots]])
        x, y, yaw, v, ax, ay, px, py, d = np.round(nums, 3).T.tolist()
        cols = {"id": [r.id for r in robots], "x": x, "y": y, "yaw": yaw, "v": v,
                "r": [self.default_radius if r.radius is None else r.radius for r in robots],
                "st": [r.state for r in robots], "ax": ax, "ay": ay, "d": d, "w": [r.worker for r in robots],
                "map": [r.map_id for r in robots], "wf": [r.waiting_for for r in robots], "px": px, "py": py,
                "ver": [r.version for r in robots]}
        return {"type": "frame", "t": round(wall, 3), "robots": cols, "tracks": self._tracks_rows()}

    def _tracks_rows(self) -> list[list]:
        items = [tr for _, msg in self.tracks.values() for tr in msg.tracks]
        if not items:
            return []
        pos = np.array([(t.x, t.y) for t in items])
        vel = np.array([(t.vx, t.vy) for t in items])
        rad = np.array([t.radius for t in items])
        outline = range_outline(pos, vel, rad, k1=self.k1, b=self.b, elliptic=self.elliptic)
        outline = np.round(outline, 2).reshape(len(items), -1).tolist()
        return [[t.id, round(t.x, 3), round(t.y, 3), round(t.vx, 3), round(t.vy, 3), t.radius, o]
                for t, o in zip(items, outline, strict=True)]

    def versions(self) -> dict[str, int]:
        """Per robot, the version of its path and plan (grows on each change): what a viewer has seen."""
        return {rid: r.version for rid, r in self.robots.items()}

    def static_payload(self, rid: str) -> dict[str, Any]:
        """A robot's rarely changing part: ``{"map", "path", "plan"}``.

        ``path`` is the pruned path (K, 2) [m], ``plan`` the timed plan (P, 3)
        ``[x, y, t]`` (t on the controller's wall clock [s]); None when absent.
        """
        r = self.robots[rid]
        return {"map": r.map_id,
                "path": None if r.path is None else np.round(r.path, 3).tolist(),
                "plan": None if r.plan is None else np.round(r.plan, 3).tolist()}

    def trails(self) -> dict[str, list[list[float]]]:
        """Each robot's trail so far, oldest first [m] (a new viewer continues them from the frames)."""
        return {rid: [list(p) for p in r.trail] for rid, r in self.robots.items()}


def _natural(rid: str) -> tuple:
    """Sort key: digits as numbers, so robot2 comes before robot10.

    >>> sorted(["robot10", "robot2", "a"], key=_natural)
    ['a', 'robot2', 'robot10']
    """
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", rid))


def _due(plan: np.ndarray | None, wall: float) -> tuple[float, float] | None:
    """Where a timed plan has the robot at wall time ``wall`` (linear between points; None off its span)."""
    if plan is None or len(plan) == 0 or not plan[0, 2] <= wall <= plan[-1, 2]:
        return None
    return float(np.interp(wall, plan[:, 2], plan[:, 0])), float(np.interp(wall, plan[:, 2], plan[:, 1]))
