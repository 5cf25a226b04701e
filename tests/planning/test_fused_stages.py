"""The compiled stages (planning/control/fused.py, planning/safety_pairs.py `_neighbours`) against the numpy
code they replaced: `pipeline.step` bit for bit on random scenes (docs/sharding.md "fixedcost").

The references are the stages as they were (numpy, before the kernels): `pipeline.step` with them in
`pipeline.STAGES` must give the same `StepResult`, every array byte for byte, as with the compiled ones, over
closed-loop steps of random crowds (walls, tracks, groups, reached and failed robots, paths of 0-6
waypoints, NaN and out-of-range velocities and commands, diff-drive robots, obstacle-only rows on either side
of `OWN_ROWS_MIN`, the apf, elliptic and predictive modes). On the old code the kernels do not exist.
"""

from __future__ import annotations

import numpy as np
import pytest
from _safety_numpy import safe_commands_numpy

from bench.step_replay import compare
from planning import apf, safety
from planning.anchors import advance_anchors
from planning.control import pipeline
from planning.control.batch import RobotBatch, Tracks
from planning.control.field import static_field
from planning.control.params import ControllerParams
from planning.control.pipeline import CMD_FRESH_TICKS, CMD_LAG_TICKS, Tick, every, own
from planning.control.state import FAILED, IDLE, NAVIGATING, REACHED, STUCK, ControllerState
from planning.control.vectors import EPS, finite, norm, within
from planning.grid import OccupancyGrid


def _advance_numpy(waypoints: np.ndarray, n_waypoints: np.ndarray, pos: np.ndarray, index: np.ndarray, *,
                   switch_radius: float, follow: np.ndarray | bool = True) -> np.ndarray:
    """The anchor rule as numpy (`planning.anchors.advance_anchors` before it called the compiled
    `anchor_after`): advance past every waypoint within ``switch_radius``; the last for goal-only robots."""
    n = len(pos)
    nwp = np.asarray(n_waypoints, np.int64).reshape(n)
    last = np.maximum(nwp - 1, 0)
    idx = np.minimum(np.asarray(index, np.int64).reshape(n).copy(), last)
    goal_only = ~np.broadcast_to(np.asarray(follow, bool), (n,))
    if n == 0:
        return idx
    has_path = nwp > 0
    rows = np.arange(n)
    if not goal_only.all():
        for _ in range(waypoints.shape[1]):
            d = waypoints[rows, idx] - pos
            adv = has_path & (idx < last) & (np.hypot(d[:, 0], d[:, 1]) < switch_radius) & ~goal_only
            if not adv.any():
                break
            idx = idx + adv
    return np.where(goal_only, last, idx)


def _anchors_ref(c: Tick) -> None:
    """Anchors and goals: advance along the path within ``switch_radius``; reached; attraction (eq. 1-2)."""
    p, robots, st = c.p, c.robots, c.state
    goal_only = pipeline.modes(c)  # unchanged
    # the rest for the served rows only (`own`; obstacle-only rows: no path, inactive, state unchanged)
    pos, wp, nwp = own(c, c.pos), own(c, robots.waypoints), own(c, robots.n_waypoints)
    ns = len(pos)
    has_path = nwp > 0
    last = np.maximum(nwp - 1, 0)
    rows = np.arange(ns)
    anchor_idx = np.minimum(own(c, st.anchor_index).copy(), last)
    reached = own(c, st.reached).copy()
    # the anchor rule as numpy (the compiled one, planning.anchors.anchor_after, is the kernel's)
    anchor_idx = _advance_numpy(wp, nwp, pos, anchor_idx, switch_radius=p.switch_radius,
                                follow=~own(c, goal_only))
    anchor = wp[rows, anchor_idx] if ns else np.zeros((0, 2))
    goal = wp[rows, last] if ns else np.zeros((0, 2))
    remaining = own(c, robots.remaining)[rows, anchor_idx] if ns else np.zeros(0)
    to_goal = norm(goal - pos)
    reached |= has_path & (to_goal <= p.goal_tolerance)
    active = has_path & ~reached & ~own(c, robots.failed)

    f_att = apf.attraction(pos, anchor, xi=p.xi, d_star=p.d_star, remaining=remaining)
    f_att[~active] = 0.0
    dist_to_go = norm(anchor - pos) + remaining
    c.has_path, c.active = every(c, has_path), every(c, active)
    c.anchor_idx, c.reached = every(c, anchor_idx, st.anchor_index), every(c, reached, st.reached)
    c.anchor, c.to_goal, c.f_att, c.dist_to_go = every(c, anchor), every(c, to_goal), every(c, f_att), \
        every(c, dist_to_go)


