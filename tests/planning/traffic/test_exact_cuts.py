"""Exact speed-ups of the coordinator's update (issue 10, narrow-100 one-shot CPU): each cut gives what the
form it replaces gives, and the record / replay check (`bench.traffic_replay`) finds a changed output."""

from __future__ import annotations

import numpy as np

from planning.grid import OccupancyGrid
from planning.prune import prune, prune_arrays
from planning.scenario import grid_from_rects
from planning.traffic._kernels import PositionTable
from planning.traffic._lane_kernels import MouthCandidates
from planning.traffic.coordinator import Coordinator
from planning.traffic.lanes import LANE_MOVED_M, LANE_STUCK_S, MOUTH_GOAL_M, _StillClocks, _stood_still

CORRIDOR = dict(rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])    # a 0.9 m corridor, mouths at x 3.95, 10.05


def _same(a, b) -> bool:
    return a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_one_lane_pass_gives_both_lane_rules_their_robots() -> None:
    """`MouthCandidates.lanes_found` + `pick` (one compiled pass) equals `near_lanes` at the rule's goal
    distance (`_clear_mouths`) and at any (`_clear_stuck`), robots holding or backing out left out."""
    g = grid_from_rects(14, 4, 0.1, **CORRIDOR)
    rng = np.random.default_rng(5)
    co = Coordinator(g, 0.25)
    co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)       # granted: the west lane in use
    co.set_goal("e", [[12.5, 2.0], [1.0, 2.0]], t=0.0, max_speed=0.5)       # waits east: not a holder
    ids = ["a", "e"] + [f"r{k}" for k in range(12)]
    for r in ids[2:]:
        start = rng.uniform([2.8, 1.0], [4.0, 3.0])
        goal = start + rng.normal(0.0, 0.8, 2) if rng.random() < 0.5 else np.array([0.5, 0.5])
        co.set_goal(r, [start, goal], t=0.0, max_speed=0.5)
    rule = co.lanes
    reach = 2 * co.radius + 0.3
    seen = [0, 0]
    for k in range(40):
        xy = np.array([[2.0 + 0.03 * k, 2.0], [12.5, 2.0]] + [co._robots[r].route[0] + rng.normal(0, 0.3, 2)
                                                             for r in ids[2:]])
        pos = PositionTable(ids, xy)
        co._track_intruders(pos)
        for r in ids[2:]:
            co._robots[r].hold = bool(rng.random() < 0.2)
        exclude = {r: None for r in ids[2:] if rng.random() < 0.2}
        lanes, _c, mouths = rule._lanes(pos, co._labels)
        assert lanes == [(1, 1)]
        found = MouthCandidates().lanes_found(co, pos, reach, MOUTH_GOAL_M, mouths)
        held_ok = {r for r in ids[2:] if rng.random() < 0.5}
        both = rule._lane_candidates.pick_both(co, found, exclude, held_ok)
        for near_only, goal_m in ((True, MOUTH_GOAL_M), (False, np.inf)):
            want = MouthCandidates().near_lanes(co, pos, reach, goal_m, exclude, mouths)
            got = rule._lane_candidates.pick(co, found, exclude, near_only)
            assert _same(got, want)
            seen[near_only] += len(want[0])
            # `pick_both`: the same two answers (the any-goal one with ``held_ok``) at once
            assert _same(both[1 - near_only], rule._lane_candidates.pick(co, found, exclude, near_only,
                                                                          () if near_only else held_ok))
        # and each of its robots' distance to its route's end, as `_clear_stuck` computed it
        assert both[2] == [float(np.hypot(*(p - co._robots[r].route[-1])))
                           for r, p in zip(*both[1][:2], strict=True)]
    assert seen[0] > seen[1] > 0          # both rules had robots, the any-goal rule more


