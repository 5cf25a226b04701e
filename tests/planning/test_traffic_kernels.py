"""The coordinator's batch kernels (`planning.traffic._kernels`) give exactly what the one-robot forms do."""

from __future__ import annotations

import numpy as np

from planning.grid import OccupancyGrid
from planning.guidance import segment_clear
from planning.scenario import grid_from_rects
from planning.traffic._kernels import (
    Packed,
    PositionTable,
    jam_band,
    jam_blockers,
    pack,
    project_many,
    project_rows,
    route_left_many,
)
from planning.traffic.coordinator import Coordinator
from planning.traffic.jams import JamParams, JamRule, _dist_to_polyline, route_left
from planning.traffic.passages import passage_map, segments_clear
from planning.traffic.repairs import _project_on
from planning.traffic.turns import positions_array
from planning.waypoints import _segment_clear_numpy


def _routes(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        k = int(rng.integers(1, 8))
        wp = np.cumsum(rng.normal(0.0, 2.0, (k, 2)), axis=0)
        if k > 2 and rng.random() < 0.3:
            wp[1] = wp[0]                      # a zero-length segment
        out.append(wp)
    return out


def test_project_many_equals_one_robot_projection() -> None:
    rng = np.random.default_rng(3)
    routes = [r for r in _routes(rng, 200) if len(r) >= 2]
    cums = [np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(r, axis=0).T))]) for r in routes]
    pts = rng.normal(0.0, 4.0, (len(routes), 2))
    s_prev = rng.uniform(0.0, 5.0, len(routes))
    ahead = rng.uniform(0.5, 6.0, len(routes))
    flat, off = pack(routes)
    s, d = project_many(flat, np.concatenate(cums), off, pts, np.arange(len(routes)), s_prev, ahead)
    for k, (wp, cum) in enumerate(zip(routes, cums, strict=True)):
        assert (s[k], d[k]) == _project_on(wp, cum, pts[k, 0], pts[k, 1], s_prev[k], ahead[k])


def test_project_rows_equals_the_python_window() -> None:
    """`project_rows` computes each window as `Coordinator._project_all` does in Python (also for a robot
    never projected, ``t_s = -inf``, and one projected after ``t``), on rows picked out of a larger array."""
    rng = np.random.default_rng(8)
    routes = [r for r in _routes(rng, 200) if len(r) >= 2]
    n = len(routes)
    cums = [np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(r, axis=0).T))]) for r in routes]
    xy = rng.normal(0.0, 4.0, (2 * n, 2))
    rows = rng.permutation(2 * n)[:n].astype(np.int64)
    s_prev = rng.uniform(0.0, 5.0, n)
    t = 12.3
    t_s = t - rng.uniform(-0.2, 1.0, n)
    t_s[::7] = -np.inf
    speed = rng.uniform(0.2, 1.5, n)
    flat, off = pack(routes)
    lo, hi = off[:-1], off[1:]            # routes and arc lengths have the same offsets here
    out = np.full((n, 2), np.nan)
    assert project_rows(flat, np.concatenate(cums), lo, hi, lo, xy, rows, s_prev, t_s, speed, t, out) == n
    s, d = out[:, 0], out[:, 1]
    for k in range(n):
        dt = t - float(t_s[k])
        ahead = 3.0 + 1.5 * float(speed[k]) * (0.0 if dt < 0.0 else dt)
        q = rows[k]
        assert (s[k], d[k]) == _project_on(routes[k], cums[k], xy[q, 0], xy[q, 1], s_prev[k], ahead)


def test_route_left_many_equals_route_left() -> None:
    rng = np.random.default_rng(4)
    routes = _routes(rng, 200) + [np.zeros((0, 2))]
    pts = rng.normal(0.0, 4.0, (len(routes), 2))
    packed = Packed()
    got = route_left_many(routes, pts, packed)
    assert got.tolist() == [route_left(r, p) for r, p in zip(routes, pts, strict=True)]
    again = route_left_many(routes, pts + 0.5, packed)           # the same routes: packed once
    assert again.tolist() == [route_left(r, p + 0.5) for r, p in zip(routes, pts, strict=True)]


def test_packed_repacks_when_a_route_changes() -> None:
    a, b = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 1.0], [2.0, 1.0], [2.0, 3.0]])
    packed = Packed()
    flat, off = packed([a, b])
    assert off.tolist() == [0, 2, 5] and np.array_equal(flat, np.vstack([a, b]))
    c = np.array([[5.0, 5.0], [6.0, 5.0]])
    flat, off = packed([a, c])
    assert off.tolist() == [0, 2, 4] and np.array_equal(flat, np.vstack([a, c]))