def _command_ref(c: Tick) -> None:
    """The APF command: ``max_speed * F / max(|F|, xi * min(d_star, L))``, braking, escape off walls,
    keep-right (with the safety layer on)."""
    p, vmax, active, f_att = c.p, c.vmax, c.active, c.f_att
    force = own(c, f_att) + own(c, c.f_rep) + own(c, c.f_esc) + own(c, c.f_static)  # served rows only
    fmag = norm(force)
    vm, to_goal = own(c, vmax), own(c, c.to_goal)
    f_sat = p.xi * np.maximum(np.minimum(p.d_star, own(c, c.dist_to_go)), 1e-6)
    speed = vm * np.minimum(1.0, fmag / f_sat)
    brake = np.sqrt(2.0 * p.max_accel * np.maximum(to_goal - 0.5 * p.goal_tolerance, 0.0))
    speed = np.minimum(speed, np.maximum(brake, np.minimum(vm, 0.02)))
    speed = np.minimum(speed, to_goal / max(c.dt, 1e-6))
    u = force / np.maximum(fmag, EPS)[:, None] * speed[:, None]
    u[~own(c, active)] = 0.0
    u = every(c, u)
    c.u = pipeline.steer(c, u)  # the stage's end, unchanged


def _actuation_ref(c: Tick) -> None:
    """Acceleration limit (``max_accel``) and, for differential-drive robots, the heading command."""
    p = c.p
    # served rows only: an obstacle-only row's command is dropped (zero), it was not served by the layer
    vel, vmax, u, active = own(c, c.v_ref), own(c, c.vmax), own(c, c.u), own(c, c.active)
    safety_changed, v_cap = own(c, c.safety_changed), c.v_cap
    du = u - vel
    dn = norm(du)
    lim = p.max_accel * c.dt
    cmd_xy = vel + du * np.minimum(1.0, lim / np.maximum(dn, EPS))[:, None]
    cmd_xy[~active & ~safety_changed & (norm(vel) <= lim)] = 0.0
    cmd_vw, safety_changed = pipeline.heading(c, vel, vmax, u, active, safety_changed, v_cap, lim)
    c.cmd_xy = every(c, within(cmd_xy, vmax))
    c.cmd_vw = every(c, cmd_vw)
    c.safety_changed = every(c, safety_changed)


def _blocked_by_parked_numpy(pos, rad, active, ii, jj, owner, gap):
    """`planning.parked.blocked_by_parked` in numpy (the compiled rule's oracle)."""
    out = np.zeros(len(pos), bool)
    if not len(ii):
        return out
    j = owner[jj]
    sel = j >= 0
    i, j = ii[sel], j[sel]
    sel = active[i] & ~active[j]
    i, j = i[sel], j[sel]
    d = np.hypot(*(pos[i] - pos[j]).T) - rad[i] - rad[j]
    out[i[d <= gap]] = True
    return out


def _progress_ref(c: Tick) -> None:
    """Progress checker (``stuck_distance`` within ``stuck_time``), parked-robot deadlocks, state codes."""
    p, st, t, robots = c.p, c.state, c.t, c.robots
    # served rows only; an obstacle-only row's state passes through unchanged (`every`'s base)
    pos, active, st_ref_pos = own(c, c.pos), own(c, c.active), own(c, st.ref_pos)
    moved = norm(pos - st_ref_pos) >= p.stuck_distance
    ref_pos = np.where((moved | ~active)[:, None], pos, st_ref_pos)
    ref_t = np.where(moved | ~active, t, own(c, st.ref_t))
    stuck = active & (t - ref_t >= p.stuck_time)
    # with the layer on, every mode with anchors replans when stuck, and sooner beside a parked robot
    replans = own(c, (c.pred_r | (c.crowd & ~c.goal_only)) & p.replan)
    if c.crowd and p.parked_time < p.stuck_time:
        stuck |= replans & (t - ref_t >= p.parked_time) & own(c, _blocked_by_parked_numpy(
            c.pos, c.rad, c.active, c.ii, c.jj, c.owner, p.parked_gap))
    c.want_replan = every(c, stuck & ~own(c, st.stuck) & replans)

    code = np.full(len(pos), NAVIGATING, np.int64)
    code[~own(c, c.has_path)] = IDLE
    code[stuck] = STUCK
    code[own(c, c.reached)] = REACHED
    code[own(c, robots.failed)] = FAILED
    pipeline.new_state(c, code, ref_pos, ref_t, stuck)  # the stage's end, unchanged