def test_kept_lanes_and_intruders_equal_a_fresh_pass() -> None:
    """A corridor swap, robots now and then pushed into the corridor: the coordinator that keeps the lanes
    in use (`_clear_mouths`) and the intruders (`_track_intruders`) between updates gives, at every
    update, the path changes, intruders (in order) and lanes of one that computes them afresh."""
    g = grid_from_rects(14, 4, 0.1, **CORRIDOR)
    rng = np.random.default_rng(11)
    cos = [Coordinator(g, 0.25), Coordinator(g, 0.25)]     # [kept, afresh]
    ids = []
    for k in range(3):
        for co in cos:
            co.set_goal(f"w{k}", [[1.0 + 0.6 * k, 2.0], [12.0, 1.4 + 0.6 * k]], t=0.0, max_speed=0.5)
            co.set_goal(f"e{k}", [[13.0 - 0.6 * k, 2.0], [2.0, 1.4 + 0.6 * k]], t=0.0, max_speed=0.5)
        ids += [f"w{k}", f"e{k}"]
    xy = np.array([cos[0]._robots[r].route[0] for r in ids], float)
    kept_used = [0, 0]
    intruded = 0
    lanes: list = [[], []]
    for q, co in enumerate(cos):
        original = type(co.lanes)._clear_mouths

        def clear_mouths(self, t, positions, original=original, q=q, co=co):
            fresh = self._lanes(positions, co._labels)[0]     # the lanes at the start of the call
            out = original(self, t, positions)
            lanes[q].append(self._lanes_kept[3][0] if q == 0 and self._lanes_kept else fresh)
            return out

        co.lanes._clear_mouths = clear_mouths.__get__(co.lanes)
    for k in range(1, 500):
        t = 0.05 * k
        for q, r in enumerate(ids):      # drive each robot along its controller path at 0.4 m/s
            path = cos[0]._robots[r].path
            d = path[-1] - xy[q] if len(path) else np.zeros(2)
            n = float(np.hypot(*d))
            xy[q] += d / n * min(0.02, n) if n > 1e-9 else 0.0
        if k % 60 == 30:                 # pushed into the corridor (an intruder)
            xy[int(rng.integers(len(ids)))] = [rng.uniform(4.3, 9.7), 2.0]
        before = (cos[0]._intruders_kept, cos[0].lanes._lanes_kept)
        cos[1]._intruders_kept, cos[1].lanes._lanes_kept = (), ()
        out = [[(c.robot, c.path.tolist(), c.hold) for c in co.update(t, PositionTable(ids, xy))]
               for co in cos]
        assert out[0] == out[1]
        assert list(cos[0]._intruders.items()) == list(cos[1]._intruders.items())
        intruded += bool(cos[1]._intruders)
        assert lanes[0][-1:] == lanes[1][-1:]
        kept_used[0] += before[0] is cos[0]._intruders_kept
        kept_used[1] += bool(before[1]) and before[1] is cos[0].lanes._lanes_kept
    assert intruded > 10 and any(lanes[1])              # intruders and lanes in use were met
    assert kept_used[0] > 100 and kept_used[1] > 100    # both kept values were used


