"""`lodestar demo`: the whole system on one machine, with embedded defaults: a crowd in a warehouse.

It starts ``lodestar serve`` as a child process (HTTP service on a free port,
its SQLite store in a temporary directory, its embedded Zenoh router on a free
loopback port, the controller node inside), uploads the bundled warehouse map
(or ``--map FILE``), starts an obstacle publisher process with moving
obstacles going up and down the cross aisles, and runs a fleet of simulated
robots here (`clients.fleet.FleetRun`): 20 by default, with random tasks in
the two-way aisles. With ``--tasks lifelong`` (the default) a robot that
arrives gets a new random task until ``--duration`` is up, then each robot
finishes the task it has (within ``--finish`` seconds); with ``--tasks once``
each robot has its one task. It prints a progress line every few seconds, a
summary table (per robot: tasks done, collisions by kind; fleet: tasks per
minute, least separation and wall clearance) and writes a picture of the run
(map, planned paths, trajectories). Exit status 0 only when no robot collided
(with a wall or the map's edge, another robot or an obstacle) and every robot
finished its tasks.

Every child is stopped on the way out (terminate, bounded wait, kill), Ctrl-C
included.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from planning.vocabulary import Mode

__all__ = ["crowd_capacity", "demo_lanes", "register"]

#: Obstacle lanes of the bundled warehouse (world metres): up and down the two cross aisles, the
#: left end aisle and the loading area, so each one crosses every rack aisle.
WAREHOUSE_LANES = (
    ((13.25, 1.2), (13.25, 23.8)),
    ((23.75, 23.8), (23.75, 1.2)),
    ((1.8, 2.0), (1.8, 23.0)),
    ((34.6, 23.0), (34.6, 2.0)),
)

#: Least distance [m] between the robots' starts and goals: two robot diameters and a gap to pass.
MIN_SPACING = 1.0
#: Robot and obstacle radii of the demo [m].
ROBOT_RADIUS, OBSTACLE_RADIUS = 0.2, 0.3
#: Starts and goals stay this far from the obstacle lanes [m].
LANE_CLEARANCE = 1.2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="everything on one machine: service, controller, a crowd of robots, "
                       "moving obstacles",
                       description="Start the service (with its embedded Zenoh router and the "
                       "controller node), a crowd of simulated robots with random tasks in the two-way "
                       "aisles of the bundled warehouse map and moving obstacles; print progress and a "
                       "summary table, write a picture. Exit 0 only when no robot collided and every robot "
                       "finished its tasks.")
    p.add_argument("--robots", type=int, default=20, help="number of robots (default 20)")
    p.add_argument("--tasks", choices=["once", "lifelong"], default="lifelong",
                   help="lifelong: a new random task at each arrival until --duration is up, then each robot "
                   "finishes the one it has (default); once: each robot its one task, --duration the limit")
    p.add_argument("--obstacles", type=int, default=4, help="number of moving obstacles (default 4)")
    p.add_argument("--map", default=None, metavar="FILE", help="map file (default: the bundled warehouse)")
    p.add_argument("--duration", type=float, default=30.0, metavar="S",
                   help="time during which robots get new tasks (lifelong), or the time limit (once) [s] "
                   "(default 30)")
    p.add_argument("--finish", type=float, default=60.0, metavar="S",
                   help="lifelong: time limit to finish the current tasks after --duration [s] (default 60; "
                        "the run ends as soon as every robot has finished)")
    p.add_argument("--png", default="lodestar-demo.png", metavar="OUT",
                   help="picture of the run (default lodestar-demo.png)")
    p.add_argument("--max-speed", type=float, default=0.8, metavar="M_S",
                   help="robot speed [m/s] (default 0.8)")
    p.add_argument("--obstacle-speed", type=float, default=0.5, metavar="M_S",
                   help="obstacle speed [m/s] (default 0.5)")
    p.add_argument("--mode", default=None, choices=[m.value for m in Mode],
                   help="controller mode; given, the controller runs as its own 'lodestar controller' "
                   "process next to the service (default: the node inside the service, default mode)")
    p.add_argument("--no-coordination", dest="coordination", action="store_false",
                   help="turn the controller's fleet traffic coordination off (docs/traffic.md)")
    p.add_argument("--seed", type=int, default=1, help="seed of the starts and goals (default 1)")
    p.add_argument("--data-dir", default=None, metavar="DIR",
                   help="the service's store directory (default: a temporary directory, removed at the end)")
    p.add_argument("--json", action="store_true",
                   help="print the fleet outcomes as JSON on stdout (everything else goes to stderr)")
    p.add_argument("--record", metavar="FILE.mcap", help="record the run's Zenoh topics as MCAP for Foxglove "
                   "(docs/foxglove-and-ros2.md)")
    p.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve the run live to Foxglove over its WebSocket protocol on 127.0.0.1:PORT "
                   "(default 8765)")
    p.set_defaults(func=_run)


def crowd_capacity(grid: Any, *, radius: float, spacing: float, wall_clearance: float,
                   avoid: Any = None, avoid_distance: float = 0.0, seed: int = 0) -> int:
    """How many robots the demo can place on ``grid``: a third of a greedy packing of free points.

    Points are cell centres where a disc of ``radius`` fits with ``wall_clearance``
    to spare [m], ``avoid_distance`` from the ``avoid`` points (K, 2), at least
    ``spacing`` [m] apart (random-order greedy packing, seeded). Each robot needs
    three of them (`clients.fleet_tasks.random_tasks` draws a start, a goal and a
    spare per robot).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    free = ~grid.inflated(radius + wall_clearance + 0.5 * grid.resolution)
    jj, ii = np.nonzero(free)
    if len(ii) == 0:
        return 0
    pts = grid.cells_to_world(np.column_stack([ii, jj]))
    if avoid is not None and len(avoid) and avoid_distance > 0:
        pts = pts[cKDTree(np.asarray(avoid, float).reshape(-1, 2)).query(pts)[0] >= avoid_distance]
    if len(pts) == 0:
        return 0
    tree = cKDTree(pts)
    alive = np.ones(len(pts), bool)
    count = 0
    for i in np.random.default_rng(seed).permutation(len(pts)):
        if alive[i]:
            count += 1
            alive[tree.query_ball_point(pts[i], spacing)] = False
    return count // 3