def _velocity_reference_ref(p: ControllerParams, robots: RobotBatch, state: ControllerState, vel: np.ndarray,
                       t: float, dt: float) -> np.ndarray:
    """Main's `velocity_reference` (numpy)."""
    prev = state.cmd
    if len(prev) == 0:
        return vel
    ok = robots.n_waypoints > 0
    if robots.obstacle_only is not None:  # an obstacle-only row: its commands are not this step's
        ok &= ~robots.obstacle_only
    ok &= np.isfinite(prev).all(axis=1) & (t - state.cmd_t <= CMD_FRESH_TICKS * dt + 1e-9)
    prev = finite(prev)
    ok &= norm(prev - vel) <= CMD_LAG_TICKS * p.max_accel * dt + 1e-9
    if not ok.any():
        return vel
    return np.where(ok[:, None], within(prev, robots.max_speed), vel)



def _reference_stages() -> tuple:
    ref = {"anchors": _anchors_ref, "obstacles": pipeline._obstacles_numpy, "command": _command_ref,
           "actuation": _actuation_ref, "progress": _progress_ref}
    return tuple((name, ref.get(name, f)) for name, f in pipeline.STAGES)


def _numpy_step(monkeypatch: pytest.MonkeyPatch, *a, **kw):
    with monkeypatch.context() as mp:
        mp.setattr(pipeline, "STAGES", _reference_stages())
        mp.setattr(pipeline, "velocity_reference", _velocity_reference_ref)
        mp.setattr(pipeline, "within_kernel", within)
        mp.setattr(safety, "safe_commands", safe_commands_numpy)
        return pipeline.step(*a, **kw)


def _field():
    occ = np.zeros((60, 60), bool)
    occ[:, :2] = occ[:, -2:] = occ[:2, :] = occ[-2:, :] = True
    occ[25:35, 28:31] = True  # a pillar
    return static_field(OccupancyGrid(occ, resolution=0.1, origin=(0.0, 0.0)))


def _scene(rng: np.random.Generator, n: int, m: int, k: int = 6, obs_only: int = 0, groups: bool = False):
    pos = rng.uniform(0.4, 5.6, (n, 2))
    vel = rng.normal(0.0, 0.3, (n, 2))
    vel[rng.random(n) < 0.05] = np.nan
    vel[rng.random(n) < 0.05] *= 10.0  # beyond max_speed
    nwp = rng.integers(0, k + 1, n)
    wp = pos[:, None, :] + np.cumsum(rng.normal(0.0, 0.8, (n, k, 2)), axis=1)
    seg = np.hypot(*np.diff(wp, axis=1).transpose(2, 0, 1))
    remaining = np.concatenate([np.cumsum(seg[:, ::-1], axis=1)[:, ::-1], np.zeros((n, 1))], axis=1)
    oo = np.zeros(n, bool)
    if obs_only:
        oo[rng.choice(n, obs_only, replace=False)] = True
        nwp[oo] = 0
    robots = RobotBatch(pos, vel, rng.uniform(-3, 3, n), radius=rng.choice([0.2, 0.25, 0.3], n),
                        max_speed=rng.choice([0.3, 0.5, 1.0], n), diff_drive=rng.random(n) < 0.2,
                        waypoints=wp, n_waypoints=nwp, remaining=remaining, failed=rng.random(n) < 0.05,
                        key=np.arange(n),
                        group=rng.integers(0, 2, n) if groups else None,
                        pose_age=np.where(rng.random(n) < 0.1, np.nan, rng.uniform(0.0, 0.3, n)),
                        obstacle_only=oo if obs_only else None)
    tracks = Tracks(rng.uniform(0.4, 5.6, (m, 2)), rng.normal(0.0, 0.6, (m, 2)), 0.3,
                    group=rng.integers(0, 2, m) if groups else None)
    return robots, tracks, ControllerState.initial(pos, 0.0)


@pytest.mark.parametrize("mode", ["apf", "elliptic", "predictive"])
@pytest.mark.parametrize("n,m,obs_only,groups,turns", [(0, 2, 0, False, False), (1, 0, 0, False, False),
                                                       (12, 3, 0, False, False), (60, 5, 20, True, False),
                                                       (60, 5, 20, True, True), (300, 4, 140, False, False)])
