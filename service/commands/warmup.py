"""`lodestar warmup`: compile every numba kernel into numba's cache once (a container image's build step).

The kernels are compiled with ``cache=True``: the first process that runs one
writes it to numba's cache (``NUMBA_CACHE_DIR``, else ``__pycache__`` beside the
sources when writable), and later processes load it instead of compiling (the
cold start of ``lodestar serve`` was about 16 s of compilation). This command
runs the planner (A*, pruning, the controller's waypoint planner) and the
controller in every mode, for both kinematics, with the safety layer, other
robots and an obstacle track, so the signatures the service uses are all
compiled. The Dockerfile runs it as the runtime user with ``NUMBA_CACHE_DIR``
set, so the image starts warm (docs/operations.md).
"""

from __future__ import annotations

import argparse
import sys
import time

__all__ = ["register", "warm_up_all"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("warmup", help="compile the numba kernels into numba's cache (image build step)",
                       description="Run the planner and the controller in every mode once, so numba's "
                       "cache (NUMBA_CACHE_DIR) holds every kernel and later processes start without "
                       "compiling. Prints the time it took.")
    p.add_argument("--steps", type=int, default=30, metavar="N",
                   help="controller steps per mode (default 30)")
    p.set_defaults(func=_run)


def warm_up_all(steps: int = 30) -> dict[str, float]:
    """Run every kernel once; ``{stage: seconds}`` (compilation, or loading from the cache)."""
    import numpy as np

    from planning import astar
    from planning.controller import Controller, ControllerParams, Tracks
    from planning.grid import OccupancyGrid
    from planning.guidance import plan_waypoints
    from planning.prune import prune
    from planning.vocabulary import Kinematics, Mode
    from service.node_state import warm_up

    times: dict[str, float] = {}
    t = time.perf_counter()
    astar.warmup()
    warm_up()
    times["planner"] = time.perf_counter() - t
    occ = np.zeros((24, 40), bool)
    occ[0:14, 20] = True                       # a wall with a gap at the top
    grid = OccupancyGrid(occ, resolution=0.25)
    prune(grid, astar.plan(grid, (1, 1), (38, 2)).path)
    starts = {"a": (1.0, 1.0), "b": (1.0, 2.0), "c": (9.0, 1.5)}
    goals = {"a": (9.0, 1.0), "b": (9.0, 2.5), "c": (1.0, 1.5)}
    for mode in Mode:
        t = time.perf_counter()
        c = Controller(ControllerParams.from_dict(str(mode), safety=True), grid)
        poses = {}
        for k, (rid, s) in enumerate(starts.items()):
            kin = Kinematics.DIFF_DRIVE if k == 2 else Kinematics.HOLONOMIC
            c.set_robot(rid, radius=0.2, max_speed=0.5, kinematics=str(kin))
            c.set_path(rid, plan_waypoints(grid, s, goals[rid], robot_radius=0.2).waypoints)
            poses[rid] = np.array([s[0], s[1], 0.0, 0.0, 0.0])
        tracks = Tracks(np.array([[5.0, 4.0]]), np.array([[0.0, -0.3]]), np.array([0.3]), ["t1"])
        dt = 0.05
        for k in range(steps):
            out = c.step(k * dt, poses, tracks, dt)
            for n, rid in enumerate(out.ids):   # holonomic motion is enough to reach every stage
                v = out.cmd_xy[n]
                poses[rid][:2] += v * dt
                poses[rid][3:5] = v
        times[str(mode)] = time.perf_counter() - t
    t = time.perf_counter()
    _warm_traffic()
    times["traffic"] = time.perf_counter() - t
    return times


def _warm_traffic() -> None:
    """Fleet traffic's kernels on two rooms joined by a 0.9 m corridor: the rerouting search
    (`planning.traffic.routing`), the coordinator's route projection and passage labels, and the jam
    rule's progress along a route (`planning.traffic.jams.route_left`)."""
    import numpy as np

    from planning.grid import OccupancyGrid
    from planning.traffic.coordinator import Coordinator
    from planning.traffic.jams import route_left
    from planning.traffic.passages import passage_map
    from planning.traffic.routing import Router

    occ = np.zeros((60, 160), bool)             # 6 x 16 m at 0.1 m; corridor y 2.55-3.45 m, x 5-11 m
    occ[:, 50:110] = True
    occ[26:34, 50:110] = False
    occ[[0, -1], :] = True
    occ[:, [0, -1]] = True
    grid = OccupancyGrid(occ, resolution=0.1)
    pm = passage_map(grid, 0.25)
    router = Router(pm)
    router.route((2.0, 3.0), (14.0, 3.0), np.zeros(router.n_mouths + 1), 0.5)
    co = Coordinator(grid, 0.25)      # the coordinator's own kernels (route projection, passage labels)
    co.set_goal("a", [[2.0, 3.0], [14.0, 3.0]], t=0.0, max_speed=0.5)
    co.update(0.1, {"a": np.array([2.1, 3.0])})
    route_left(np.array([[2.0, 3.0], [14.0, 3.0]]), np.array([2.1, 3.0]))
    from planning.traffic._kernels import warm_kernels
    warm_kernels()      # the update's batch kernels (route projection, progress, mouth lanes, wait slots)


def _run(args: argparse.Namespace) -> int:
    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    t0 = time.perf_counter()
    times = warm_up_all(args.steps)
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in times.items())
    print(f"lodestar warmup: {time.perf_counter() - t0:.1f} s ({parts})", file=sys.stderr)
    return 0
