"""The safety layer (planning/safety.py, issue 9) and the command limits (issue 13 item 9)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from planning import safety
from planning.controller import Controller, ControllerParams, Tracks, static_field
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from planning.kinematics import integrate
from planning.scenario import load_scenario
from planning.simulate import run_scenarios

DT = 0.05


def pose(x, y, yaw=0.0, vx=0.0, vy=0.0):
    return np.array([x, y, yaw, vx, vy], float)


def square_gaps(grid: OccupancyGrid, pts: np.ndarray) -> np.ndarray:
    """Distance [m] from each point (P, 2) to the nearest blocked cell square or the map's outside."""
    jj, ii = np.nonzero(grid.blocked())
    x0 = grid.origin[0] + ii * grid.resolution
    y0 = grid.origin[1] + jj * grid.resolution
    dx = np.maximum(np.maximum(x0[None] - pts[:, :1], pts[:, :1] - (x0[None] + grid.resolution)), 0.0)
    dy = np.maximum(np.maximum(y0[None] - pts[:, 1:], pts[:, 1:] - (y0[None] + grid.resolution)), 0.0)
    d = np.hypot(dx, dy).min(axis=1) if len(ii) else np.full(len(pts), np.inf)
    w, h = grid.width * grid.resolution, grid.height * grid.resolution
    edge = np.minimum.reduce([pts[:, 0] - grid.origin[0], pts[:, 1] - grid.origin[1],
                              grid.origin[0] + w - pts[:, 0], grid.origin[1] + h - pts[:, 1]])
    return np.minimum(d, edge)


def run(c: Controller, state: dict, steps: int, *, grid=None, tracks=None, accel=1.0):
    """Close the loop for ``steps`` ticks; returns positions (T, N, 2) and the outputs."""
    ids = list(state)
    pos = np.array([state[k][:2] for k in ids], float)
    yaw = np.array([state[k][2] for k in ids], float)
    vel = np.array([state[k][3:5] for k in ids], float)
    diff = np.array([c.slots["diff_drive"][c.slots.slot(k)] for k in ids])
    vmax = np.array([c.slots["max_speed"][c.slots.slot(k)] for k in ids])
    track_pos = None if tracks is None else tracks.pos.copy()
    traj, outs = [pos.copy()], []
    for k in range(steps):
        tr = Tracks.empty() if tracks is None else Tracks(track_pos, tracks.vel, tracks.radius, tracks.ids)
        poses = {rid: np.r_[pos[q], yaw[q], vel[q]] for q, rid in enumerate(ids)}
        out = c.step(k * DT, poses, tr, DT)
        outs.append(out)
        cmd = np.where(diff[:, None], out.cmd_vw, out.cmd_xy)
        pos, yaw, vel = integrate(pos, yaw, vel, cmd, DT, diff_drive=diff, max_speed=vmax, max_accel=accel,
                                  max_yaw_rate=c.params.max_yaw_rate)
        if track_pos is not None:
            track_pos = track_pos + tracks.vel * DT
        traj.append(pos.copy())
    return np.array(traj), outs