def test_segments_clear_equals_segment_clear() -> None:
    rng = np.random.default_rng(5)
    occ = rng.random((40, 60)) < 0.08
    grid = OccupancyGrid(occ, resolution=0.1, origin=(-1.3, 0.7))
    blocked = grid.inflated(0.1)
    for _ in range(20):
        a = rng.uniform([-1.5, 0.5], [5.0, 5.0])
        b = rng.uniform([-1.5, 0.5], [5.0, 5.0], (30, 2))
        b[0] = a                                                   # a segment of length 0
        got = segments_clear(grid, a, b, blocked)
        assert got.tolist() == [_segment_clear_numpy(grid, blocked, a, q) for q in b]
        assert got.tolist() == [segment_clear(grid, a, q, blocked=blocked) for q in b]   # (compiled)


def test_mouth_zone_and_passage_cells_match_the_full_scans() -> None:
    g = grid_from_rects(14, 6, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 3.55], [4, 4.45, 10, 6]])
    pm = passage_map(g, 0.25)
    assert len(pm.passages) == 2
    for p in pm.passages:
        jj, ii = np.nonzero(pm.label == p)
        got = pm.passage_cells(p)
        assert np.array_equal(got[0], jj) and np.array_equal(got[1], ii)
    zone = pm.mouth_zone(0.8)
    cells = np.argwhere(np.ones(pm.label.shape, bool))              # (j, i)
    w = g.cells_to_world(cells[:, ::-1])
    near = np.zeros(len(w), bool)
    for m in pm.mouth_passage:
        near |= np.hypot(*(w - pm.mouth_centre(m)).T) < 0.8 + 0.1 * 0.7072
    assert np.array_equal(zone.ravel() > 0, near)


def test_position_table_is_a_positions_dict_with_its_array() -> None:
    xy = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    pt = PositionTable(["a", "b", "c"], xy)
    assert dict(pt).keys() == {"a", "b", "c"} and list(pt["b"]) == [3.0, 4.0]
    assert "b" in pt and "d" not in pt and pt.get("d") is None and pt.get("d", 1) == 1
    assert pt.get("c").tolist() == [5.0, 6.0] and [v.tolist() for v in pt.values()] == xy.tolist()
    assert [(r, v.tolist()) for r, v in pt.items()] == [("a", [1.0, 2.0]), ("b", [3.0, 4.0]),
                                                          ("c", [5.0, 6.0])]
    xy[0] = 9.0                                  # a copy: the caller's later changes do not reach it
    assert pt["a"].tolist() == [1.0, 2.0]
    again = PositionTable(["a", "b", "c"], np.column_stack([xy, np.zeros(3)]))   # ids as before, 3 columns
    assert again["a"].tolist() == [9.0, 9.0] and again.xy.shape == (3, 2) and again.xy.flags.c_contiguous
    other = PositionTable(("c", "a"), xy[:2])
    assert other["c"].tolist() == [9.0, 9.0] and list(other) == ["c", "a"] and other.ids == ["c", "a"]
    assert positions_array(pt, ["a", "b", "c"]) is pt.xy
    assert positions_array(pt, ["c", "a"]).tolist() == [[5.0, 6.0], [1.0, 2.0]]


def test_coordinator_update_same_with_a_dict_or_a_table() -> None:
    """Two robots meet head-on in a 0.9 m corridor; the updates give the same paths either way."""
    g = grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])
    runs = []
    for use in (False, True, "heading"):
        co = Coordinator(g, 0.25)
        co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)
        co.set_goal("b", [[12.0, 2.0], [2.0, 2.0]], t=0.0, max_speed=0.5)
        xy = np.array([[2.0, 2.0], [12.0, 2.0]])
        out = []
        for k in range(1, 200):
            t = 0.1 * k
            xy = xy + np.array([[0.05, 0.0], [0.0, 0.0]]) * (xy[0, 0] < 11.5)
            if use == "heading":       # (x, y, heading) rows, as a node may hold them
                pos = {"a": np.append(xy[0], 0.3), "b": np.append(xy[1], -1.0)}
            else:
                pos = PositionTable(["a", "b"], xy) if use else {"a": xy[0], "b": xy[1]}
            out.append([(c.robot, c.path.tolist(), c.hold) for c in co.update(t, pos)])
        runs.append(out)
    assert runs[0] == runs[1] == runs[2]
    assert any(out for out in runs[0])


