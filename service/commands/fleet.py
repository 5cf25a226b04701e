"""`lodestar fleet`: N simulated robots in one process against a running controller node.

The robots are real Zenoh clients (`clients.sim_robot.SimFleet`); goals go
over Zenoh (``lodestar/goal/{robot}``); each robot follows only the commands of
the live controller worker that owns it (`clients.command_filter`); at the end
a per-robot outcome table (or ``--json``: per robot ``first_command_s``,
``max_cmd_gap_s`` after the first command, the ``workers`` that commanded it and
``max_dual_commands``/``max_dual_command_s``, the longest stretch in which two
workers did so in consecutive ticks) is printed. Exit status 0 only if every robot finished its
tasks without collision, 1 otherwise, 2 for bad arguments.

Goals are random in the free space of the map (``--goals random``, the
default) or read from a JSON file (see `clients.fleet_tasks.load_tasks`).
With ``--tasks lifelong`` a robot that arrives gets a new random goal until
``--duration`` is up, then finishes the one it has (within ``--finish``
seconds more); the summary reports tasks done per minute and per robot.
Arrival counts only from a status carrying the goal_id the fleet sent, with
the robot within ``--arrive-tolerance`` of its own goal.

For random goals the map is fetched from the service (``--server`` and ``--map``) or read
from ``--map-file`` (uploaded to ``--server`` when one is given, so the
controller plans on the same cells).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from clients.zenoh_config import add_zenoh_arguments

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fleet", help="run N simulated robots against a running service / controller",
                       description="Simulated robots over Zenoh: send goals, follow the controller's "
                       "commands, report per-robot outcomes. Exit 0 only if every robot finishes its tasks "
                       "without collision.")
    p.add_argument("--robots", type=int, default=None, metavar="N",
                   help="number of robots (default 4; with a goals file: the file's robots, or its first N)")
    p.add_argument("--map", default=None, metavar="MAP_ID",
                   help="stored map to plan on (sent with every goal)")
    p.add_argument("--map-file", default=None, metavar="FILE",
                   help="map file for random goals and collision checks (uploaded to --server if given)")
    p.add_argument("--server", default=None, metavar="URL", help="HTTP service, e.g. http://127.0.0.1:8000")
    p.add_argument("--goals", default="random", metavar="random|FILE",
                   help="random goals or a JSON goals file")
    p.add_argument("--tasks", choices=["once", "lifelong"], default="once",
                   help="once: each robot its one goal (default); lifelong: a new random goal at each "
                   "arrival until --duration is up (needs the map)")
    p.add_argument("--finish", type=float, default=30.0, metavar="S",
                   help="lifelong: time to finish the current tasks after --duration [s] (default 30)")
    p.add_argument("--arrive-tolerance", type=float, default=0.3, metavar="M",
                   help="a 'reached' status counts only within this distance of the goal [m] (default 0.3)")
    p.add_argument("--batched", action="store_true",
                   help="batched poses: one batch per owning controller worker on "
                   "lodestar/poses/{fleet}/{worker} (docs/sharding.md, batched fleets), batched commands "
                   "back")
    p.add_argument("--shared-batch", action="store_true",
                   help="with --batched: one batch for all workers on lodestar/poses/{fleet} (controllers "
                   "older than per-owner batches)")
    p.add_argument("--fleet-id", default=None, metavar="F",
                   help="the batched fleet's id (default random; lodestar secure init --fleet F=... "
                   "names it)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="time limit [s]; lifelong: time during which robots get new goals (default 60)")
    p.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="robot rate [Hz] (default 50)")
    p.add_argument("--cmd-timeout", type=float, default=0.5, metavar="S",
                   help="a robot stops by itself after S seconds without commands (default 0.5)")
    p.add_argument("--max-speed", type=float, default=0.5, metavar="M_S",
                   help="robot speed limit [m/s] (default 0.5)")
    p.add_argument("--radius", type=float, default=0.2, metavar="M", help="robot radius (default 0.2)")
    p.add_argument("--kinematics", choices=["holonomic", "diff-drive"], default="holonomic")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts and goals")
    p.add_argument("--json", action="store_true", help="print the outcomes as one JSON object")
    p.add_argument("--workers-group", default="", metavar="G",
                   help="the controller workers' group: each robot follows only the live worker of G that "
                   "owns it (rendezvous hashing, clients/ownership.py; default: the one default group)")
    p.add_argument("--record", metavar="FILE.mcap", help="record the run's Zenoh topics as MCAP for Foxglove "
                   "(docs/foxglove-and-ros2.md)")
    add_zenoh_arguments(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import zenoh

    from clients.fleet import format_progress, format_table, run_fleet
    from clients.fleet_tasks import GoalSampler, load_tasks, random_tasks
    from clients.http import ServiceClient
    from clients.zenoh_config import config_from_args
    from planning.errors import InvalidRequest
    from planning.maps import load_map

    if args.workers_group:
        from clients.protocol import check_id

        check_id(args.workers_group, "workers group")
    if args.robots is not None and args.robots < 1:
        raise InvalidRequest(f"--robots must be >= 1, got {args.robots}")
    if not args.duration > 0:
        raise InvalidRequest(f"--duration must be > 0 s, got {args.duration}")
    if not args.finish >= 0:
        raise InvalidRequest(f"--finish must be >= 0 s, got {args.finish}")
    if not args.arrive_tolerance > 0:
        raise InvalidRequest(f"--arrive-tolerance must be > 0 m, got {args.arrive_tolerance}")
    grid = None
    map_id = args.map
    if args.map_file:
        grid = load_map(args.map_file)
    if args.server:
        with ServiceClient(args.server) as http:
            if grid is not None:
                uploaded = http.upload_map(grid)["map_id"]
                if map_id is not None and map_id != uploaded:
                    raise InvalidRequest(f"--map {map_id} is not the map in --map-file (id {uploaded})")
                map_id = uploaded
            elif map_id is not None:
                grid = http.get_grid(map_id)
    from planning.controller import ControllerParams

    # off the walls by the static repulsion's range: inside it a robot settles short of its goal
    wall_clearance = ControllerParams().rho0_static + 0.05
    if (args.goals == "random" or args.tasks == "lifelong") and grid is None:
        what = "random goals" if args.goals == "random" else "lifelong tasks"
        raise InvalidRequest(f"{what} need the map: give --map-file, or --server with --map")
    if args.goals == "random":
        tasks = random_tasks(grid, args.robots or 4, seed=args.seed, radius=args.radius,
                             max_speed=args.max_speed, kinematics=args.kinematics,
                             wall_clearance=wall_clearance)
    else:
        tasks = load_tasks(args.goals, limit=args.robots)
    sampler = None
    if args.tasks == "lifelong":
        diag = math.hypot(grid.width * grid.resolution, grid.height * grid.resolution)
        sampler = GoalSampler(grid, radius=max(t.robot.radius for t in tasks), wall_clearance=wall_clearance,
                              spacing=5.0 * max(t.robot.radius for t in tasks), min_travel=diag / 4.0,
                              seed=args.seed + 1)

    from clients.recording.live import live_recording
    from service.progress import interactive, timed_progress

    if args.record and not Path(args.record).resolve().parent.is_dir():
        raise InvalidRequest(f"--record: directory {str(Path(args.record).parent)!r} does not exist")
    try:
        session = zenoh.open(config_from_args(args))
    except Exception as exc:  # zenoh.ZError: no router at the endpoint, bad config
        raise OSError(f"cannot open the Zenoh session: {exc}") from exc
    total = args.duration + (args.finish if args.tasks == "lifelong" else 0.0)
    with session, timed_progress("fleet", total, enabled=interactive(args.json)) as bar, \
            live_recording(session, record=args.record, grid=grid, default_radius=args.radius):
        def progress(p) -> None:
            bar(p.elapsed_s, format_progress(p).split("] ", 1)[-1])

        result = run_fleet(session, tasks, grid=grid, map_id=map_id, duration=args.duration,
                           rate_hz=args.rate, cmd_timeout=args.cmd_timeout, batched=args.batched,
                           fleet_id=args.fleet_id,
                           progress=progress, wait_controller_s=10.0, task_mode=args.tasks,
                           goal_sampler=sampler, finish_s=args.finish, arrive_tolerance=args.arrive_tolerance,
                           worker_group=args.workers_group, shared_batch=args.shared_batch)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(format_table(result))
    return 0 if result.ok else 1