def demo_lanes(grid: Any, n: int, *, bundled: bool, seed: int, radius: float) -> list[tuple]:
    """Waypoints of ``n`` obstacle lanes (world metres).

    The bundled warehouse has four hand-laid lanes (`WAREHOUSE_LANES`); other
    maps, or more obstacles, get A* paths between far-apart free points.
    """
    import numpy as np

    from clients.geometry import sample_free_points
    from planning.errors import InvalidRequest
    from planning.guidance import plan_waypoints

    if bundled and n <= len(WAREHOUSE_LANES):
        return [tuple(lane) for lane in WAREHOUSE_LANES[:n]]
    rng = np.random.default_rng(seed + 1000)
    lanes = [tuple(lane) for lane in WAREHOUSE_LANES] if bundled else []
    tries = 0
    while len(lanes) < n:
        tries += 1
        if tries > 50 * n:
            raise InvalidRequest(f"could not lay out {n} obstacle lanes on this map")
        a, b = sample_free_points(grid, 2, radius=radius, spacing=0.0, rng=rng)
        if math.dist(a, b) < 0.3 * math.hypot(grid.width * grid.resolution, grid.height * grid.resolution):
            continue
        wp = plan_waypoints(grid, tuple(a), tuple(b), robot_radius=radius + 0.1)
        if wp.ok and len(wp.waypoints) >= 2:
            lanes.append(tuple((float(x), float(y)) for x, y in wp.waypoints))
    return lanes[:n]


def _lane_points(lanes, step: float = 0.25):
    import numpy as np

    pts = []
    for lane in lanes:
        for a, b in zip(lane[:-1], lane[1:], strict=True):
            k = max(2, int(math.dist(a, b) / step) + 1)
            pts.append(np.linspace(a, b, k))
    return np.concatenate(pts) if pts else np.zeros((0, 2))


#: Human-readable output goes to stdout, or to stderr with --json (stdout then holds only the JSON).
_OUT = {"file": None}


def _say(line: str) -> None:
    print(line, file=_OUT["file"] or sys.stdout, flush=True)