def test_windowed_projection_equals_full_scan_at_window_edges() -> None:
    """`_project_window` skips the segments outside the window: the same (s, d) as `_project_on` also when
    the window starts or ends exactly at a waypoint's arc length, for points on, beside and far from
    long routes (where the skip matters), with zero-length segments and an infinite window."""
    from planning.traffic._kernels import _project_window

    rng = np.random.default_rng(11)
    for _ in range(300):
        k = int(rng.integers(2, 60))
        wp = np.cumsum(rng.normal(0.0, 1.0, (k, 2)), axis=0)
        if k > 3:
            wp[2] = wp[1]
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wp, axis=0).T))])
        j = int(rng.integers(0, k))
        cases = [(cum[j] + 1.0, 2.0), (cum[j] - 2.0, float(cum[-1])), (cum[j], 0.0), (cum[j] + 1.0, np.inf),
                 (float(rng.uniform(-3.0, cum[-1] + 3.0)), float(rng.uniform(0.0, 5.0)))]
        for q in (wp[j], wp[j] + rng.normal(0.0, 0.3, 2), rng.normal(0.0, 20.0, 2)):
            for s_prev, ahead in cases:
                got = _project_window(wp, cum, float(q[0]), float(q[1]), float(s_prev), float(ahead))
                assert got == _project_on(wp, cum, float(q[0]), float(q[1]), float(s_prev), float(ahead))


def test_point_at_of_one_arc_length_equals_the_array_form() -> None:
    """`point_at` of a one-element list (the hold paths' call, on Python floats) gives what the array form
    gives: inside, at waypoints, past the ends, on zero-length segments, NaN and infinities."""
    from planning.traffic.passages import point_at

    rng = np.random.default_rng(5)
    for _ in range(600):
        k = int(rng.integers(2, 10))
        wp = np.cumsum(rng.normal(0.0, 1.0, (k, 2)), axis=0)
        if rng.random() < 0.3:
            wp[1] = wp[0]
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wp, axis=0).T))])
        at = (float(rng.uniform(-1.0, cum[-1] + 1.0)), float(cum[int(rng.integers(0, k))]))
        for s in (*at, np.nan, np.inf, -np.inf, 0.0):
            one, arr = point_at(wp, cum, [s]), point_at(wp, cum, np.array([s]))
            assert one.shape == arr.shape == (1, 2)
            assert np.array_equal(one, arr, equal_nan=True)


def _off_passages_numpy(rule, pts):
    grid = rule.co.grid
    c = grid.world_to_cells(pts)
    ok = (c[:, 0] >= 0) & (c[:, 0] < grid.width) & (c[:, 1] >= 0) & (c[:, 1] < grid.height)
    out = np.zeros(len(c), bool)
    out[ok] = rule._to_passage[c[ok, 1], c[ok, 0]] >= rule.params.passage_distance
    return out


def _band_numpy(path, pos, look_ahead):
    pts = [pos]
    left = look_ahead
    if len(path) >= 2:
        k0 = int(np.argmin(np.hypot(*(path - pos).T)))
        k0 = min(k0 + 1, len(path) - 1) if np.hypot(*(path[k0] - pos)) < 0.3 else k0
        for q in path[k0:]:
            seg = float(np.hypot(*(q - pts[-1])))
            if seg >= left:
                pts.append(pts[-1] + (q - pts[-1]) * (left / max(seg, 1e-9)))
                break
            pts.append(q)
            left -= seg
    return np.asarray(pts)


def _pocket_numpy(rule, b, k, P, R, band, taken):
    """`JamRule._pocket` as it was written in numpy (the reference of `_kernels.pocket_pick`)."""
    p, co = rule.params, rule.co
    grid = co.grid
    here = P[b]
    ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    cand = np.concatenate([here + r * np.column_stack([np.cos(ang), np.sin(ang)]) for r in p.pocket_radii])
    df = grid.distance_field()
    cells = grid.world_to_cells(cand)
    inside = ((cells[:, 0] >= 0) & (cells[:, 0] < grid.width) & (cells[:, 1] >= 0)
              & (cells[:, 1] < grid.height))
    room = np.zeros(len(cand), bool)
    ci = cells[inside]
    room[inside] = df[ci[:, 1], ci[:, 0]] > R[b] + p.wall_clearance
    room &= rule._off_passages(cand)
    room &= _dist_to_polyline(cand, band) >= R[b] + R[k] + p.gap + 0.1
    others, r_o = np.delete(P, b, axis=0), np.delete(R, b)
    dd = np.hypot(*(cand[:, None, :] - others[None, :, :]).transpose(2, 0, 1))
    room &= (dd >= R[b] + r_o[None, :] + p.gap).all(axis=1)
    if taken:
        dt = np.hypot(*(cand[:, None, :] - np.asarray(taken)[None, :, :]).transpose(2, 0, 1))
        room &= (dt >= 2 * R[b] + p.gap).all(axis=1)
    d_k = float(np.hypot(*(here - P[k])))
    room &= np.hypot(*(cand - P[k]).T) >= d_k
    for j in np.flatnonzero(room)[np.argsort(np.hypot(*(cand[room] - here).T), kind="stable")]:
        q = cand[j]
        if _dist_to_polyline(P[k][None, :], np.asarray([here, q]))[0] < min(d_k, R[b] + R[k] + p.gap) - 1e-6:
            continue
        if segment_clear(grid, here, q, blocked=co._blocked):
            return q
    return None


