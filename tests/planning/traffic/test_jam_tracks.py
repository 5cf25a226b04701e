"""The jam rule's progress tracks as arrays (`planning.traffic.jam_tracks.ProgressTracks`,
`JamRule._progress_of`): the same tracks, step by step, as the per-robot loop over `_Track` records they
replace (docs/traffic-rounds.md, "Coordination CPU of the narrow one-shot, thirteenth pass")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic._kernels import PositionTable, goal_progress
from planning.traffic.coordinator import Coordinator


@dataclass
class _Track:
    """A robot's progress as the jam rule kept it before the arrays (main 5668d73)."""

    goal: np.ndarray
    best: float
    ref: np.ndarray
    t: float
    t_restart: float = -np.inf
    route: np.ndarray | None = None
    left: float = np.inf
    last: np.ndarray | None = None
    held: float = 0.0


def _loop(co, tracks: dict, last: dict, aside: set, t: float, ids, P, D, L, held, dt: float) -> None:
    """The per-robot loop of `JamRule.step` before the arrays (main 5668d73), on ``_Track`` records."""
    progress = co.jams.params.progress
    # its "same goal" test: the robot's goal equals its track's
    same = [rid in tracks and bool((tracks[rid].goal == co._robots[rid].goal).all()) for rid in ids]
    for k, rid in enumerate(ids):
        rb = co._robots[rid]
        pos = P[k]
        tr = tracks.get(rid)
        last[rid] = tr.last if tr is not None and tr.last is not None else pos
        if tr is None or not same[k]:
            tracks[rid] = _Track(rb.goal.copy(), D[k], pos, t, route=rb.route, left=L[k], last=pos)
            aside.discard(rid)
            continue
        tr.last = pos
        d, left = D[k], L[k]
        if tr.route is not rb.route:
            tr.route, tr.left = rb.route, left
        if d <= tr.best - progress or left <= tr.left - progress:
            tr.best, tr.left, tr.ref, tr.t = min(d, tr.best), min(left, tr.left), pos, t
            tr.held = 0.0
        elif held is not None and held[k]:
            tr.held += dt


def test_track_arrays_equal_the_per_robot_loop() -> None:
    """Over 400 steps of random moves (some of exactly ``progress``, the test's boundary), new goals, new
    routes (a repair), robots forgotten and walker holds, the arrays hold every robot's best distance,
    least route length, clock, held time, last position and route as the loop's records do, and the
    positions of the previous step (``_stepped``) are the loop's ``_last``. Fails when the progress test
    loses its ``=`` or when a robot with a new goal is given its current position as the previous one
    (mutations tried)."""
    g = grid_from_rects(30, 20, 0.1, rects=[[12, 0, 18, 9.55], [12, 10.45, 18, 20]])
    co = Coordinator(g, 0.25)
    rng = np.random.default_rng(7)
    ids = [f"r{k:02d}" for k in range(12)]
    P = rng.uniform([1, 1], [10, 19], (len(ids), 2))
    for k, rid in enumerate(ids):
        co.set_goal(rid, [P[k], [25.0, rng.uniform(2, 18)]], t=0.0, max_speed=0.5)
    jams = co.jams
    tracks: dict[str, _Track] = {}
    last: dict[str, np.ndarray] = {}
    aside: set[str] = set()
    progress = jams.params.progress
    dt = 0.5
    for step in range(400):
        t = step * dt
        if step % 37 == 5:                     # a new goal (a new record, a new slot's goal)
            rid = ids[rng.integers(len(ids))]
            co.set_goal(rid, [P[ids.index(rid)], [25.0, rng.uniform(2, 18)]], t=t, max_speed=0.5)
        if step % 23 == 11:                    # a new route to the same goal (a repair)
            rb = co._robots[ids[rng.integers(len(ids))]]
            co._set_route(rb, np.array([rb.route[0], [20.0, 10.0], rb.goal]))
        if step % 41 == 17:                    # forgotten (its record and slot's track dropped)
            rid = ids[rng.integers(len(ids))]
            jams.forget(rid)
            tracks.pop(rid, None)
        move = rng.choice([0.0, progress, 0.3, 0.7], len(ids))
        P = P + move[:, None] * np.array([1.0, 0.0]) * rng.choice([-1.0, 1.0], len(ids))[:, None]
        pos = PositionTable(list(ids), P.copy())
        got_ids, Pg, D, L = goal_progress(co, pos)
        D = [float(round(d * 2) / 2) if rng.random() < 0.3 else d for d in D]   # ties at 0.5 m steps
        held = rng.random(len(ids)) < 0.2 if step % 3 else None
        jams._dt = dt
        for r in list(jams._aside):
            jams._aside.pop(r)
        jams._aside.update({r: None for r in ids[:3]})
        aside = set(ids[:3])
        _loop(co, tracks, last, aside, t, got_ids, Pg, D, L, held, dt)
        jams._progress_of(t, got_ids, Pg, D, L, held)
        assert set(jams._aside) == aside
        s_ids, ks, prev = jams._stepped
        assert s_ids == got_ids
        assert np.array_equal(prev, np.asarray([last[r] for r in got_ids]))
        for rid in got_ids:
            a, b = tracks[rid], jams._track[rid]
            assert (a.best, a.left, a.t, a.held, a.t_restart) == (b.best, b.left, b.t, b.held, b.t_restart)
            assert np.array_equal(a.last, b.last) and np.array_equal(a.goal, b.goal)
            assert a.route is b.route
        assert set(jams._track) == set(tracks)