def min_pair_gap(traj: np.ndarray, radius: float) -> float:
    d = traj[:, :, None, :] - traj[:, None, :, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    n = traj.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    return float(dist.min() - 2 * radius)


# -- the 2-D programs against brute force ---------------------------------------------------------------


def _lines(normals, bounds):
    L = np.empty((len(bounds), 4))
    for k, ((nx, ny), b) in enumerate(zip(normals, bounds, strict=True)):
        safety._halfplane(L, k, nx, ny, b)
    return L


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_lp2_is_the_closest_feasible_point(seed, k):
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-np.pi, np.pi, k)
    normals = np.stack([np.cos(ang), np.sin(ang)], 1)
    bounds = rng.uniform(-0.3, 0.6, k)
    L = _lines(normals, bounds)
    opt = rng.uniform(-1.2, 1.2, 2)
    res = np.zeros(2)
    got = safety._lp2(L, k, 1.0, opt[0], opt[1], False, res)
    # brute force on a fine grid of the unit disc
    g = np.linspace(-1, 1, 401)  # grid points are feasible points: the optimum is no farther than the best
    X, Y = np.meshgrid(g, g)
    P = np.stack([X.ravel(), Y.ravel()], 1)
    P = P[np.hypot(P[:, 0], P[:, 1]) <= 1.0]
    ok = ((P @ normals.T - bounds[None, :]) <= 1e-12).all(axis=1)
    if got == k:  # reported feasible: it is
        assert np.hypot(*res) <= 1.0 + 1e-9
        assert (normals @ res <= bounds + 1e-9).all()
    if not ok.any():  # infeasible, or a region thinner than the brute-force grid
        return
    assert got == k
    best = np.hypot(*(P[ok] - opt).T).min()
    assert np.hypot(*(res - opt)) <= best + 1e-9


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1))
def test_lp3_minimises_the_largest_violation(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 7))
    ang = rng.uniform(-np.pi, np.pi, k)
    normals = np.stack([np.cos(ang), np.sin(ang)], 1)
    bounds = rng.uniform(-0.6, -0.05, k)  # every half-plane excludes the origin: often infeasible together
    L = _lines(normals, bounds)
    res = np.zeros(2)
    got = safety._lp2(L, k, 1.0, 0.0, 0.0, False, res)
    assume(got < k)
    safety._lp3(L, k, 0, got, 1.0, res, np.empty((k + 1, 4)))
    worst = (normals @ res - bounds).max()
    g = np.linspace(-1, 1, 401)
    X, Y = np.meshgrid(g, g)
    P = np.stack([X.ravel(), Y.ravel()], 1)
    P = P[np.hypot(P[:, 0], P[:, 1]) <= 1.0]
    brute = (P @ normals.T - bounds[None, :]).max(axis=1).min()
    assert np.hypot(*res) <= 1.0 + 1e-9
    assert worst <= brute + 1e-9 + 2 * (g[1] - g[0])
    assert worst >= brute - 2 * (g[1] - g[0])


def test_wall_speed_stops_in_time():
    for D in (0.0, 0.01, 0.1, 1.0):
        b = float(safety.wall_speed(D, 1.0, DT))
        a = safety.WALL_BRAKE  # of max_accel = 1
        assert b * b / (2.0 * a) + b * DT == pytest.approx(D, abs=1e-12)
    assert float(safety.wall_speed(-0.05, 1.0, DT)) < 0  # inside the gap: move away


# -- simple cases ---------------------------------------------------------------------------------------


def pair_controller(**params):
    """Robots driven straight at their goals (no repulsion, no keep-right): only the layer parts them."""
    return Controller(ControllerParams(**{"mode": "guided", "eta": 0.0, "keep_right": 0.0, **params}))


def test_head_on_pair_passes_without_contact_and_each_keeps_right():
    c = pair_controller()
    c.set_robot("a", radius=0.2, max_speed=0.5)
    c.set_robot("b", radius=0.2, max_speed=0.5)
    c.set_path("a", np.array([[0.0, 0.0], [6.0, 0.0]]))
    c.set_path("b", np.array([[6.0, 0.0], [0.0, 0.0]]))
    traj, outs = run(c, {"a": pose(1.0, 0.0, 0, 0.5, 0), "b": pose(5.0, 0.0, np.pi, -0.5, 0)}, 200)
    assert min_pair_gap(traj, 0.2) > 0.0
    assert any(o.safety_changed.any() for o in outs)
    # a (going +x) passes below, b (going -x) above: both keep to their right
    k = int(np.argmin(np.abs(traj[:, 0, 0] - traj[:, 1, 0])))
    assert traj[k, 0, 1] < traj[k, 1, 1]
    assert traj[-1, 0, 0] > 5.5 and traj[-1, 1, 0] < 0.5  # and both get through

    off = pair_controller(safety=False)
    for rid, path in (("a", [[0.0, 0.0], [6.0, 0.0]]), ("b", [[6.0, 0.0], [0.0, 0.0]])):
        off.set_robot(rid, radius=0.2, max_speed=0.5)
        off.set_path(rid, np.array(path))
    traj_off, outs_off = run(off, {"a": pose(1.0, 0.0, 0, 0.5, 0), "b": pose(5.0, 0.0, np.pi, -0.5, 0)}, 200)
    assert min_pair_gap(traj_off, 0.2) < 0.0  # the test can fail: without the layer they collide
    assert not any(o.safety_changed.any() for o in outs_off)