def test_compiled_stages_match_numpy(monkeypatch: pytest.MonkeyPatch, mode: str, n: int, m: int,
                                     obs_only: int, groups: bool, turns: bool) -> None:
    rng = np.random.default_rng(n * 7 + m + len(mode))
    p = ControllerParams(mode=mode, safety_track_turns=turns)  # turns: the lane-end images' pairs too
    field = _field()
    robots, tracks, state = _scene(rng, n, m, obs_only=obs_only, groups=groups)
    steps = 0
    for k in range(6):  # closed loop: each step's state is the next one's (stuck, reached, commands)
        t = 0.05 * k + (3.0 if k == 4 else 0.0)  # a jump: the progress checker's stuck and parked times
        a = (p, robots, state, tracks)
        kw = dict(t=t, dt=0.05, field=field if k % 2 == 0 else None)
        ref = _numpy_step(monkeypatch, *a, **kw)
        new = pipeline.step(*a, **kw)
        assert compare(ref, new) is None, (k, compare(ref, new))
        state = new.state
        pos = robots.pos + 0.05 * np.nan_to_num(new.cmd_xy)
        robots = RobotBatch(**{**robots.__dict__, "pos": pos, "vel": new.cmd_xy})
        steps += 1
    assert steps == 6


def test_compiled_pose_prediction_and_command_horizon_match_numpy() -> None:
    from planning.control.latency import MAX_HORIZON_S, predict_poses

    rng = np.random.default_rng(5)
    p = rng.normal(0.0, 3.0, (400, 5))
    age = rng.uniform(-0.5, 1.5, 400)
    age[:6] = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308]
    for delay in (0.0, 0.03, 0.3):
        h = np.clip(np.nan_to_num(age, nan=0.0) + delay, 0.0, MAX_HORIZON_S)
        want = p.copy()
        want[:, 0:2] += p[:, 3:5] * h[:, None]
        assert predict_poses(p, age, delay).tobytes() == want.tobytes()
        same = predict_poses(p, np.full(400, 0.07), delay)
        assert predict_poses(p, 0.07, delay).tobytes() == same.tobytes()
    for dt, a in ((0.05, 1.0), (0.0125, 0.6)):
        hold, brake = safety.command_horizon(dt, a, age)
        ref_age = np.clip(np.nan_to_num(age), 0.0, safety._MAX_AGE_S)
        aa = max(a * safety.WALL_BRAKE, 1e-9)
        assert hold.tobytes() == (dt + ref_age).tobytes()
        assert brake.tobytes() == np.where(ref_age > 0.0, aa * dt / (dt + ref_age), aa).tobytes()


@pytest.mark.parametrize("n,k", [(0, 0), (1, 1), (40, 6), (300, 12)])
def test_advance_anchors_matches_numpy(n: int, k: int) -> None:
    """The live view's call of the anchor rule (`advance_anchors`, the compiled `anchor_after` over N robots)
    gives the numpy rule's indices: paths of 0-k waypoints closer and further than the radius, NaN poses,
    carried indices beyond the path, robots that follow and goal-only ones, a scalar ``follow``."""
    rng = np.random.default_rng(n + k)
    pos = rng.uniform(0.0, 3.0, (n, 2))
    pos[rng.random(n) < 0.05] = np.nan
    wp = pos[:, None, :] + np.cumsum(rng.normal(0.0, 0.3, (n, max(k, 1), 2)), axis=1)[:, :k]
    nwp = rng.integers(0, k + 1, n)
    index = rng.integers(0, k + 2, n)
    follow = rng.random(n) < 0.8
    for radius in (0.05, 0.5, 2.0):
        for f in (follow, True, False):
            ref = _advance_numpy(wp, nwp, pos, index, switch_radius=radius, follow=f)
            got = advance_anchors(wp, nwp, pos, index, switch_radius=radius, follow=f)
            assert got.dtype == ref.dtype == np.int64 and got.tobytes() == ref.tobytes()