def test_prune_arrays_equals_prune() -> None:
    """`prune_arrays` keeps the cells `prune` keeps (greedy), on random walks over a random map."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        occ = rng.random((30, 40)) < 0.15
        grid = OccupancyGrid(occ, resolution=0.1)
        blocked = grid.inflated(0.0)
        i, j, cells = 20, 15, []
        for _step in range(int(rng.integers(1, 60))):
            cells.append((i, j))
            i = int(np.clip(i + rng.integers(-1, 2), 0, 39))
            j = int(np.clip(j + rng.integers(-1, 2), 0, 29))
        ii = np.array([c[0] for c in cells], np.int64)
        jj = np.array([c[1] for c in cells], np.int64)
        assert prune_arrays(blocked, ii, jj) == prune(grid, cells, 0.0)


def test_replay_finds_a_changed_output() -> None:
    """`bench.traffic_replay`: a recorded corridor swap replays with 0 differences; a recording whose
    route or hold flag is changed does not."""
    from bench.traffic_replay import _digest, _recording_class, _state, compare

    g = grid_from_rects(14, 4, 0.1, **CORRIDOR)
    log: list = []
    co = _recording_class(log, Coordinator)(g, 0.25)
    co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)
    co.set_goal("b", [[12.0, 2.0], [2.0, 2.0]], t=0.0, max_speed=0.5)
    xy = np.array([[2.0, 2.0], [12.0, 2.0]])
    for k in range(1, 250):
        xy = xy + np.array([[0.05, 0.0], [0.0, 0.0]]) * (xy[0, 0] < 11.5)
        co.update(0.1 * k, PositionTable(["a", "b"], xy))

    def replayed(calls) -> list:
        fresh, outs = Coordinator(g, 0.25), []
        for c in calls:
            if c[0] == "goal":
                out = [fresh.set_goal(c[1], c[2], t=c[3], max_speed=c[4], radius=c[5])]
            else:
                out = fresh.update(c[1], PositionTable(c[2], c[3]))
            outs.append((_digest(out), _state(fresh)))
        return outs

    recorded = [tuple(c[-2:]) for c in log]
    assert any(d for d, _s in recorded[2:])          # some update changed a path
    assert compare(recorded, replayed(log)) == 0
    moved = list(log)
    moved[1] = moved[1][:2] + (moved[1][2] + [0.0, 0.1],) + moved[1][3:]   # "b" starts elsewhere
    assert compare(recorded, replayed(moved), show=0) > 0
    flipped = list(recorded)
    flipped[0] = (flipped[0][0], tuple((r, not h, w, f) for r, h, w, f in flipped[0][1]))   # a hold flag
    assert compare(flipped, replayed(log), show=0) == 1


def test_kept_values_follow_changes_the_labels_do_not_show() -> None:
    """Robots standing still (the same labels list every update): a holder that gets a new goal away from
    the passage frees its lane at the next update, and an intruder entry dropped between updates (by
    another rule) is noted again, as a fresh pass does."""
    g = grid_from_rects(14, 4, 0.1, **CORRIDOR)
    ids = ["a", "b", "c"]
    xy = np.array([[5.0, 2.0], [3.4, 1.2], [8.0, 2.0]])     # a holds the corridor from inside, c in it
    cos = [Coordinator(g, 0.25), Coordinator(g, 0.25)]      # [kept, afresh]
    for co in cos:
        co.set_goal("a", [xy[0], [12.0, 2.0]], t=0.0, max_speed=0.5)
        co.set_goal("b", [xy[1], [3.6, 1.0]], t=0.0, max_speed=0.5)
        co.set_goal("c", [[2.0, 3.0], [2.5, 3.2]], t=0.0, max_speed=0.5)    # c's route is elsewhere
    seen = []
    for co in cos:
        rule, original = co.lanes, type(co.lanes)._clear_mouths

        def clear_mouths(self, t, positions, original=original, co=co):
            out = original(self, t, positions)
            if co is cos[0]:
                seen.append(self._lanes_kept[3][0] if self._lanes_kept else None)
            else:
                seen.append(self._lanes(positions, co._labels)[0])
            return out

        rule._clear_mouths = clear_mouths.__get__(rule)
    for k in range(1, 9):
        if k == 4:
            for co in cos:          # a's new goal: it leaves the corridor by the other mouth
                co.set_goal("a", [xy[0], [1.0, 2.0]], t=0.2, max_speed=0.5)
        if k == 6:
            for co in cos:          # c's entry dropped between updates
                co._intruders.pop("c", None)
        cos[1]._intruders_kept, cos[1].lanes._lanes_kept = (), ()
        out = [[(c.robot, c.path.tolist(), c.hold) for c in co.update(0.05 * k, PositionTable(ids, xy))]
               for co in cos]
        assert out[0] == out[1]
        assert list(cos[0]._intruders.items()) == list(cos[1]._intruders.items())
        assert list(cos[0]._intruders.items()) == [("c", 1)]
        assert seen[-2] == seen[-1]
    assert seen[0] == [(1, 2)] and seen[-1] == [(1, 1)]


def test_compiled_route_samples_equal_point_at() -> None:
    """`passages._points_along` (the compiled samples of `PassageMap.crossings`) gives `point_at`'s points
    bit for bit: random polylines with repeated points (zero-length segments), the crossings' half-cell
    samples and sorted arc lengths before the start, past the end and on the vertices."""
    from planning.traffic.passages import _points_along, point_at

    rng = np.random.default_rng(11)
    for q in range(60):
        wp = rng.uniform(0.0, 40.0, (int(rng.integers(2, 9)), 2))     # a map's coordinates [m]
        if q % 3 == 0:
            wp = np.repeat(wp, rng.integers(1, 3, len(wp)), axis=0)     # repeated points
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wp, axis=0).T))])
        total = float(cum[-1])
        half_cells = np.linspace(0.0, total, max(2, int(np.ceil(total / 0.05)) + 1))
        grids = [half_cells, np.sort(np.concatenate([rng.uniform(-1.0, total + 1.0, 30), cum]))]
        for s in grids:
            want = point_at(wp, cum, s)
            got = _points_along(wp, cum, np.ascontiguousarray(s))
            assert got.shape == want.shape and np.array_equal(got, want)


def test_holders_clocks_equal_the_one_robot_clock() -> None:
    """`_StillClocks` (the holders' stood-still clocks, all at once, compiled) gives at every step the robots
    `_stood_still` finds with one dict clock per robot, clocks dropped for robots not given, popped or
    cleared; moves of exactly `LANE_MOVED_M` and waits of exactly `LANE_STUCK_S` included."""
    rng = np.random.default_rng(3)
    names = [f"r{k}" for k in range(12)]
    xy = rng.uniform(0.0, 5.0, (len(names), 2))
    xy[:3, 0] = 0.0                              # r0-r2 step between x 0 and x LANE_MOVED_M only
    clocks, ref = _StillClocks(), {}
    found = stuck = 0
    t = 0.0
    for k in range(600):
        t = t + 0.25 if k % 7 else t + 3.0       # waits of exactly LANE_STUCK_S now and then
        step = rng.random(len(names))
        step[:3] += 0.15
        xy[step < 0.15] += rng.normal(0.0, 0.2, (int((step < 0.15).sum()), 2))
        xy[:3][step[:3] > 0.9, 0] = LANE_MOVED_M - xy[:3][step[:3] > 0.9, 0]   # x 0 <-> exactly the distance
        ids = [names[j] for j in rng.permutation(len(names))[:int(rng.integers(0, len(names) + 1))]]
        if k % 50 == 49:
            clocks.clear()
            ref.clear()
        if k % 13 == 5 and ids:
            clocks.pop(ids[0])
            ref.pop(ids[0], None)
        rows = np.array([names.index(o) for o in ids], np.int64)
        got = {ids[j] for j in clocks.stood_still(xy, rows, clocks.slots(ids), t)}
        want = {o for o in ids if _stood_still(ref, o, xy[names.index(o)].copy(), t)}
        for o in [r for r in ref if r not in ids]:
            del ref[o]
        assert got == want
        assert all((o in clocks) == (o in ref) for o in names)
        found += bool(want)
        stuck += len(want)
    assert found > 50 and stuck > 100             # robots stood still often enough to be found


def _stood_still_hypot(clocks: dict, rid: str, q: np.ndarray, t: float) -> bool:
    """`_stood_still` as it was: numpy's ``hypot`` of the differences every time."""
    got = clocks.get(rid)
    if got is None or float(np.hypot(*(q - got[0]))) >= LANE_MOVED_M:
        clocks[rid] = (q.copy(), t)
        return False
    return t - got[1] >= LANE_STUCK_S


def test_stood_still_equals_the_hypot_form() -> None:
    """`_stood_still` (``hypot`` skipped for a move surely shorter than `LANE_MOVED_M`) gives the answers
    and clocks of the form that computes it every time: random walks, moves of exactly `LANE_MOVED_M` and
    within a few ulps of it along any direction, far from the origin, and NaN positions."""
    rng = np.random.default_rng(7)
    new: dict = {}
    old: dict = {}
    near = 0
    for k in range(20000):
        rid = f"r{int(rng.integers(6))}"
        t = 0.05 * k
        got = old.get(rid)
        if got is None or rng.random() < 0.2:
            q = rng.uniform(-60.0, 60.0, 2)
        else:
            a = got[0]
            ang = rng.uniform(0.0, 2 * np.pi)
            u = rng.random()
            r = (LANE_MOVED_M * (1 + rng.integers(-4, 5) * 2.0 ** -52) if u < 0.4 else
                 rng.uniform(0.0, 2 * LANE_MOVED_M))
            q = a + r * np.array([np.cos(ang), np.sin(ang)])
            if u > 0.9:
                q = a + [LANE_MOVED_M, 0.0] if u > 0.95 else a + [0.0, -LANE_MOVED_M]
            if rng.random() < 0.01:
                q = np.array([np.nan, q[1]])
            near += abs(float(np.hypot(*(q - a))) - LANE_MOVED_M) < 1e-12
        assert _stood_still(new, rid, q, t) == _stood_still_hypot(old, rid, q, t)
        assert new.keys() == old.keys() and all(
            np.array_equal(new[o][0], old[o][0], equal_nan=True) and new[o][1] == old[o][1] for o in old)
    assert near > 1000


def test_route_ends_kept_equal_a_fresh_gather() -> None:
    """`MouthCandidates._route_ends` (the routes' ends kept between updates, rows of a changed route read
    again) equals a fresh gather of every robot's route end after route changes, an emptied route, new
    goals and a removed robot."""
    g = grid_from_rects(14, 4, 0.1, **CORRIDOR)
    rng = np.random.default_rng(2)
    co = Coordinator(g, 0.25)
    ids = [f"r{k}" for k in range(8)]
    for r in ids:
        co.set_goal(r, [rng.uniform([0.5, 0.5], [3.5, 3.5]), rng.uniform([0.5, 0.5], [3.5, 3.5])], t=0.0,
                    max_speed=0.5)
    cand = MouthCandidates()
    changed = 0
    for k in range(60):
        if k % 3 == 0:        # a robot's route replaced (``route_epoch``), now and then by an empty one
            rb = co._robots[list(co._robots)[int(rng.integers(len(co._robots)))]]
            co._set_route(rb, np.zeros((0, 2)) if k % 9 == 0 else rng.uniform(0.5, 3.5, (3, 2)))
            changed += 1
        if k == 30:
            co.set_goal("r0", [[1.0, 1.0], [2.0, 3.0]], t=1.0, max_speed=0.5)    # a new record (``version``)
        if k == 45:
            co.remove("r1")
        live = list(co._robots)
        pos = PositionTable(live, np.array([co._robots[r].route[0] if len(co._robots[r].route) else [1.0, 1.0]
                                            for r in live]))
        co._track_intruders(pos)
        row = co._points[1]
        cand._route_ends(co, row)
        want = np.array([co._robots[r].route[-1] if len(co._robots[r].route) else (np.nan, np.nan)
                         for r in row])
        assert np.array_equal(cand._ends, want, equal_nan=True)
    assert changed == 20