def test_oncoming_pair_gets_the_closest_safe_velocities():
    # one step, a large acceleration limit (so only the speed disc bounds the answer); against brute force
    c = pair_controller(max_accel=100.0)
    c.set_robot("a", radius=0.2, max_speed=0.5)
    c.set_robot("b", radius=0.2, max_speed=0.5)
    c.set_path("a", np.array([[0.0, 0.0], [10.0, 0.0]]))
    c.set_path("b", np.array([[1.6, 0.2], [-8.4, 0.2]]))
    poses = {"a": pose(0.0, 0.0, 0, 0.5, 0), "b": pose(1.6, 0.2, np.pi, -0.5, 0)}
    out = c.step(0.0, poses, Tracks.empty(), DT)
    assert out.safety_changed.all()
    va, vb = out.cmd_xy
    np.testing.assert_allclose(vb, -va, atol=1e-9)  # reciprocal: each takes half, mirror images
    p = c.params
    R = 0.4 + p.safety_gap_robots
    rel0 = np.array([0.0 - 1.6, 0.0 - 0.2])
    t = np.linspace(0.0, p.safety_tau_robots, 201)

    def gap(v):  # least distance over the horizon when a drives v and b drives -v
        d = rel0[None, None, :] + 2.0 * v[..., None, :] * t[:, None]
        return np.hypot(d[..., 0], d[..., 1]).min(axis=-1) - R

    assert gap(va[None])[0] >= -1e-3  # safe over the horizon
    g = np.linspace(-0.5, 0.5, 201)
    V = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    V = V[np.hypot(V[:, 0], V[:, 1]) <= 0.5]
    ok = gap(V) >= 0.0
    best = np.hypot(*(V[ok] - [0.5, 0.0]).T).min()
    assert np.hypot(*(va - [0.5, 0.0])) <= best + 2 * (g[1] - g[0])  # and no safe velocity is closer


def corner_grid():
    occ = np.zeros((40, 40), bool)
    occ[:, :3] = True  # wall on the left (x < 0.3)
    occ[:3, :] = True  # and at the bottom (y < 0.3)
    return OccupancyGrid(occ, resolution=0.1)


def test_robot_driven_into_a_wall_corner_stops_short_of_both_walls():
    grid = corner_grid()
    # driven at the walls on purpose: no sightline stage re-aiming it at its path in front of them
    c = Controller(ControllerParams(mode="guided", eta_static=0.0, sightline=False), grid)
    c.set_robot("r", radius=0.2, max_speed=0.5)
    c.set_path("r", np.array([[1.5, 1.5], [-1.0, -1.0]]))  # the goal lies beyond the corner
    traj, outs = run(c, {"r": pose(1.2, 1.2, 0, -0.35, -0.35)}, 120, grid=grid)
    gaps = square_gaps(grid, traj[:, 0]) - 0.2
    assert gaps.min() > 0.0
    assert any(o.safety_changed[0] for o in outs)
    # it settles in the corner at about the wall gap, touching neither wall
    assert gaps[-1] == pytest.approx(c.params.safety_gap_walls, abs=0.03)
    # the command towards each wall never exceeds the speed that still stops in time
    for k, o in enumerate(outs):
        x, y = traj[k, 0]
        for d in (x - 0.3, y - 0.3):
            assert -o.cmd_xy[0].min() <= max(float(safety.wall_speed(d - 0.2 - 0.05, 1.0, DT)), 0.0) + 1e-6

    off = Controller(ControllerParams(mode="guided", eta_static=0.0, safety=False), grid)
    off.set_robot("r", radius=0.2, max_speed=0.5)
    off.set_path("r", np.array([[1.5, 1.5], [-1.0, -1.0]]))
    traj_off, _ = run(off, {"r": pose(1.2, 1.2, 0, -0.35, -0.35)}, 120, grid=grid)
    assert (square_gaps(grid, traj_off[:, 0]) - 0.2).min() < 0.0  # the test can fail