def _run(args: argparse.Namespace) -> int:
    import multiprocessing as mp
    import subprocess

    import zenoh

    from clients.fleet import format_progress, format_table, run_fleet
    from clients.fleet_tasks import GoalSampler, random_tasks
    from clients.http import ServiceClient, ServiceUnavailableError
    from clients.obstacles import run_obstacles_process
    from clients.procs import child_process, lodestar_command, stop_child
    from clients.recording.live import live_recording
    from clients.zenoh_config import free_port, make_config
    from planning.controller import ControllerParams
    from planning.errors import InvalidRequest
    from planning.maps import load_map
    from service.data import path as bundled_path
    from service.progress import interactive, timed_progress

    _OUT["file"] = sys.stderr if args.json else None
    if args.robots < 1:
        raise InvalidRequest(f"--robots must be >= 1, got {args.robots}")
    if args.record and not Path(args.record).resolve().parent.is_dir():
        raise InvalidRequest(f"--record: directory {str(Path(args.record).parent)!r} does not exist")
    if args.obstacles < 0:
        raise InvalidRequest(f"--obstacles must be >= 0, got {args.obstacles}")
    if not args.duration > 0:
        raise InvalidRequest(f"--duration must be > 0 s, got {args.duration}")
    if not args.finish >= 0:
        raise InvalidRequest(f"--finish must be >= 0 s, got {args.finish}")
    if not args.max_speed > 0:
        raise InvalidRequest(f"--max-speed must be > 0 m/s, got {args.max_speed}")
    bundled = args.map is None
    map_path = Path(bundled_path("warehouse")) if bundled else Path(args.map)
    grid = load_map(map_path)
    radius = ROBOT_RADIUS
    lanes = demo_lanes(grid, args.obstacles, bundled=bundled, seed=args.seed, radius=OBSTACLE_RADIUS)
    avoid = _lane_points(lanes)
    avoid = avoid if len(avoid) else None
    # Goals off the obstacle lanes and half a metre off the racks (inside the static repulsion's range a
    # robot settles short of a goal by a wall); tasks of 0.6-1 "reach" in a straight line, a reach being
    # what a robot drives in 40 % of the time limit (lifelong: of --duration).
    wall_clearance = ControllerParams().rho0_static + 0.05
    diag = math.hypot(grid.width * grid.resolution, grid.height * grid.resolution)
    reach = 0.4 * args.max_speed * args.duration
    lo, hi = min(0.25 * diag, 0.6 * reach), reach
    # 3 m apart where the map has room for it, closer on crowded maps (never below MIN_SPACING)
    free_m2 = float((~grid.inflated(radius)).sum()) * grid.resolution ** 2
    spacing = max(MIN_SPACING, min(3.0, 0.5 * math.sqrt(free_m2 / (3 * args.robots))))
    capacity = crowd_capacity(grid, radius=radius, spacing=MIN_SPACING, wall_clearance=wall_clearance,
                              avoid=avoid, avoid_distance=LANE_CLEARANCE, seed=args.seed)
    too_many = (f"--robots {args.robots}: the map {map_path.name} holds at most {capacity} robots "
                f"(starts and goals {MIN_SPACING:g} m apart, {wall_clearance:g} m off walls, "
                f"{LANE_CLEARANCE:g} m off the obstacle lanes)")
    if args.robots > capacity:
        raise InvalidRequest(too_many)
    try:
        tasks = random_tasks(grid, args.robots, seed=args.seed, radius=radius, max_speed=args.max_speed,
                             spacing=spacing, min_travel=lo, max_travel=hi, wall_clearance=wall_clearance,
                             avoid=avoid, avoid_distance=LANE_CLEARANCE)
    except InvalidRequest:
        raise InvalidRequest(too_many) from None
    sampler = None
    if args.tasks == "lifelong":
        sampler = GoalSampler(grid, radius=radius, wall_clearance=wall_clearance, spacing=spacing,
                              min_travel=lo, max_travel=hi, seed=args.seed + 1, avoid=avoid,
                              avoid_distance=LANE_CLEARANCE)
    limit = args.duration + (args.finish if args.tasks == "lifelong" else 0.0)

    with contextlib.ExitStack() as stack:
        data_dir = Path(args.data_dir) if args.data_dir else Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix="lodestar-demo-")))
        data_dir.mkdir(parents=True, exist_ok=True)
        http_port, zenoh_port = free_port(), free_port()
        endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        base = f"http://127.0.0.1:{http_port}"
        log_path = data_dir / "serve.log"
        serve_log = stack.enter_context(open(log_path, "w"))  # noqa: SIM115 (closed by the stack)
        _say(f"lodestar demo: starting the service on {base} (Zenoh router {endpoint}, store {data_dir})")
        env = dict(os.environ, LODESTAR_CONTROLLER="true",
                   LODESTAR_COORDINATION="true" if args.coordination else "false")
        if args.mode:  # the controller runs apart; the service's live view draws that mode's ranges
            env["LODESTAR_CONTROLLER_MODE"] = args.mode
        serve = stack.enter_context(child_process(
            lodestar_command("serve", "--host", "127.0.0.1", "--port", str(http_port), "--data-dir",
                             str(data_dir), "--listen", endpoint, "--no-access-log",
                             *(["--no-controller"] if args.mode else [])),
            stdout=serve_log, stderr=subprocess.STDOUT, env=env, stop_timeout_s=8.0))
        if args.mode:  # the controller then hosts the router
            stack.enter_context(child_process(
                lodestar_command("controller", "--listen", endpoint, "--rate", "20", "--mode", args.mode,
                                 "--data-dir", str(data_dir),
                                 *([] if args.coordination else ["--no-coordination"])),
                stdout=serve_log, stderr=subprocess.STDOUT))
        http = stack.enter_context(ServiceClient(base, timeout_s=60.0))
        try:
            # generous: on a fresh machine the first start compiles the numba kernels (cached after)
            http.wait_healthy(180.0, alive=lambda: serve.poll() is None)
        except ServiceUnavailableError:
            serve_log.flush()
            tail = log_path.read_text(errors="replace").strip().splitlines()[-10:]
            raise ServiceUnavailableError("the service did not start:\n  " + "\n  ".join(tail)) from None
        _say(f"lodestar demo: live view at {base}/ (open it in a browser: it shows the run while it lasts)")
        info = http.upload_map(grid)
        map_id = info["map_id"]
        # one plan first: warms the planner up (its first call compiles) and checks the map is usable
        first = tasks[0]
        http.plan(map_id, (first.robot.x, first.robot.y), first.goal, robot_radius=radius)
        _say(f"lodestar demo: map {map_path.name} ({grid.width} x {grid.height} cells at "
             f"{grid.resolution:g} m) is {map_id}; {len(tasks)} robots at {args.max_speed:g} m/s with "
             f"{args.tasks} random tasks ({lo:.0f}-{hi:.0f} m), {len(lanes)} moving obstacles at "
             f"{args.obstacle_speed:g} m/s; "
             + (f"new tasks for {args.duration:g} s, then up to {args.finish:g} s to finish them"
                if args.tasks == "lifelong" else f"time limit {args.duration:g} s"))

        ctx = mp.get_context("spawn")
        stop, go = ctx.Event(), ctx.Event()
        t_go = ctx.Value("d", 0.0)
        obst_q, obst_ready = ctx.Queue(), ctx.Event()
        obst_proc = None
        if lanes:
            scenario_doc = {
                "name": "demo", "map_file": str(map_path.resolve()),
                "robots": [{"id": t.robot.id, "start": [t.robot.x, t.robot.y], "goal": list(t.goal),
                            "max_speed": t.robot.max_speed, "radius": t.robot.radius} for t in tasks],
                "obstacles": [{"id": f"o{k + 1}", "radius": OBSTACLE_RADIUS, "speed": args.obstacle_speed,
                               "waypoints": [list(p) for p in lane], "loop": True}
                              for k, lane in enumerate(lanes)],
            }
            obst_proc = ctx.Process(target=run_obstacles_process, name="lodestar-demo-obstacles", kwargs=dict(
                conf_json={"mode": "client", "connect": [endpoint]}, scenario_doc=scenario_doc, t_go=t_go,
                go=go, stop=stop, duration=limit + 120.0, result_queue=obst_q, source="demo",
                rate_hz=20.0, ready=obst_ready))
            obst_proc.start()
            stack.callback(stop_child, obst_proc)
            stack.callback(stop.set)
            deadline = time.monotonic() + 60.0
            while not obst_ready.wait(0.1):
                if not obst_proc.is_alive() or time.monotonic() > deadline:
                    raise ServiceUnavailableError("the obstacle publisher did not start (see above)")
        session = stack.enter_context(zenoh.open(make_config("client", connect=[endpoint])))
        stack.enter_context(live_recording(session, record=args.record, foxglove=args.foxglove, grid=grid,
                                           default_radius=radius, say=_say))
        bar = stack.enter_context(timed_progress("demo", limit, enabled=interactive(args.json)))
        bar_on = interactive(args.json)

        def progress(p: Any) -> None:
            if bar_on:
                bar(p.elapsed_s, format_progress(p).split("] ", 1)[-1])
            elif not args.json:
                _say(format_progress(p))

        t_go.value = time.time()
        go.set()
        t0 = time.monotonic()
        result = run_fleet(session, tasks, grid=grid, map_id=map_id, duration=args.duration, rate_hz=50.0,
                           progress=progress, progress_every_s=1.0 if bar_on else 5.0,
                           wait_controller_s=120.0, task_mode=args.tasks, goal_sampler=sampler,
                           finish_s=args.finish)
        wall = time.monotonic() - t0
        stop.set()
        obstacles_out = None
        if obst_proc is not None:
            with contextlib.suppress(Exception):
                obstacles_out = obst_q.get(timeout=10)
    _say("")
    _say(format_table(result))
    s = result.summary()
    kinds = ", ".join(f"{k} {v}" for k, v in s["collisions"].items())
    _say(f"lodestar demo: {'OK' if result.ok else 'FAILED'}: {s['reached']}/{len(tasks)} robots finished "
         f"their tasks, {s['collided']} collided (collisions: {kinds}); {s['tasks_done']} tasks done, "
         f"{s['tasks_per_minute']:.1f} per minute; {wall:.1f} s of wall time")
    if args.json:
        print(json.dumps(result.to_json()))
    if args.png:
        _picture(args.png, grid, result, tasks, obstacles_out, OBSTACLE_RADIUS, title=(
            f"lodestar demo: {len(tasks)} robots, {s['tasks_done']} tasks ({s['tasks_per_minute']:.0f}/min), "
            f"{s['reached']}/{len(tasks)} finished, {s['collided']} collided, {wall:.0f} s"))
        _say(f"lodestar demo: picture written to {args.png}")
    return 0 if result.ok else 1


