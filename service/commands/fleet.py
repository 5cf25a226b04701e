"""`lodestar fleet`: N simulated robots in one process against a running controller node.

The robots are real Zenoh clients (`clients.sim_robot.SimFleet`); goals go
over Zenoh (``lodestar/goal/{robot}``); at the end a per-robot outcome table
(or ``--json``) is printed. Exit status 0 only if every robot reached its goal
without collision, 1 otherwise, 2 for bad arguments.

Goals are random in the free space of the map (``--goals random``, the
default) or read from a JSON file (see `clients.fleet.load_tasks`). For random
goals the map is fetched from the service (``--server`` and ``--map``) or read
from ``--map-file`` (uploaded to ``--server`` when one is given, so the
controller plans on the same cells).
"""

from __future__ import annotations

import argparse
import json
import sys

from clients.zenoh_config import add_zenoh_arguments

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fleet", help="run N simulated robots against a running service / controller",
                       description="Simulated robots over Zenoh: send goals, follow the controller's "
                       "commands, report per-robot outcomes. Exit 0 only if every robot reaches its goal "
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
    p.add_argument("--batched", action="store_true", help="batched poses on lodestar/poses/{fleet}")
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="time limit [s] (default 60)")
    p.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="robot rate [Hz] (default 50)")
    p.add_argument("--cmd-timeout", type=float, default=0.5, metavar="S",
                   help="a robot stops by itself after S seconds without commands (default 0.5)")
    p.add_argument("--max-speed", type=float, default=0.5, metavar="M_S",
                   help="robot speed limit [m/s] (default 0.5)")
    p.add_argument("--radius", type=float, default=0.2, metavar="M", help="robot radius (default 0.2)")
    p.add_argument("--kinematics", choices=["holonomic", "diff-drive"], default="holonomic")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts and goals")
    p.add_argument("--json", action="store_true", help="print the outcomes as one JSON object")
    add_zenoh_arguments(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import zenoh

    from clients.fleet import format_progress, format_table, load_tasks, random_tasks, run_fleet
    from clients.http import ServiceClient
    from clients.zenoh_config import config_from_args
    from planning.errors import InvalidRequest
    from planning.maps import load_map

    if args.robots is not None and args.robots < 1:
        raise InvalidRequest(f"--robots must be >= 1, got {args.robots}")
    if not args.duration > 0:
        raise InvalidRequest(f"--duration must be > 0 s, got {args.duration}")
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
    if args.goals == "random":
        if grid is None:
            raise InvalidRequest("random goals need the map: give --map-file, or --server with --map")
        from planning.controller import ControllerParams

        # off the walls by the static repulsion's range: inside it a robot settles short of its goal
        tasks = random_tasks(grid, args.robots or 4, seed=args.seed, radius=args.radius,
                             max_speed=args.max_speed, kinematics=args.kinematics,
                             wall_clearance=ControllerParams().rho0_static + 0.05)
    else:
        tasks = load_tasks(args.goals, limit=args.robots)

    def progress(p) -> None:
        print(format_progress(p), file=sys.stderr, flush=True)

    try:
        session = zenoh.open(config_from_args(args))
    except Exception as exc:  # zenoh.ZError: no router at the endpoint, bad config
        raise OSError(f"cannot open the Zenoh session: {exc}") from exc
    with session:
        result = run_fleet(session, tasks, grid=grid, map_id=map_id, duration=args.duration,
                           rate_hz=args.rate, cmd_timeout=args.cmd_timeout, batched=args.batched,
                           progress=progress, wait_controller_s=10.0)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(format_table(result))
    return 0 if result.ok else 1