def test_narrow_corridor_keeps_both_walls():
    occ = np.zeros((12, 60), bool)
    occ[:3] = True
    occ[9:] = True  # a 0.6 m corridor along x (y in [0.3, 0.9])
    grid = OccupancyGrid(occ, resolution=0.1)
    c = Controller(ControllerParams(mode="guided", eta_static=0.0), grid)
    c.set_robot("r", radius=0.2, max_speed=0.5)
    c.set_path("r", np.array([[0.5, 0.6], [5.5, 0.6]]))
    # pushed sideways at full speed, alternately towards each wall
    traj, _ = run(c, {"r": pose(0.5, 0.6, 0, 0.3, 0.4)}, 60, grid=grid)
    assert (square_gaps(grid, traj[:, 0]) - 0.2).min() > 0.0
    traj, _ = run(c, {"r": pose(0.5, 0.6, 0, 0.3, -0.4)}, 60, grid=grid)
    assert (square_gaps(grid, traj[:, 0]) - 0.2).min() > 0.0


def test_three_robots_converging_at_a_point():
    c = pair_controller()
    starts = []
    for k in range(3):
        a = 2 * np.pi * k / 3
        s = np.array([2.0 * np.cos(a), 2.0 * np.sin(a)])
        starts.append(s)
        c.set_robot(f"r{k}", radius=0.2, max_speed=0.5)
        c.set_path(f"r{k}", np.array([s, -s]))
    state = {f"r{k}": pose(*s, 0, *(-0.5 * s / 2.0)) for k, s in enumerate(starts)}
    traj, outs = run(c, state, 240)
    assert min_pair_gap(traj, 0.2) > 0.0
    assert any(o.safety_changed.all() for o in outs)
    for k, s in enumerate(starts):
        assert np.hypot(*(traj[-1, k] + s)) < 0.3  # everyone gets across


def test_infeasible_case_brakes_as_hard_as_allowed():
    # a robot boxed in by four tracks closing in from every side: no velocity is safe
    c = pair_controller()
    c.set_robot("r", radius=0.2, max_speed=0.5)
    c.set_path("r", np.array([[0.0, 0.0], [5.0, 0.0]]))
    d = 0.55
    tpos = np.array([[d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d]])
    tracks = Tracks(tpos, -tpos / d * 0.8, np.full(4, 0.2), ["e", "w", "n", "s"])
    out = c.step(0.0, {"r": pose(0.0, 0.0, 0, 0.4, 0.0)}, tracks, DT)
    assert out.safety_changed[0]
    v = out.cmd_xy[0]
    # least-violating: it does not keep driving into the east track; it brakes (within the accel limit)
    assert v[0] < 0.4 - 0.9 * c.params.max_accel * DT
    assert np.hypot(*(v - [0.4, 0.0])) <= c.params.max_accel * DT + 1e-9