def _picture(out: str, grid: Any, result: Any, tasks: list, obstacles: dict | None, obstacle_radius: float,
             *, title: str) -> None:
    import numpy as np

    from service.render import PALETTE, Disc, Marker, Polyline, render_map

    paths, trajectories, discs, markers = [], [], [], []
    for k, t in enumerate(tasks):
        rid = t.robot.id
        color = PALETTE[k % len(PALETTE)]
        if result.paths.get(rid):
            paths.append(Polyline(result.paths[rid], color=color, width=1.0, dots=True))
        traj = result.trajectories.get(rid)
        if traj is not None and len(traj):
            trajectories.append(Polyline(traj.tolist(), color=color, width=2.0, label=rid))
            discs.append(Disc(tuple(traj[-1]), t.robot.radius, color=color, label=rid))
        markers.append(Marker((t.robot.x, t.robot.y), "start", size=4.0))
        markers.append(Marker(tuple(result.robots[k].goal), "goal", size=4.0))   # its last goal
    if obstacles:
        pos = np.asarray(obstacles["pos"], float)
        for m, oid in enumerate(obstacles["ids"]):
            xy = pos[:, m] if len(pos) else np.zeros((0, 2))
            xy = xy[np.isfinite(xy[:, 0])] if len(xy) else xy
            if len(xy):
                trajectories.append(Polyline(xy[::5].tolist(), color=(150, 150, 150), width=1.0))
                discs.append(Disc(tuple(xy[-1]), obstacle_radius, color=(120, 120, 120), label=oid))
    png = render_map(grid, paths=paths, trajectories=trajectories, discs=discs, markers=markers, title=title,
                     max_side=1600)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_bytes(png)

