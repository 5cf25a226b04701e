"""Searches with a limit cut by the landmark bound (`planning.traffic.routing.Router`): they never skip or
change a route that the full search would have found within the limit (the rerouting rule's switch), and
the crowd field's coarse squares cost what its full-resolution factor does."""

from __future__ import annotations

import math

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import passage_map
from planning.traffic.routing import CrowdField, Router

R = 0.25
V = 0.4


def racks():
    """A 30 x 16 m floor with racks (walls a route must go round) and a 0.9 m corridor (a passage with
    mouths, so waits apply)."""
    return grid_from_rects(30, 16, 0.1, rects=[[4, 2, 5, 12], [8, 4, 9, 16], [12, 0, 13, 11],
                                               [16, 3, 22, 7.55], [16, 8.45, 22, 13]])


def same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.time_s == b.time_s and np.array_equal(a.waypoints, b.waypoints)


def test_a_limited_search_returns_the_full_searchs_route_or_none_when_it_is_slower():
    """Random queries, random waits at the mouths and a random crowd, each with limits around the full
    search's time and below the bound at the start (skipped without a search): the limited answer is the
    full answer whenever that is within the limit (so a robot that would switch still switches, to the
    same route), None otherwise; and the same as a limited search without landmarks (the cut before this
    bound): the bound changes no label and no parent."""
    pm = passage_map(racks(), R, margin=0.1)
    router, plain = Router(pm), Router(pm)
    plain._lm = np.zeros((pm.label.size, 0))          # no landmarks: only the Euclidean limit cut
    rng = np.random.default_rng(7)
    free = np.argwhere(~racks().inflated(R + 0.1))     # (j, i)
    field = CrowdField(pm)
    checked = switched = 0
    for q in range(30):
        (sj, si), (gj, gi) = free[rng.integers(len(free), size=2)]
        start, goal = np.array([si + 0.5, sj + 0.5]) * 0.1, np.array([gi + 0.5, gj + 0.5]) * 0.1
        fa = np.where(rng.random(router.n_mouths) < 0.5, rng.uniform(0, 40, router.n_mouths), 0.0)
        field.t = -math.inf
        field.update(0.0, {f"c{k}": p for k, p in enumerate(rng.uniform((0, 0), (30, 16), (25, 2)))})
        full = router.route(start, goal, fa, V, crowd=field)
        if full is None:
            continue
        s_cell = router.grid.world_to_cell(*start)
        g_cell = router.grid.world_to_cell(*goal)
        w = pm.label.shape[1]
        lb = router.bound(s_cell[1] * w + s_cell[0], g_cell[1] * w + g_cell[0], V)
        assert lb <= full.time_s
        for lim in (full.time_s * 0.6, lb - 0.5, full.time_s - 1e-3, full.time_s, full.time_s + 1e-3,
                    full.time_s * 1.3):
            skipped = router.skipped
            got = router.route(start, goal, fa, V, limit=lim, crowd=field)
            want = full if full.time_s <= lim else None
            assert same(got, want), (q, lim, full.time_s)
            assert same(got, plain.route(start, goal, fa, V, limit=lim, crowd=field)), (q, lim)
            if router.skipped > skipped:
                assert full.time_s > lim, "skipped a search whose route was within the limit"
            checked += 1
            switched += got is not None
    assert checked >= 60 and switched >= 20 and router.skipped >= 5, (checked, switched, router.skipped)


def test_the_fields_squares_cost_what_its_full_factor_does():
    """The router given the field and given its (H, W) factor: the same routes and times; `along` the same
    time as summing the factor along the route; the factor 0 in narrow cells."""
    pm = passage_map(racks(), R, margin=0.1)
    router = Router(pm)
    rng = np.random.default_rng(3)
    field = CrowdField(pm)
    field.update(0.0, {f"c{k}": p for k, p in enumerate(rng.uniform((0, 0), (30, 16), (40, 2)))})
    factor = field.factor
    assert factor.shape == pm.label.shape and factor.any() and not factor[pm.label > 0].any()
    fa = np.zeros(router.n_mouths)
    for start, goal in (((2, 2), (28, 14)), ((2, 14), (28, 2)), ((6.5, 8), (24, 8))):
        a = router.route(np.array(start, float), np.array(goal, float), fa, V, crowd=field)
        b = router.route(np.array(start, float), np.array(goal, float), fa, V, crowd=factor)
        assert a is not None and same(a, b)
        wp = a.waypoints
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wp, axis=0).T))])
        s = np.arange(0.05, cum[-1], 0.1)
        i = np.clip(np.floor(np.interp(s, cum, wp[:, 0]) / 0.1).astype(int), 0, factor.shape[1] - 1)
        j = np.clip(np.floor(np.interp(s, cum, wp[:, 1]) / 0.1).astype(int), 0, factor.shape[0] - 1)
        assert field.along(wp, cum, 0.0, V) == float(factor[j, i].sum()) * 0.1 / V