def test_tracks_get_full_responsibility():
    c = pair_controller()
    c.set_robot("r", radius=0.2, max_speed=0.5)
    c.set_path("r", np.array([[0.0, 0.0], [8.0, 0.0]]))
    tracks = Tracks(np.array([[4.0, 0.05]]), np.array([[-0.5, 0.0]]), np.array([0.2]), ["t"])
    traj, _ = run(c, {"r": pose(0.0, 0.0, 0, 0.5, 0.0)}, 200, tracks=tracks)
    tp = tracks.pos[0] + tracks.vel[0] * DT * np.arange(201)[:, None]
    assert (np.hypot(*(traj[:, 0] - tp).T) - 0.4).min() > 0.0


def test_diff_drive_robot_never_drives_into_the_wall_ahead():
    occ = np.zeros((30, 30), bool)
    occ[:, 25:] = True  # wall at x >= 2.5
    grid = OccupancyGrid(occ, resolution=0.1)
    c = Controller(ControllerParams(mode="guided", eta_static=0.0), grid)
    c.set_robot("d", radius=0.2, max_speed=0.5, kinematics="diff-drive")
    c.set_path("d", np.array([[0.5, 1.5], [4.0, 1.6]]))  # goal behind the wall
    traj, outs = run(c, {"d": pose(0.5, 1.5, 0.0, 0.5, 0.0)}, 160, grid=grid)
    gaps = square_gaps(grid, traj[:, 0]) - 0.2
    assert gaps.min() > 0.0
    assert any(o.safety_changed[0] for o in outs)
    for o in outs:
        assert -0.5 - 1e-9 <= o.cmd_vw[0, 0] <= 0.5 + 1e-9


def test_robots_far_apart_and_from_walls_are_left_alone():
    grid = corner_grid()
    c = Controller(ControllerParams(mode="guided"), grid)
    c.set_robot("r", radius=0.2, max_speed=0.5)
    c.set_path("r", np.array([[2.0, 2.0], [3.5, 3.5]]))
    on = c.step(0.0, {"r": pose(2.0, 2.0, 0, 0.2, 0.2)}, Tracks.empty(), DT)
    off = Controller(ControllerParams(mode="guided", safety=False), grid)
    off.set_robot("r", radius=0.2, max_speed=0.5)
    off.set_path("r", np.array([[2.0, 2.0], [3.5, 3.5]]))
    ref = off.step(0.0, {"r": pose(2.0, 2.0, 0, 0.2, 0.2)}, Tracks.empty(), DT)
    np.testing.assert_array_equal(on.cmd_xy, ref.cmd_xy)
    assert not on.safety_changed.any()


def test_safety_parameter_is_a_bool():
    with pytest.raises(InvalidRequest, match="safety must be true or false"):
        ControllerParams(safety=1)
    with pytest.raises(InvalidRequest, match="safety_tau_robots"):
        ControllerParams(safety_tau_robots=0.0)
    assert ControllerParams.from_dict(mode="apf", safety=False).safety is False