def test_jam_kernels_equal_the_numpy_forms() -> None:
    """`jam_band`, `off_passages`, `jam_blockers` and `pocket_pick` (via `JamRule`) against the numpy forms
    they replace, on random crowds in a map with racks and a passage (pockets found and refused)."""
    g = grid_from_rects(16, 10, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4], [2, 6, 3, 9], [11, 6, 14, 7]])
    co = Coordinator(g, 0.25)
    rule = co.jams = JamRule(co, JamParams(along_route=False))   # the nearest pocket: the kernel's order
    p = rule.params
    rng = np.random.default_rng(11)
    found = 0
    for _ in range(120):
        n = int(rng.integers(2, 30))
        P = rng.uniform([0.3, 0.3], [15.7, 9.7], (n, 2))
        R = rng.choice([0.25, 0.3], n)
        step = rng.normal(0.0, 0.08, (n, 2))
        still = rng.random(n) < 0.5
        k = int(rng.integers(n))
        band = np.vstack([P[k], P[k] + np.cumsum(rng.normal(0.0, 0.8, (int(rng.integers(0, 4)), 2)), axis=0)])
        path = np.vstack([P[k] + rng.normal(0.0, 0.2, 2),
                          P[k] + np.cumsum(rng.normal(0.0, 0.8, (int(rng.integers(0, 6)), 2)), axis=0)])
        assert jam_band(path, P[k, 0], P[k, 1], p.look_ahead).tolist() == \
            _band_numpy(path, P[k], p.look_ahead).tolist()
        off = np.vstack([P, rng.uniform(-1.0, 17.0, (20, 2))])
        assert rule._off_passages(off).tolist() == _off_passages_numpy(rule, off).tolist()
        d_band = _dist_to_polyline(P, band)
        to_k = P[k] - P
        towards = np.einsum("ij,ij->i", step, to_k) / np.maximum(np.hypot(*to_k.T), 1e-9)
        block = (d_band < R + R[k] + p.gap) & (still | (towards >= p.approach * p.period))
        block[k] = False
        assert jam_blockers(P, R, step, still, band, k, p.gap, p.approach * p.period).tolist() == \
            np.flatnonzero(block).tolist()
        taken = [P[int(rng.integers(n))] + rng.normal(0.0, 1.0, 2) for _ in range(int(rng.integers(0, 3)))]
        for b in range(n):
            if b == k:
                continue
            want = _pocket_numpy(rule, b, k, P, R, band, taken)
            got = rule._pocket(b, k, P, R, band, taken)
            assert (want is None and got is None) or (got is not None and want.tolist() == got.tolist())
            found += want is not None
    assert found > 500  # 1385 pockets compared at this seed


def test_mouth_lanes_into_reused_buffers_equals_mouth_lanes() -> None:
    """`_mouth_lanes_into` on buffers left dirty by an earlier call gives `_mouth_lanes`' rows and hits."""
    from planning.traffic._lane_kernels import _mouth_lanes, _mouth_lanes_into

    rng = np.random.default_rng(13)
    zone = (rng.random((40, 60)) < 0.5).astype(np.int8)
    rows_b, hit_b = np.full(80, 7, np.int64), np.ones((80, 3), np.bool_)     # dirty
    for _ in range(5):
        pts = rng.uniform(-0.5, 6.5, (60, 2))
        goals = pts + rng.normal(0.0, 0.8, (60, 2))
        lab = (rng.random(60) < 0.2).astype(np.int64)
        centres = rng.uniform(0.0, 6.0, (3, 2))
        rows, hit = _mouth_lanes(pts, goals, lab, zone, 0.0, 0.0, 0.1, 1.0, centres, 1.5)
        m = _mouth_lanes_into(pts, goals, lab, zone, 0.0, 0.0, 0.1, 1.0, centres, 1.5, rows_b, hit_b)
        assert m == len(rows) > 0
        assert np.array_equal(rows_b[:m], rows) and np.array_equal(hit_b[:m], hit)


