"""Crowds in warehouses, in simulated time (`lodestar bench crowd`): safety, arrival, delay, step time.

For each map and fleet size (default 10, 30, 60 and 100 robots), each robot
gets one random task (start and goal in free space, seeded, off the obstacle
lanes: `clients.fleet.random_tasks`), and a few moving obstacles (discs of
0.3 m at 0.5 m/s) go up and down the cross aisles all the time, as in
``lodestar demo``. Three controllers drive the same tasks, with the same A*
waypoints (`planning.guidance.plan_waypoints`) and the same obstacles:

- ``lodestar``: `planning.simulate.run_scenarios` with the controller's
  default mode and the safety layer on (``ControllerParams.safety``);
- ``layer-off``: the same controller with the layer off (the paper's law);
- ``rvo2``: RVO2 (van den Berg, Guy, Lin, Manocha, "Reciprocal n-body
  collision avoidance", 2011) through the ``pyrvo`` package, each robot's
  preferred velocity pointing at its current waypoint (advanced within the
  controller's ``switch_radius``), the map's blocked cells as RVO2 polygon
  obstacles (rectangles), its robot radii 1 cm larger (RVO2 lets agents touch
  exactly), the moving obstacles as agents whose position and
  velocity the script sets every step (RVO2 has no non-reciprocal agents, so
  the robots assume the obstacles take half the avoidance).

Every run is judged by the same `planning.simulate.compute_metrics` on the same
map. Per row: robots that touched a wall (or left the map), another robot, a
moving obstacle (split into contacts that `planning.simulate.max_miss_distance`
says no controller could avoid, from the last moment since which the obstacle
drove straight, and the others), arrived % within the time limit, mean
time-to-goal over the mean free-flow time of the arrived robots (each robot
alone on the map, no obstacles, same controller: for lodestar all of them
batched in one lockstep run, for RVO2 one run with neighbours off), mean path
ratio (driven over planned length) of the arrived robots, and the controller's
CPU time per tick for the whole fleet (median and p99 of ``time.thread_time``;
RVO2: its ``do_step`` plus the preferred velocities). The time limit of a task
set is 30 s plus twice its longest free-flow time (with the default controller),
the same for every controller. Robots that do not arrive are listed by their
final state (``stuck``: no progress for 10 s, e.g. a deadlock).

Maps: ``warehouse`` (the bundled 40 x 25 m map, 2.5 m two-way aisles),
``gen:SEED`` (`planning.warehouse.generate_warehouse`), or a map file (obstacle
lanes then from `service.commands.demo.demo_lanes`).

    lodestar bench crowd [--robots 10,30,60,100] [--maps warehouse,gen:1,gen:2] [--seed 1] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table, progress
from planning.controller import MODES, ControllerParams
from planning.errors import InvalidRequest
from planning.grid import OccupancyGrid
from planning.scenario import ObstacleScript, ObstacleSpec, RobotSpec, Scenario
from planning.simulate import (
    SimLog,
    compute_metrics,
    max_miss_distance,
    obstacle_contacts,
    plan_robot_path,
    run_scenarios,
)

RADIUS = 0.2            # robot radius [m]
OBSTACLE_RADIUS = 0.3   # [m]
RVO_MARGIN = 0.01      # [m] added to RVO2's robot radii: its agents may touch exactly (0 m apart)
DT = 0.05               # simulation step [s]; the controller runs every step (20 Hz, as the node)


# --------------------------------------------------------------------------- worlds


@dataclasses.dataclass(frozen=True)
class World:
    """A map with its obstacle lanes."""

    name: str
    grid: OccupancyGrid
    lanes: tuple


def load_world(spec: str, seed: int) -> World:
    """``warehouse``, ``gen:SEED`` or a map file (see the module docstring)."""
    from service.commands.demo import WAREHOUSE_LANES, demo_lanes

    if spec == "warehouse":
        from planning.maps import load_map
        from service.data import path as bundled_path

        return World(spec, load_map(bundled_path("warehouse")), tuple(WAREHOUSE_LANES))
    if spec.startswith("gen:"):
        from planning.warehouse import generate_warehouse

        try:
            s = int(spec[4:])
        except ValueError:
            raise InvalidRequest(f"--maps: {spec!r}: gen:SEED needs an integer seed") from None
        w = generate_warehouse(s)
        return World(spec, w.grid, w.lanes)
    from planning.maps import load_map

    try:
        grid = load_map(spec)
    except OSError as exc:
        raise InvalidRequest(f"--maps: cannot read {spec!r}: {exc.strerror or exc}") from exc
    return World(spec, grid, tuple(demo_lanes(grid, 4, bundled=False, seed=seed, radius=OBSTACLE_RADIUS)))


def _lane_points(lanes, step: float = 0.25) -> np.ndarray:
    pts = [np.linspace(a, b, max(2, int(math.dist(a, b) / step) + 1))
           for lane in lanes for a, b in zip(lane[:-1], lane[1:], strict=True)]
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def make_tasks(world: World, n: int, seed: int, speed: float) -> list[RobotSpec]:
    """``n`` robots with seeded random starts and goals (`clients.fleet.random_tasks`, as the demo)."""
    from clients.fleet import random_tasks

    grid = world.grid
    free_m2 = float((~grid.inflated(RADIUS)).sum()) * grid.resolution ** 2
    spacing = min(3.0, 0.5 * math.sqrt(free_m2 / (3 * n)))
    diag = math.hypot(grid.width * grid.resolution, grid.height * grid.resolution)
    avoid = _lane_points(world.lanes)
    tasks = random_tasks(grid, n, seed=seed, radius=RADIUS, max_speed=speed, spacing=spacing,
                         min_travel=0.25 * diag, wall_clearance=ControllerParams().rho0_static + 0.05,
                         avoid=avoid if len(avoid) else None, avoid_distance=1.2)
    return [RobotSpec(t.robot.id, (t.robot.x, t.robot.y), t.goal, speed, RADIUS) for t in tasks]


def make_scenario(world: World, robots: list[RobotSpec], *, duration: float, obstacles: int,
                  obstacle_speed: float, mode: str, safety: bool, name: str) -> Scenario:
    """The crowd as a `Scenario`: obstacle k patrols lane k mod L (L lanes), the second round of
    lanes in the opposite direction (from the other end), and so on."""
    lanes = [world.lanes[k % len(world.lanes)] for k in range(obstacles)] if world.lanes else []
    lanes = [lane if (k // len(world.lanes)) % 2 == 0 else lane[::-1] for k, lane in enumerate(lanes)]
    obs = tuple(ObstacleSpec(f"o{k + 1}", OBSTACLE_RADIUS, waypoints=tuple(tuple(p) for p in lane),
                             speed=obstacle_speed, loop=True)
                for k, lane in enumerate(lanes))
    return Scenario(name, world.grid, DT, duration, mode, 1.0 / DT, {"safety": safety}, tuple(robots), obs)


# --------------------------------------------------------------------------- RVO2 peer


def grid_rectangles(grid: OccupancyGrid) -> list[tuple[float, float, float, float]]:
    """Blocked cells as few axis-aligned rectangles (x0, y0, x1, y1) [m]: runs per row, merged
    with identical runs of the rows above."""
    occ = grid.blocked()
    open_: dict[tuple[int, int], int] = {}
    rects = []
    for j in range(occ.shape[0] + 1):
        runs = set()
        if j < occ.shape[0]:
            row = np.concatenate([[False], occ[j], [False]])
            d = np.flatnonzero(np.diff(row.astype(np.int8)))
            runs = {(int(a), int(b)) for a, b in zip(d[::2], d[1::2], strict=True)}
        for run in list(open_):
            if run not in runs:
                j0 = open_.pop(run)
                rects.append((run[0], j0, run[1], j))
        for run in runs:
            open_.setdefault(run, j)
    r, (ox, oy) = grid.resolution, grid.origin
    return [(ox + i0 * r, oy + j0 * r, ox + i1 * r, oy + j1 * r) for i0, j0, i1, j1 in rects]


def run_rvo2(sc: Scenario, paths: list[np.ndarray], params: ControllerParams, *,
             alone: bool = False) -> tuple[SimLog, np.ndarray]:
    """Drive ``sc``'s robots with RVO2 along ``paths``; returns the log and the ms per tick.

    ``alone``: every robot ignores the others (RVO2's max neighbours 0; give a
    scenario without obstacles): each one's free flow, all in one run.
    """
    import pyrvo

    n, steps = len(sc.robots), int(math.floor(sc.duration / sc.dt + 1e-9)) + 1
    vmax = max(r.max_speed for r in sc.robots)
    # neighbour distance, max neighbours, time horizon (agents), time horizon (obstacles), radius, speed
    sim = pyrvo.RVOSimulator(sc.dt, 4.0, 0 if alone else 12, 2.0, 1.0, RADIUS, vmax)
    for x0, y0, x1, y1 in grid_rectangles(sc.grid):
        sim.add_obstacle([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])  # counter-clockwise
    sim.process_obstacles()
    for r in sc.robots:
        a = sim.add_agent(r.start)
        sim.set_agent_radius(a, r.radius + RVO_MARGIN)
        sim.set_agent_max_speed(a, r.max_speed)
    script = ObstacleScript(sc)
    mids = [o.id for o in sc.obstacles]
    tracks = script.tracks_at(0.0, {})
    for p, rad in zip(tracks.pos, tracks.radius, strict=True):
        a = sim.add_agent(tuple(p))
        sim.set_agent_radius(a, float(rad))
        sim.set_agent_max_speed(a, 10.0)
    goal = np.asarray([r.goal for r in sc.robots], float)
    speed = np.asarray([r.max_speed for r in sc.robots], float)
    anchor = np.ones(n, np.int64)
    pos_t = np.full((steps, n, 2), np.nan)
    trk_t = np.full((steps, len(mids), 2), np.nan)
    pos = np.asarray([r.start for r in sc.robots], float)
    done = np.zeros(n, bool)
    ms = []
    last = 0
    for k in range(steps):
        t = k * sc.dt
        last = k
        pos_t[k] = pos
        tracks = script.tracks_at(t, {})
        trk_t[k] = tracks.pos
        d_goal = np.hypot(*(pos - goal).T)
        done |= d_goal <= params.goal_tolerance
        if done.all():
            break
        c0 = time.thread_time()
        for q in range(n):
            wp = paths[q]
            if done[q] or len(wp) < 2:
                sim.set_agent_pref_velocity(q, (0.0, 0.0))
                continue
            while anchor[q] < len(wp) - 1 and math.dist(pos[q], wp[anchor[q]]) < params.switch_radius:
                anchor[q] += 1
            to = wp[anchor[q]] - pos[q]
            dist = math.hypot(*to)
            v = speed[q] if anchor[q] < len(wp) - 1 else min(speed[q], dist)  # 1 s braking at the goal
            sim.set_agent_pref_velocity(q, tuple(to / dist * v) if dist > 1e-9 else (0.0, 0.0))
        for m in range(len(mids)):
            sim.set_agent_position(n + m, tuple(tracks.pos[m]))
            sim.set_agent_velocity(n + m, tuple(tracks.vel[m]))
            sim.set_agent_pref_velocity(n + m, tuple(tracks.vel[m]))
        sim.do_step()
        pos = np.asarray([sim.get_agent_position(q).to_tuple() for q in range(n)], float)
        ms.append((time.thread_time() - c0) * 1e3)
    s = slice(0, last + 1)
    log = SimLog(t=np.arange(last + 1) * sc.dt, robot_ids=[r.id for r in sc.robots],
                 robot_radius=np.asarray([r.radius for r in sc.robots], float), goal=goal, pos=pos_t[s],
                 cmd=np.full((last + 1, n, 2), np.nan), att=np.full((last + 1, n, 2), np.nan), track_ids=mids,
                 track_radius=np.asarray([o.radius for o in sc.obstacles], float), track_pos=trk_t[s],
                 track_start=np.zeros(len(mids)), state=np.zeros((last + 1, n), np.int64), paths=list(paths))
    return log, np.asarray(ms)


def rvo2_available() -> str | None:
    """None when pyrvo imports, else why not."""
    try:
        import pyrvo  # noqa: F401
    except Exception as exc:  # noqa: BLE001 (any import failure is reported, not raised)
        return f"pyrvo does not import: {exc}"
    return None


# --------------------------------------------------------------------------- judging


def unavoidable(log: SimLog, q: int, m: int, k: int, robot_speed: float) -> bool:
    """Whether no controller could have avoided robot ``q``'s contact with obstacle ``m`` starting at
    segment ``k``: `max_miss_distance` from the last sample since which the obstacle's velocity was
    constant, against that velocity, is below the sum of radii."""
    trk = log.track_pos[:, m]
    v = np.diff(trk, axis=0) / np.diff(log.t)[:, None]
    k0 = k
    vel = v[min(k, len(v) - 1)]
    while k0 > 0 and np.all(np.isfinite(v[k0 - 1])) and np.allclose(v[k0 - 1], vel, atol=1e-6):
        k0 -= 1
    rel0 = log.pos[k0, q] - trk[k0]
    miss = max_miss_distance(rel0, vel, robot_speed, headings=720)
    return miss < log.robot_radius[q] + log.track_radius[m]


def judge(sc: Scenario, log: SimLog, free_flow: np.ndarray, params: ControllerParams,
          step_ms: np.ndarray) -> dict[str, Any]:
    """One row's figures from a run's log (see the module docstring)."""
    ms = compute_metrics(sc, log, goal_tolerance=params.goal_tolerance)
    n = len(ms)
    arrived = np.array([m.reached for m in ms])
    ttg = np.array([m.time_to_goal if m.reached else np.nan for m in ms], float)
    both = arrived & np.isfinite(free_flow)
    unavoid = avoid = 0
    hit_unavoid = set()
    for q, m, k in obstacle_contacts(log):
        if unavoidable(log, q, m, k, sc.robots[q].max_speed):
            unavoid += 1
            hit_unavoid.add(q)
        else:
            avoid += 1
    obst_robots = {q for q, m in enumerate(ms) if m.obstacle_collisions}
    ratios = [m.path_ratio for m in ms if m.path_ratio is not None]
    return {
        "robots_wall": sum(m.wall_collisions > 0 for m in ms),
        "robots_robot": sum(m.robot_collisions > 0 for m in ms),
        "robots_obstacle": len(obst_robots - hit_unavoid),
        "robots_obstacle_unavoidable": len(hit_unavoid),
        "wall_contacts": sum(m.wall_collisions for m in ms),
        "robot_contacts": sum(m.robot_collisions for m in ms) // 2,
        "obstacle_contacts_avoidable": avoid, "obstacle_contacts_unavoidable": unavoid,
        "left_map": sum(m.left_map for m in ms),
        "arrived": int(arrived.sum()),
        "arrived_pct": 100.0 * arrived.mean() if n else None,
        "free_flow_unreached": int((~np.isfinite(free_flow)).sum()),
        "ttg_over_free": (float(np.nansum(ttg[both]) / free_flow[both].sum()) if both.any() else None),
        "path_ratio": float(np.mean(ratios)) if ratios else None,
        "safety_steps": sum(m.safety_steps for m in ms),
        "step_ms_median": float(np.median(step_ms)) if len(step_ms) else None,
        "step_ms_p99": float(np.percentile(step_ms, 99)) if len(step_ms) else None,
        "sim_time": float(log.t[-1]) if len(log.t) else 0.0,
    }


def _solo(world: World, robots: list[RobotSpec], args: argparse.Namespace, mode: str,
          safety: bool) -> np.ndarray:
    """Free-flow time [s] of each robot alone on the map (no obstacles), one lockstep batch; NaN where
    the robot does not arrive alone."""
    solo = [make_scenario(world, [r], duration=args.free_limit, obstacles=0, obstacle_speed=0.0, mode=mode,
                          safety=safety, name=f"solo-{r.id}") for r in robots]
    res = run_scenarios(solo)
    return np.array([s.robots[0].time_to_goal if s.robots[0].reached else np.nan for s in res], float)


def run_row(world: World, n: int, args: argparse.Namespace, rvo_problem: str | None) -> list[dict[str, Any]]:
    """Every controller on one map with ``n`` robots: the crowd, and each robot alone (free flow)."""
    params = ControllerParams(mode=args.mode) if args.mode else ControllerParams()
    mode = params.mode
    robots = make_tasks(world, n, args.seed + n, args.speed)
    peers = [("lodestar", True), ("layer-off", False)]
    free = {name: _solo(world, robots, args, mode, safety) for name, safety in peers}
    ref = free[peers[0][0]]
    # one time limit for every controller: 30 s + twice the longest free flow of the default controller
    limit = 30.0 + 2.0 * float(np.nanmax(ref)) if np.isfinite(ref).any() else args.free_limit
    base = {"map": world.name, "robots": n, "obstacles": args.obstacles, "time_limit_s": round(limit, 1)}
    rows = []
    for name, safety in peers:
        sc = make_scenario(world, robots, duration=limit, obstacles=args.obstacles,
                           obstacle_speed=args.obstacle_speed, mode=mode, safety=safety,
                           name=f"{world.name}-{n}-{name}")
        (res,) = run_scenarios([sc])
        row = {**base, "controller": name, **judge(sc, res.log, free[name], params, res.step_cpu_ms)}
        late = [s for s, m in zip(res.final_state, res.robots, strict=True) if not m.reached]
        row["not_arrived"] = ",".join(f"{late.count(s)} {s}" for s in sorted(set(late)))
        rows.append(row)
    if args.rvo2:
        if rvo_problem:
            rows.append({**base, "controller": "rvo2", "note": rvo_problem})
        else:
            sc = make_scenario(world, robots, duration=limit, obstacles=args.obstacles,
                               obstacle_speed=args.obstacle_speed, mode=mode, safety=False,
                               name=f"{world.name}-{n}-rvo2")
            # the same A* waypoints as the simulator gives (the planner is deterministic)
            paths = [plan_robot_path(world.grid, r.start, r.goal, r.radius, params) for r in robots]
            empty = dataclasses.replace(sc, obstacles=(), duration=args.free_limit)
            alone, _ = run_rvo2(empty, paths, params, alone=True)
            ms_alone = compute_metrics(sc, alone, goal_tolerance=params.goal_tolerance)
            free_rvo = np.array([m.time_to_goal if m.reached else np.nan for m in ms_alone], float)
            log, ms = run_rvo2(sc, paths, params)
            row = {**base, "controller": "rvo2", **judge(sc, log, free_rvo, params, ms)}
            row["not_arrived"] = f"{n - row['arrived']} late" if row["arrived"] < n else ""
            rows.append(row)
    return rows


def goals(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 9's goals, judged on the default controller's rows."""
    own = [r for r in rows if r["controller"] == "lodestar"]

    def where(pred) -> str:
        return ", ".join(f"{r['map']}/{r['robots']}" for r in own if pred(r))

    bad_c = where(lambda r: r["robots_wall"] or r["robots_robot"])
    bad_o = where(lambda r: r["robots_obstacle"])
    bad_a = where(lambda r: r["arrived_pct"] < 99.0)
    at30 = [r for r in own if r["map"] == "warehouse" and r["robots"] == 30]
    ttg = ", ".join(f"{r['ttg_over_free']:.2f}" for r in at30 if r["ttg_over_free"] is not None)
    return [
        {"goal": "no wall or robot contact in any row", "ok": not bad_c, "detail": bad_c},
        {"goal": "no avoidable obstacle contact in any row", "ok": not bad_o, "detail": bad_o},
        {"goal": ">= 99 % arrive within the time limit in every row", "ok": not bad_a, "detail": bad_a},
        {"goal": "mean time-to-goal <= 1.3 x free flow at 30 robots on the bundled map",
         "ok": bool(at30) and all(r["ttg_over_free"] is not None and r["ttg_over_free"] <= 1.3 for r in at30),
         "detail": ttg or "no such row"},
    ]