# -- hypothesis: random robots near random walls never step into a blocked cell --------------------------


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.booleans())
def test_random_robots_near_random_walls_never_enter_a_blocked_cell(seed, n, diff):
    rng = np.random.default_rng(seed)
    occ = np.zeros((30, 30), bool)
    for _ in range(int(rng.integers(1, 5))):
        i, j = rng.integers(0, 30, 2)
        w, h = rng.integers(1, 12, 2)
        occ[j:j + h, i:i + w] = True
    grid = OccupancyGrid(occ, resolution=0.1)
    assume(static_field(grid) is not None)
    p = ControllerParams(mode="guided", eta_static=0.0, eta=0.0)
    free = grid.cells_to_world(np.argwhere(~grid.inflated(0.28))[:, ::-1])
    assume(len(free) >= n)
    pos = free[rng.choice(len(free), n, replace=False)]
    assume(n == 1 or min_pair_gap(pos[None], 0.2) > 0.1)
    ang = rng.uniform(-np.pi, np.pi, n)
    speed = rng.uniform(0.0, 0.5, n)
    vel = speed[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    # only states from which braking is possible: towards the nearest wall at most the safe speed
    gaps = square_gaps(grid, pos) - 0.2
    assume((speed <= safety.wall_speed(gaps - p.safety_gap_walls, p.max_accel, DT)).all())
    c = Controller(p, grid)
    state = {}
    for q in range(n):
        rid = f"r{q}"
        c.set_robot(rid, radius=0.2, max_speed=0.5, kinematics="diff-drive" if diff else "holonomic")
        goal = pos[q] + 3.0 * rng.normal(size=2)  # anywhere: often through a wall or off the map
        c.set_path(rid, np.array([pos[q], goal]))
        state[rid] = pose(*pos[q], ang[q], *vel[q])
    traj, _ = run(c, state, 40, grid=grid)
    flat = traj.reshape(-1, 2)
    assert (square_gaps(grid, flat) - 0.2).min() > 0.0, "a disc entered a blocked cell or left the map"


# -- issue 13 item 9: commands never exceed the robot's limits, whatever it reports ----------------------


@pytest.mark.parametrize("vx", [3.0, 1e300, -1e300, math.inf, math.nan])
@pytest.mark.parametrize("kinematics", ["holonomic", "diff-drive"])
@pytest.mark.parametrize("on", [True, False])
def test_command_never_exceeds_the_limits_whatever_the_robot_reports(vx, kinematics, on):
    c = Controller(ControllerParams(mode="guided", safety=on))
    c.set_robot("r", radius=0.2, max_speed=0.5, kinematics=kinematics)
    c.set_path("r", np.array([[0.0, 0.0], [5.0, 0.0]]))
    out = c.step(0.0, {"r": pose(0.0, 0.0, 0.0, vx, 0.0)}, Tracks.empty(), DT)
    assert np.isfinite(out.cmd_xy).all() and np.isfinite(out.cmd_vw).all()
    assert np.hypot(*out.cmd_xy[0]) <= 0.5 + 1e-12
    assert abs(out.cmd_vw[0, 0]) <= 0.5 + 1e-12
    assert abs(out.cmd_vw[0, 1]) <= c.params.max_yaw_rate + 1e-12


# -- crowds on the bundled warehouse ----------------------------------------------------------------------


def test_shipped_crowd_scenarios_collide_without_the_layer_and_never_with_it():
    root = Path(__file__).resolve().parents[2] / "scenarios"
    scs = [load_scenario(root / f"safety-{name}.json") for name in ("aisle-swap", "intersection")]
    # a gentler APF command than the default, so that robots really meet (default gains keep them 1 m apart)

    def with_(on):
        return [dataclasses.replace(sc, duration=60.0, params={**sc.params, "eta": 0.5, "safety": on})
                for sc in scs]
    for res in run_scenarios(with_(True)):
        assert not any(r.collided for r in res.robots), res.name
        assert min(r.min_clearance for r in res.robots) >= 0.04
    off = run_scenarios(with_(False))
    assert all(any(r.collided for r in res.robots) for res in off)  # the test can fail


def test_a_track_with_a_non_finite_state_is_ignored_not_fatal():
    c = pair_controller()
    c.set_robot("r", radius=0.2, max_speed=0.5)
    c.set_path("r", np.array([[0.0, 0.0], [5.0, 0.0]]))
    tracks = Tracks(np.array([[0.5, 0.0], [np.nan, 0.0]]), np.array([[np.inf, 0.0], [0.0, 0.0]]),
                    np.array([0.2, 0.2]), ["bad-vel", "bad-pos"])
    for cull in (False, True):
        c.cull = cull
        out = c.step(0.0, {"r": pose(0.0, 0.0, 0, 0.3, 0.0)}, tracks, DT)
        assert np.isfinite(out.cmd_xy).all() and np.hypot(*out.cmd_xy[0]) <= 0.5 + 1e-12
