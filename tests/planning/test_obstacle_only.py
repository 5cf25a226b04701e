"""Obstacle-only rows (`RobotBatch.obstacle_only`: other workers' robots, a worker's resting ones, entered
with `Controller.set_obstacle_robots`) cost only what being an obstacle needs.

The served robots' outputs are bit for bit those of the same rows entered as full robots without a path
(`set_robot`, what every such row was before), in the node's order (own robots first) and interleaved; two
robots closing head-on, each stepped at its own sub-tick with the other as an obstacle-only row (K = 4), pass
without contact exactly as with full rows; and the rows' own stages do not run: the pair finders and the
anchor rule see only the served rows, and an obstacle-only row whose own fields are poisoned with NaN (path,
carried command, state) gets a zero command, "idle", its stored state untouched, and no NaN reaches a served
robot (from `OWN_ROWS_MIN` obstacle-only rows on; below it the pair finders and the safety program still skip
them)."""

from __future__ import annotations

import numpy as np
import pytest

import planning.control.pipeline as pipeline
import planning.safety as safety
from planning.controller import Controller, ControllerParams, Tracks
from planning.grid import OccupancyGrid

R = 0.2


def _grid() -> OccupancyGrid:
    occ = np.zeros((30, 30), bool)
    occ[15, 3:12] = True  # a wall: the static field and the wall rule matter
    return OccupancyGrid(occ, resolution=0.5)


def _pair(bulk: bool, n: int = 24, m: int = 30, seed: int = 5) -> tuple[Controller, list[str], np.ndarray,
                                                                      list[str], np.ndarray]:
    rng = np.random.default_rng(seed)
    c = Controller(ControllerParams(mode="elliptic"), _grid())
    own = [f"r{k}" for k in range(n)]
    start = rng.uniform(1.0, 14.0, (n, 2))
    for k, r in enumerate(own):
        c.set_robot(r, radius=R, max_speed=0.5, kinematics="diff-drive" if k % 5 == 0 else "holonomic")
        if k % 7 != 3:  # some own robots idle (no path): served, command 0, they still step aside
            c.set_path(r, np.array([start[k], start[k] + [3.0, 4.0], start[k] + [6.0, 2.0]]))
    others = [f"~p{k}" for k in range(m)]
    opos = rng.uniform(1.0, 14.0, (m, 2))
    if bulk:
        c.set_obstacle_robots(others, np.full(m, R), 0.5)
    else:
        for p in others:
            c.set_robot(p, radius=R, max_speed=0.5)
    return c, own, start, others, opos


def _served_outputs(bulk: bool, order: str, steps: int = 40) -> list[bytes]:
    c, own, xy, others, opos = _pair(bulk)
    rng = np.random.default_rng(9)
    vel = np.zeros_like(xy)
    ovel = rng.uniform(-0.4, 0.4, opos.shape)
    out = []
    for s in range(steps):
        yaw = np.arctan2(vel[:, 1], vel[:, 0] + 1e-9)
        mine = {r: [*xy[k], yaw[k], *vel[k]] for k, r in enumerate(own)}
        theirs = {p: [*opos[k], 0.0, *ovel[k]] for k, p in enumerate(others) if (k + s) % 4}
        if order == "interleaved":  # obstacle rows between served ones: the index path, not the prefix slice
            items = list(theirs.items())
            poses = {}
            for k, (r, v) in enumerate(mine.items()):
                poses[r] = v
                if items and k % 2:
                    p, w = items.pop()
                    poses[p] = w
            poses.update(items)
        else:
            poses = {**mine, **theirs}
        tracks = (Tracks(rng.uniform(1, 14, (4, 2)), rng.uniform(-1, 1, (4, 2)), np.full(4, 0.3),
                         [f"t{i}" for i in range(4)]) if s % 2 else Tracks.empty())
        age = {r: 0.01 * (k % 4) for k, r in enumerate(poses)} if s % 3 else None
        res = c.step(0.05 * s, poses, tracks, 0.05, age)
        served = [k for k, r in enumerate(res.ids) if r[0] != "~"]
        assert [res.ids[k] for k in served] == own
        out.append(b"".join(np.ascontiguousarray(np.asarray(a)[served]).tobytes() for a in (
            res.cmd_xy, res.cmd_vw, res.anchor_index, res.anchor, res.f_att, res.f_rep, res.f_escape,
            res.f_static, res.threat, res.safety_changed)) + repr(([res.state[k] for k in served],
                                                                   res.replan)).encode())
        vel = np.asarray(res.cmd_xy)[served]
        xy = xy + vel * 0.05
        opos = opos + ovel * 0.05
    return out