def test_mouth_lane_pairs_equal_mouth_lanes_and_numpy_distances() -> None:
    """`_mouth_lane_pairs_into` (the lane rule's pass, `MouthCandidates.lanes_found`) gives `_mouth_lanes`'
    rows at any goal distance, its hits as (row, lane) pairs, each row's goal test as numpy's ``hypot(p - g) <
    near`` and its distance to its route's end as numpy's ``hypot`` of the differences, bit for bit (NaN for
    no route), on dirty buffers; rows near two lanes and ends 1.0 m away (the rule's bound) included."""
    from planning.traffic._lane_kernels import _mouth_lane_pairs_into, _mouth_lanes

    rng = np.random.default_rng(17)
    zone = (rng.random((40, 60)) < 0.5).astype(np.int8)
    n, nl = 60, 3
    rows_b, near_b, dend_b = np.full(n, 7, np.int64), np.ones(n, np.bool_), np.full(n, 9.0)
    pq_b, pl_b = np.full(n * nl, 5, np.int64), np.full(n * nl, 5, np.int64)
    two = seen_nan = 0
    for _ in range(20):
        pts = rng.uniform(-0.5, 6.5, (n, 2))
        goals = pts + rng.normal(0.0, 0.8, (n, 2))
        ends = pts + rng.normal(0.0, 0.8, (n, 2))
        ends[:5] = pts[:5] + [0.6, 0.8]                       # 1.0 m (the rule's bound), in floats
        goals[5:10] = pts[5:10] + [0.6, 0.8]
        ends[rng.random(n) < 0.1] = np.nan                    # no route
        lab = (rng.random(n) < 0.2).astype(np.int64)
        centres = rng.uniform(0.0, 6.0, (nl, 2))
        centres[1] = centres[0] + [0.5, 0.0]                  # two lanes side by side
        rows, hit = _mouth_lanes(pts, goals, lab, zone, 0.0, 0.0, 0.1, np.inf, centres, 1.5)
        m, npair = _mouth_lane_pairs_into(pts, goals, ends, lab, zone, 0.0, 0.0, 0.1, 1.0, centres, 1.5,
                                          rows_b, near_b, dend_b, pq_b, pl_b)
        assert m == len(rows) > 0 and np.array_equal(rows_b[:m], rows)
        q, li = np.nonzero(hit)
        assert npair == len(q) and np.array_equal(pq_b[:npair], q) and np.array_equal(pl_b[:npair], li)
        P, G, E = pts[rows], goals[rows], ends[rows]
        assert np.array_equal(near_b[:m], np.hypot(P[:, 0] - G[:, 0], P[:, 1] - G[:, 1]) < 1.0)
        want = np.hypot(P[:, 0] - E[:, 0], P[:, 1] - E[:, 1])
        assert np.array_equal(dend_b[:m], want, equal_nan=True)
        one = np.array([float(np.hypot(*(P[k] - E[k]))) for k in range(m)])   # `_clear_stuck`'s old form
        assert np.array_equal(dend_b[:m], one, equal_nan=True)
        two += int((hit.sum(axis=1) > 1).sum())
        seen_nan += int(np.isnan(dend_b[:m]).sum())
    assert two > 0 and seen_nan > 0


def test_holder_entries_follow_grants_releases_and_drops() -> None:
    """`holder_entries` is the holders table walked in order, after every grant, release and new goal."""
    from planning.traffic._lane_kernels import holder_entries

    g = grid_from_rects(14, 4, 0.1, rects=[[4, 0, 10, 1.55], [4, 2.45, 10, 4]])
    co = Coordinator(g, 0.25)

    def walked() -> list:
        return [(p, o, d) for p, held in co._holders.items() for o, d in held.items()]

    assert holder_entries(co) == walked() == []
    co.set_goal("a", [[2.0, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)      # granted at once
    co.set_goal("c", [[2.5, 2.0], [12.0, 2.0]], t=0.0, max_speed=0.5)      # the same way: a convoy
    assert holder_entries(co) == walked() and len(walked()) == 2
    co.set_goal("a", [[2.0, 2.0], [1.0, 2.0]], t=1.0, max_speed=0.5)       # a new goal: "a" dropped
    assert holder_entries(co) == walked() and [o for _p, o, _d in walked()] == ["c"]
    co.remove("c")
    assert holder_entries(co) == walked() == []
