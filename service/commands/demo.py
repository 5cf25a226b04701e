"""`lodestar demo`: the whole system on one machine, with embedded defaults.

It starts ``lodestar serve`` as a child process (HTTP service on a free port,
its SQLite store in a temporary directory, its embedded Zenoh router on a free
loopback port, the controller node inside), uploads the bundled warehouse map
(or ``--map FILE``), starts an obstacle publisher process with moving
obstacles going up and down the cross aisles, and runs a fleet of simulated
robots here (`clients.fleet.run_fleet`) with goals across the map. It prints
a progress line every few seconds, ends when every robot has arrived or the
time limit passes, prints a summary table and writes a picture of the run
(map, planned paths, trajectories). Exit status 0 only when every robot
arrived without collision.

Every child is stopped on the way out (terminate, bounded wait, kill), Ctrl-C
included.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["demo_lanes", "register"]

#: Obstacle lanes of the bundled warehouse (world metres): up and down the two cross aisles, the
#: left end aisle and the loading area, so each one crosses every rack aisle.
WAREHOUSE_LANES = (
    ((13.25, 1.2), (13.25, 23.8)),
    ((23.75, 23.8), (23.75, 1.2)),
    ((1.8, 2.0), (1.8, 23.0)),
    ((34.6, 23.0), (34.6, 2.0)),
)


#: Robots of the bundled warehouse, (start, goal) in world metres. Most swap to a neighbouring aisle,
#: so they cross the cross aisles the obstacles run in; each aisle is used in one direction only and no
#: two planned routes cross, so robots meet the obstacles (and each other only in passing), never
#: head-on in a 2.5 m aisle. Aisle centre lines: bottom main aisle y = 1.75, rack aisles 5.45, 8.95,
#: 12.45, 15.95, 19.45, top main aisle 23.2 (22.4 clears its columns); the loading area is x > 33.7.
WAREHOUSE_TASKS = (
    ((7.5, 1.75), (29.0, 5.45)),
    ((29.0, 8.95), (7.5, 12.45)),
    ((7.5, 15.95), (29.0, 19.45)),
    ((29.0, 22.4), (7.5, 22.4)),
    ((38.5, 2.5), (38.5, 22.5)),
    ((18.5, 1.75), (37.0, 9.0)),
    ((20.0, 8.95), (5.0, 8.95)),
    ((20.0, 15.95), (37.0, 14.0)),
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="everything on one machine: service, controller, fleet, moving obstacles",
                       description="Start the service (with its embedded Zenoh router and the "
                       "controller node), a fleet of simulated robots on the bundled warehouse map and "
                       "moving obstacles; print progress and a summary table, write a picture. Exit 0 only "
                       "when every robot arrives without collision.")
    p.add_argument("--robots", type=int, default=8, help="number of robots (default 8)")
    p.add_argument("--obstacles", type=int, default=4, help="number of moving obstacles (default 4)")
    p.add_argument("--map", default=None, metavar="FILE", help="map file (default: the bundled warehouse)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="time limit of the run [s] (default 60)")
    p.add_argument("--png", default="lodestar-demo.png", metavar="OUT",
                   help="picture of the run (default lodestar-demo.png)")
    p.add_argument("--max-speed", type=float, default=0.8, metavar="M_S",
                   help="robot speed [m/s] (default 0.8)")
    p.add_argument("--obstacle-speed", type=float, default=0.5, metavar="M_S",
                   help="obstacle speed [m/s] (default 0.5)")
    p.add_argument("--mode", default=None, choices=["apf", "guided", "elliptic", "predictive"],
                   help="controller mode; given, the controller runs as its own 'lodestar controller' "
                   "process next to the service (default: the node inside the service, default mode)")
    p.add_argument("--seed", type=int, default=1, help="seed of the starts and goals (default 1)")
    p.add_argument("--data-dir", default=None, metavar="DIR",
                   help="the service's store directory (default: a temporary directory, removed at the end)")
    p.add_argument("--json", action="store_true", help="print the fleet outcomes as JSON after the table")
    p.set_defaults(func=_run)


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


def _say(line: str) -> None:
    print(line, flush=True)


def _run(args: argparse.Namespace) -> int:
    import multiprocessing as mp
    import subprocess

    import zenoh

    from clients.fleet import FleetTask, format_progress, format_table, random_tasks, run_fleet
    from clients.http import ServiceClient, ServiceUnavailableError
    from clients.obstacles import run_obstacles_process
    from clients.procs import child_process, lodestar_command, stop_child
    from clients.sim_robot import SimRobot
    from clients.zenoh_config import free_port, make_config
    from planning.controller import ControllerParams
    from planning.errors import InvalidRequest
    from planning.maps import load_map
    from service.data import path as bundled_path

    if args.robots < 1:
        raise InvalidRequest(f"--robots must be >= 1, got {args.robots}")
    if args.obstacles < 0:
        raise InvalidRequest(f"--obstacles must be >= 0, got {args.obstacles}")
    if not args.duration > 0:
        raise InvalidRequest(f"--duration must be > 0 s, got {args.duration}")
    bundled = args.map is None
    map_path = Path(bundled_path("warehouse")) if bundled else Path(args.map)
    grid = load_map(map_path)
    radius, obstacle_radius = 0.2, 0.3
    lanes = demo_lanes(grid, args.obstacles, bundled=bundled, seed=args.seed, radius=obstacle_radius)
    avoid = _lane_points(lanes)
    diag = math.hypot(grid.width * grid.resolution, grid.height * grid.resolution)
    # Goals across the map, yet reachable well within the time limit; off the obstacle lanes and half a
    # metre off the racks (inside the static repulsion range a robot settles short of a goal by a wall).
    reach = 0.4 * args.max_speed * args.duration
    if bundled and args.robots <= len(WAREHOUSE_TASKS):
        tasks = [FleetTask(SimRobot(f"robot{k + 1}", s[0], s[1], yaw=math.atan2(g[1] - s[1], g[0] - s[0]),
                                    max_speed=args.max_speed, radius=radius), g)
                 for k, (s, g) in enumerate(WAREHOUSE_TASKS[:args.robots])]
    else:
        # 3 m apart where the map has room for it, closer on small maps
        free_m2 = float((~grid.inflated(radius)).sum()) * grid.resolution ** 2
        spacing = min(3.0, 0.5 * math.sqrt(free_m2 / (3 * args.robots)))
        tasks = random_tasks(grid, args.robots, seed=args.seed, radius=radius, max_speed=args.max_speed,
                             spacing=spacing, min_travel=min(0.25 * diag, 0.6 * reach), max_travel=reach,
                             wall_clearance=ControllerParams().rho0_static + 0.05,
                             avoid=avoid if len(avoid) else None, avoid_distance=1.2)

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
        env = dict(os.environ, LODESTAR_CONTROLLER="true")
        serve = stack.enter_context(child_process(
            lodestar_command("serve", "--host", "127.0.0.1", "--port", str(http_port), "--data-dir",
                             str(data_dir), "--listen", endpoint, "--no-access-log",
                             *(["--no-controller"] if args.mode else [])),
            stdout=serve_log, stderr=subprocess.STDOUT, env=env, stop_timeout_s=8.0))
        if args.mode:  # the controller then hosts the router
            stack.enter_context(child_process(
                lodestar_command("controller", "--listen", endpoint, "--rate", "20", "--mode", args.mode,
                                 "--data-dir", str(data_dir)),
                stdout=serve_log, stderr=subprocess.STDOUT))
        http = stack.enter_context(ServiceClient(base, timeout_s=60.0))
        try:
            # generous: on a fresh machine the first start compiles the numba kernels (cached after)
            http.wait_healthy(180.0, alive=lambda: serve.poll() is None)
        except ServiceUnavailableError:
            serve_log.flush()
            tail = log_path.read_text(errors="replace").strip().splitlines()[-10:]
            raise ServiceUnavailableError("the service did not start:\n  " + "\n  ".join(tail)) from None
        info = http.upload_map(grid)
        map_id = info["map_id"]
        # one plan first: warms the planner up (its first call compiles) and checks the map is usable
        first = tasks[0]
        http.plan(map_id, (first.robot.x, first.robot.y), first.goal, robot_radius=radius)
        _say(f"lodestar demo: map {map_path.name} ({grid.width} x {grid.height} cells at "
             f"{grid.resolution:g} m) is {map_id}; {len(tasks)} robots at {args.max_speed:g} m/s, "
             f"{len(lanes)} moving obstacles at {args.obstacle_speed:g} m/s, time limit {args.duration:g} s")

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
                "obstacles": [{"id": f"o{k + 1}", "radius": obstacle_radius, "speed": args.obstacle_speed,
                               "waypoints": [list(p) for p in lane], "loop": True}
                              for k, lane in enumerate(lanes)],
            }
            obst_proc = ctx.Process(target=run_obstacles_process, name="lodestar-demo-obstacles", kwargs=dict(
                conf_json={"mode": "client", "connect": [endpoint]}, scenario_doc=scenario_doc, t_go=t_go,
                go=go, stop=stop, duration=args.duration + 120.0, result_queue=obst_q, source="demo",
                rate_hz=20.0, ready=obst_ready))
            obst_proc.start()
            stack.callback(stop_child, obst_proc)
            stack.callback(stop.set)
            deadline = time.monotonic() + 60.0
            while not obst_ready.wait(0.1):
                if not obst_proc.is_alive() or time.monotonic() > deadline:
                    raise ServiceUnavailableError("the obstacle publisher did not start (see above)")
        session = stack.enter_context(zenoh.open(make_config("client", connect=[endpoint])))
        t_go.value = time.time()
        go.set()
        t0 = time.monotonic()
        result = run_fleet(session, tasks, grid=grid, map_id=map_id, duration=args.duration, rate_hz=50.0,
                           progress=lambda p: _say(format_progress(p)), progress_every_s=5.0,
                           wait_controller_s=120.0)
        wall = time.monotonic() - t0
        stop.set()
        obstacles_out = None
        if obst_proc is not None:
            with contextlib.suppress(Exception):
                obstacles_out = obst_q.get(timeout=10)
    print()
    print(format_table(result))
    summary = result.summary()
    _say(f"lodestar demo: {'OK' if result.ok else 'FAILED'}: {summary['reached']}/{len(tasks)} robots "
         f"arrived, {summary['collided']} collided, in {wall:.1f} s of wall time")
    if args.json:
        print(json.dumps(result.to_json()))
    if args.png:
        _picture(args.png, grid, result, tasks, obstacles_out, obstacle_radius, title=(
            f"lodestar demo: {result.summary()['reached']}/{len(tasks)} arrived, "
            f"{result.summary()['collided']} collided, {wall:.0f} s"))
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
        markers.append(Marker(t.goal, "goal", size=4.0))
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