@pytest.mark.parametrize("order", ["own-first", "interleaved"])
@pytest.mark.parametrize("own_rows_min", [1, pipeline.OWN_ROWS_MIN])  # per-row stages on served rows / all
def test_served_robots_step_as_with_full_rows(order, own_rows_min, monkeypatch):
    monkeypatch.setattr(pipeline, "OWN_ROWS_MIN", own_rows_min)
    assert _served_outputs(True, order) == _served_outputs(False, order)


def _head_on(bulk: bool) -> tuple[float, np.ndarray, list[np.ndarray]]:
    """One worker at K = 4: robot a stepped at sub-ticks 0, b at 2 of each 50 ms period, each with the other's
    last pose as an obstacle-only row (`~a`, `~b`), 8 m apart head-on at 0.5 m/s, driving their commands."""
    c = Controller(ControllerParams(mode="guided"))
    xy = {"a": np.array([0.0, 0.0]), "b": np.array([8.0, 0.0])}
    for r, goal in (("a", [8.0, 0.0]), ("b", [0.0, 0.0])):
        c.set_robot(r, radius=R, max_speed=0.5)
        c.set_path(r, np.array([xy[r], goal]))
    if bulk:
        c.set_obstacle_robots(["~a", "~b"], np.full(2, R), 0.5)
    else:
        c.set_robot("~a", radius=R, max_speed=0.5)
        c.set_robot("~b", radius=R, max_speed=0.5)
    cmd = {"a": np.zeros(2), "b": np.zeros(2)}
    seen = {"a": (xy["a"].copy(), np.zeros(2)), "b": (xy["b"].copy(), np.zeros(2))}  # last pose, velocity
    least, cmds = np.inf, []
    h = 0.0125
    for j in range(4 * 20 * 25):  # 25 s of sub-ticks
        t = j * h
        for r in "ab":
            xy[r] = xy[r] + cmd[r] * h
        least = min(least, float(np.hypot(*(xy["a"] - xy["b"]))))
        if j % 4 in (0, 2):
            r = "a" if j % 4 == 0 else "b"
            o = "b" if r == "a" else "a"
            seen[r] = (xy[r].copy(), cmd[r].copy())
            q, v = seen[o]
            poses = {r: [*xy[r], 0.0, *cmd[r]], "~" + o: [*q, 0.0, *v]}
            res = c.step(t, poses, Tracks.empty(), 0.05)
            assert res.ids == [r, "~" + o]
            cmd[r] = np.asarray(res.cmd_xy[0], float)
            cmds.append(res.cmd_xy[0].copy())
    return least, np.array([xy["a"], xy["b"]]), cmds


def test_head_on_at_subticks_passes_as_with_full_rows(monkeypatch):
    monkeypatch.setattr(pipeline, "OWN_ROWS_MIN", 1)  # one obstacle-only row: the served rows alone
    least, end, cmds = _head_on(True)
    ref_least, ref_end, ref_cmds = _head_on(False)
    assert np.array_equal(np.array(cmds), np.array(ref_cmds))  # bit for bit the full rows' commands
    assert least == ref_least and np.array_equal(end, ref_end)
    assert least >= 2 * R  # no contact
    assert end[0, 0] > 7.0 and end[1, 0] < 1.0  # both passed and arrived near their goals