@pytest.mark.parametrize("n,m", [(0, 0), (1, 2), (30, 4), (200, 10)])
def test_parked_kernel_matches_blocked_by_parked(n: int, m: int) -> None:
    """The progress stage's compiled parked test (`fused.parked_kernel`, `planning.parked.blocked_by_parked`)
    gives the numpy form's answer for every robot: discs touching, just within and just beyond the gap,
    NaN positions, tracks among the obstacles, robots active and parked, pairs in any order and repeated
    (floor)."""
    from planning.control.fused import parked_kernel
    from planning.parked import blocked_by_parked

    rng = np.random.default_rng(n + m)
    pos = rng.uniform(0.0, 3.0, (n, 2))
    if n > 1:
        pos[1] = pos[0] + [0.5, 0.0]  # radii 0.2 + 0.2: a gap of exactly 0.1
        pos[rng.random(n) < 0.05] = np.nan
    rad = rng.choice([0.2, 0.25], n)
    if n > 1:
        rad[:2] = 0.2
    active = rng.random(n) < 0.6
    if n > 1:
        active[:2] = True, False
    owner = np.concatenate([np.full(m, -1), np.arange(n)]).astype(np.int64)
    k = 4 * n
    ii = rng.integers(0, max(n, 1), k) if n else np.zeros(0, np.int64)
    jj = rng.integers(0, n + m, k) if n else np.zeros(0, np.int64)
    if n > 1:
        ii, jj = np.concatenate([[0], ii]), np.concatenate([[m + 1], jj])
    hits = 0
    for gap in (0.0, 0.1, 0.1 - 1e-12, 0.3, np.inf):
        want = _blocked_by_parked_numpy(pos, rad, active, ii, jj, owner, gap)
        got = parked_kernel(pos, rad, active, ii.astype(np.int64), jj.astype(np.int64), owner, gap)
        assert got.tobytes() == want.tobytes()
        assert blocked_by_parked(pos, rad, active, ii, jj, owner, gap).tobytes() == want.tobytes()
        hits += int(want.sum())
    assert n < 2 or hits > 0  # the scenes do touch


@pytest.fixture(scope="module")
def narrow_field():
    from bench.traffic import lifelong_map
    return static_field(lifelong_map("narrow 0.9 m aisles")[0])


@pytest.mark.parametrize("seed", range(40))
def test_safe_commands_matches_numpy_on_every_path(narrow_field, seed: int) -> None:
    # `safe_commands`' two kernels round the finder and its early returns (docs/sharding.md "safetyfloor")
    # against the numpy reference: walls or none, tracks with their lane-end images, groups, obstacle-only
    # rows, pose ages, diff-drive rows, a NaN robot, the finder's three cull choices; a lone robot and
    # robots out of each other's reach (no pair: every command stands) among them
    from planning.track_turns import turn_images
    rng = np.random.default_rng(seed)
    field = narrow_field if seed % 4 else None
    n = 1 if seed % 5 == 0 else int(rng.integers(2, 30))
    m = 0 if seed % 3 == 0 else int(rng.integers(1, 8))
    free = np.argwhere(narrow_field.dist > 0.3)
    cell = free[rng.integers(0, len(free))]
    centre = np.array(narrow_field.origin) + (cell[::-1] + 0.5) * narrow_field.resolution
    spread = 40.0 if seed % 7 == 0 else 3.0  # far apart: no pair within reach
    pos = centre + rng.uniform(-spread, spread, (n, 2))
    if n > 2 and seed % 6 == 1:
        pos[1] = np.nan
    vel, u = rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-0.6, 0.6, (n, 2))
    oo = rng.random(n) < 0.2 if seed % 2 else None
    robots = RobotBatch(pos=pos, vel=vel, yaw=rng.uniform(-3, 3, n), radius=np.full(n, 0.25),
                        max_speed=rng.uniform(0.3, 1.0, n), diff_drive=rng.random(n) < 0.3,
                        waypoints=np.zeros((n, 1, 2)), n_waypoints=np.zeros(n, np.int64),
                        remaining=np.zeros((n, 1)), failed=np.zeros(n, bool), key=np.arange(n),
                        group=rng.integers(0, 2, n) if seed % 3 == 1 else None, obstacle_only=oo,
                        pose_age=rng.uniform(-0.05, 0.3, n) if seed % 4 == 2 else None)
    tracks = Tracks(centre + rng.uniform(-3, 3, (m, 2)), rng.uniform(-1.5, 1.5, (m, 2)), 0.3,
                    group=rng.integers(0, 2, m) if seed % 3 == 1 else None)
    turn_src = None
    if seed % 2 == 0 and field is not None:
        tracks, turn_src = turn_images(tracks, field, 2.0)
    active = np.ones(n, bool) if oo is None else ~oo
    params = ControllerParams(safety_pair_responsibility=seed % 5 == 3)
    args = (params, robots, vel, u, active, tracks, field, 0.05, [None, True, False][seed % 3], turn_src)
    got, want = safety.safe_commands(*args), safe_commands_numpy(*args)
    for g, w in zip(got, want, strict=True):
        assert (g is None) == (w is None)
        if g is not None:
            assert g.dtype == w.dtype and g.shape == w.shape and np.array_equal(g, w, equal_nan=True)