COLUMNS = ["map", "robots", "controller", "robots_wall", "robots_robot", "robots_obstacle",
           "robots_obstacle_unavoidable", "arrived_pct", "ttg_over_free", "path_ratio", "step_ms_median",
           "step_ms_p99", "safety_steps", "time_limit_s", "not_arrived"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lodestar bench crowd", description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="10,30,60,100", help="fleet sizes, comma-separated")
    ap.add_argument("--maps", default="warehouse,gen:1,gen:2",
                    help="comma-separated: warehouse (bundled), gen:SEED (generated), or map files")
    ap.add_argument("--seed", type=int, default=1, help="seed of the tasks (default 1)")
    ap.add_argument("--speed", type=float, default=0.5, help="robot speed [m/s] (default 0.5)")
    ap.add_argument("--obstacles", type=int, default=4, help="moving obstacles per map (default 4)")
    ap.add_argument("--obstacle-speed", type=float, default=0.5, help="[m/s] (default 0.5)")
    ap.add_argument("--mode", default=None, choices=MODES,
                    help="controller mode (default: the controller's default)")
    ap.add_argument("--free-limit", type=float, default=300.0,
                    help="time limit [s] of the free-flow runs (default 300)")
    ap.add_argument("--no-rvo2", dest="rvo2", action="store_false", help="skip the RVO2 peer")
    add_json_argument(ap)
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in args.robots.split(",") if x]
    except ValueError:
        raise InvalidRequest(f"--robots: {args.robots!r} is not a comma-separated list of integers") from None
    if not sizes or min(sizes) < 1:
        raise InvalidRequest(f"--robots: sizes must be >= 1, got {args.robots!r}")
    if not (args.speed > 0 and args.obstacle_speed >= 0 and args.obstacles >= 0 and args.free_limit > 0):
        raise InvalidRequest("--speed and --free-limit must be > 0, --obstacles and --obstacle-speed >= 0")
    worlds = [load_world(s, args.seed) for s in args.maps.split(",") if s]
    rvo_problem = rvo2_available() if args.rvo2 else None
    t0 = time.perf_counter()
    rows = []
    with progress("crowd rows", len(worlds) * len(sizes), args.json) as advance:
        for w in worlds:
            for n in sizes:
                advance(0, description=f"{n} robots")
                rows += run_row(w, n, args, rvo_problem)
                advance()
    elapsed = time.perf_counter() - t0
    title = ("Crowds with random tasks and moving obstacles, simulated; robots_* = robots with a contact of "
             "that kind\n(obstacle: avoidable by max_miss_distance; _unavoidable apart); ttg_over_free = "
             "mean time-to-goal / mean free-flow time;\nstep_ms = controller CPU time per tick, whole fleet"
             + (f"; RVO2 skipped: {rvo_problem}" if rvo_problem else ""))
    gs = goals(rows)
    table = (format_table(rows, COLUMNS, title=title) + "\n\n"
             + "\n".join(f"{'PASS' if g['ok'] else 'FAIL'}  {g['goal']}"
                         + (f"  ({g['detail']})" if g["detail"] else "") for g in gs)
             + f"\n\n{len(rows)} runs in {elapsed:.0f} s")
    emit({"benchmark": "crowd", "rvo2": rvo_problem or "pyrvo",
          "seed": args.seed, "rows": rows, "goals": gs, "seconds": round(elapsed, 1)}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