@pytest.mark.parametrize("n, m", [(10, 14), (20, pipeline.OWN_ROWS_MIN)])
def test_obstacle_only_rows_own_stages_do_not_run(n, m, monkeypatch):
    if m < pipeline.OWN_ROWS_MIN:
        monkeypatch.setattr(pipeline, "OWN_ROWS_MIN", 1)
    c, own, xy, others, opos = _pair(True, n=n, m=m)
    ref, *_ = _pair(False, n=n, m=m)
    s = c.slots
    poisoned = s.index(others)
    # the rows' own fields, which only their own stages read: a path of NaN, a NaN command, a far anchor
    s["n_waypoints"][poisoned] = 3
    s["waypoints"][poisoned] = np.nan
    s["remaining"][poisoned] = np.nan
    s["cmd"][poisoned] = np.nan
    s["cmd_t"][poisoned] = 0.0
    s["anchor_index"][poisoned] = 2
    s["ref_pos"][poisoned] = np.nan
    seen: dict[str, list[int]] = {"pairs": [], "safety_pairs": [], "anchors": []}
    real_pairs, real_safety = pipeline.pairs, safety._controller._pairs
    real_anchors = pipeline.anchors_kernel  # the anchor rule, compiled (planning.control.fused)

    def count(name, f):
        def wrapped(pos, *a, **k):
            seen[name].append(len(pos))
            return f(pos, *a, **k)
        return wrapped

    monkeypatch.setattr(pipeline, "pairs", count("pairs", real_pairs))
    monkeypatch.setattr(safety._controller, "_pairs", count("safety_pairs", real_safety))
    monkeypatch.setattr(pipeline, "anchors_kernel", count("anchors", real_anchors))
    before = {name: col[poisoned].copy() for name, col in s.cols.items()}
    ovel = np.tile([0.3, -0.2], (len(others), 1))
    for step in range(5):
        poses = {**{r: [*xy[k], 0.0, 0.0, 0.0] for k, r in enumerate(own)},
                 **{p: [*opos[k], 0.0, *ovel[k]] for k, p in enumerate(others)}}
        want = ref.step(0.05 * step, poses, Tracks.empty(), 0.05)  # full rows: every row searched
        for v in seen.values():
            v.clear()
        res = c.step(0.05 * step, poses, Tracks.empty(), 0.05)
        # the served rows alone went through the pair finders and the anchor rule
        assert seen == {"pairs": [len(own)], "safety_pairs": [len(own)], "anchors": [len(own)]}
        k = len(own)
        for name in ("cmd_xy", "cmd_vw", "anchor", "f_att", "f_rep", "f_escape", "f_static",
                     "safety_changed"):
            got = np.asarray(getattr(res, name))
            assert np.array_equal(got[:k], np.asarray(getattr(want, name))[:k]), name  # no NaN reached them
            assert not np.any(got[k:]), name  # nothing of their own: zero command, no forces
        assert res.state[:k] == want.state[:k] and res.state[k:] == ["idle"] * len(others)
        assert np.isfinite(res.cmd_xy).all()
        xy = xy + np.asarray(res.cmd_xy)[:k] * 0.05
    for name, col in s.cols.items():  # their stored rows untouched: state neither started nor stored
        assert np.array_equal(col[poisoned], before[name], equal_nan=True), name


def test_set_robot_makes_an_obstacle_only_robot_a_robot_again():
    c = Controller(ControllerParams(mode="guided"))
    c.set_obstacle_robots(["~x"], np.array([R]), 0.5)
    assert c.slots["obstacle_only"][c.slots.slot("~x")]
    c.set_robot("~x", radius=R, max_speed=0.5)
    c.set_path("~x", np.array([[0.0, 0.0], [5.0, 0.0]]))
    res = c.step(0.0, {"~x": [0.0, 0.0, 0.0, 0.0, 0.0]}, Tracks.empty(), 0.05)
    assert res.state == ["navigating"] and res.cmd_xy[0, 0] > 0.0


def test_few_obstacle_only_rows_skip_the_pair_searches_only(monkeypatch):
    c, own, xy, others, opos = _pair(True, n=10, m=14)  # fewer than OWN_ROWS_MIN: per-row stages over all
    assert len(others) < pipeline.OWN_ROWS_MIN
    seen: dict[str, list[int]] = {"pairs": [], "safety_pairs": [], "anchors": []}
    for name, mod, attr in (("pairs", pipeline, "pairs"), ("safety_pairs", safety._controller, "_pairs"),
                            ("anchors", pipeline, "anchors_kernel")):
        real = getattr(mod, attr)
        monkeypatch.setattr(mod, attr, lambda pos, *a, _r=real, _n=name, **k: (seen[_n].append(len(pos)),
                                                                              _r(pos, *a, **k))[1])
    poses = {**{r: [*xy[k], 0.0, 0.0, 0.0] for k, r in enumerate(own)},
             **{p: [*opos[k], 0.0, 0.2, 0.0] for k, p in enumerate(others)}}
    c.step(0.0, poses, Tracks.empty(), 0.05)
    assert seen == {"pairs": [len(own)], "safety_pairs": [len(own)], "anchors": [len(own) + len(others)]}
