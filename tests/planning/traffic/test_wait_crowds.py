"""Wait points in a cross aisle between rack ends (issue 10, `planning.traffic.hold_paths`).

The narrow map's 30 s stalls were all in its 2.5 m cross aisles between rack blocks (docs/traffic.md,
"Crowds in the cross aisles"): the mouths of the rack aisles on both sides of one cross aisle put their
wait points in it, and those of two facing mouths lay 0.04 m apart (0.2 m for neighbouring mouths), in
slot tables kept per mouth, so two robots were sent to the same spot. Here the same geometry on a small
map: two blocks of three 0.9 m rack aisles (pitch 1.9 m) across a 2.5 m cross aisle, a robot inside each
rack aisle heading out (it holds the aisle) and robots in the cross aisle waiting to go in against it.
The `Coordinator` is driven with positions only (no controller), as the other traffic unit tests do.
"""

from __future__ import annotations

import numpy as np

from planning.scenario import grid_from_rects
from planning.traffic import Coordinator
from planning.traffic.hold_paths import CROWD_CAP, CROWD_RADIUS, SLOT_GAP

R = 0.25
AISLES_Y = (3.0, 4.9, 6.8)          # rack-aisle centre lines [m], 0.9 m wide
WEST, EAST = (2.0, 8.0), (10.5, 16.5)   # the two rack blocks; the cross aisle is 8.0 < x < 10.5
CROSS_X = 9.25


def _map():
    edges = [0.5] + [e for y in AISLES_Y for e in (y - 0.45, y + 0.45)] + [9.5]
    rects = [[x0, edges[i], x1, edges[i + 1]] for x0, x1 in (WEST, EAST) for i in range(0, len(edges), 2)]
    return grid_from_rects(18.5, 10, 0.05, rects=rects)


def _crowd(per_mouth: int) -> tuple[Coordinator, np.ndarray]:
    """Each of the six mouths on the cross aisle held by a robot coming out; ``per_mouth`` robots in the
    cross aisle waiting to go into each. Returns the coordinator and the waiting robots' wait points."""
    co = Coordinator(_map(), R)
    co.router, co.jams = None, None     # the scene is the one cross aisle: no way round, no jam rule
    pos = {}
    for k, y in enumerate(AISLES_Y):
        for x in (6.0, 12.5):           # inside the west and the east rack aisle, heading out, then south
            rid = f"h{k}{x:.0f}"
            co.set_goal(rid, [[x, y], [CROSS_X, y], [CROSS_X, 0.2]], t=0.0, max_speed=0.5)
            pos[rid] = np.array([x, y])
    waiting = []
    for n in range(per_mouth):
        for k, y in enumerate(AISLES_Y):
            for side, goal_x in enumerate((3.0, 15.5)):   # into the west / the east aisle, against h
                rid = f"w{k}{side}{n}"
                start = np.array([CROSS_X, 9.7 - 0.2 * (2 * k + side) - 0.1 * n])
                co.set_goal(rid, [start, [CROSS_X + 0.3 * n, y], [goal_x, y]], t=0.0, max_speed=0.5)
                pos[rid] = start
                waiting.append(rid)
    co.update(0.0, pos)
    assert all(co.holding(r) for r in waiting)
    return co, np.asarray([co._robots[r].path[-1] for r in waiting])


def _apart(pts: np.ndarray) -> np.ndarray:
    d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
    np.fill_diagonal(d, np.inf)
    return d


def test_robots_waiting_at_facing_mouths_of_a_cross_aisle_get_wait_points_apart():
    """Before: the robots waiting for the west and the east aisle of one row were sent 0.07 m apart."""
    _, pts = _crowd(1)
    assert len(pts) == 6
    assert (pts[:, 0] > 8.0).all() and (pts[:, 0] < 10.5).all()   # all in the cross aisle
    assert _apart(pts).min() >= 2 * R + SLOT_GAP - 1e-9


def test_a_crowded_cross_aisle_spreads_its_waiting_robots():
    """Two robots per mouth, twelve in one cross aisle: no wait point ends up with more than
    ``CROWD_CAP`` + 1 others within ``CROWD_RADIUS`` (without the cap: 5 around one), none shared."""
    co, pts = _crowd(2)
    d = _apart(pts)
    assert d.min() >= 2 * R + SLOT_GAP - 1e-9
    assert (d < CROWD_RADIUS).sum(axis=1).max() <= CROWD_CAP + 1
    # every wait point is registered once, across all mouths' tables
    owners = [rid for table in co._slots.values() for rid in table]
    assert len(owners) == len(set(owners)) == 12
