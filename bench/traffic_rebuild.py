"""How long a new traffic leader takes to rebuild the group's turns (`service.traffic_share`).

N robots with random goals on the bundled warehouse (routes planned with A* + pruning, radius 0.25 m,
planned with 0.35 m) are handed to a `service.coordination.NodeTraffic` as one worker's sync after a
membership change, as a new leader gets them; the figures are the rebuild's CPU time on the coordinator
thread (`NodeTraffic.last_rebuild["ms"]`: forget all turns, cut every route at its robot, register every
robot in rebuild order) and its wall time, the first rebuild apart (it also builds the map's passages),
then the median of ``--repeat`` more. The peer in the same run: one new goal's coordination CPU time
(`NodeTraffic.goal_ms`) times N, what registering the robots one goal at a time would cost.

    python -m bench.traffic_rebuild [--robots 100,500] [--repeat 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table

__all__ = ["main", "measure"]


def _routes(grid: Any, n: int, seed: int) -> list[Any]:
    from planning.guidance import plan_waypoints
    from service.traffic_share import route_msg

    free = np.argwhere(~grid.inflated(0.35))
    rng = np.random.default_rng(seed)
    out: list[Any] = []
    while len(out) < n:
        a, b = free[rng.integers(len(free), size=2)]
        s = grid.cells_to_world([[a[1], a[0]]])[0]
        g = grid.cells_to_world([[b[1], b[0]]])[0]
        wp = plan_waypoints(grid, s, g, robot_radius=0.35)
        if wp.ok:
            out.append(route_msg(f"r{len(out)}", "m", 1, wp.waypoints, 0.5, 0.25))
    return out


def measure(n: int, *, repeat: int = 3, seed: int = 0, timeout: float = 300.0) -> dict[str, Any]:
    """Rebuild figures for ``n`` robots (ms, wall time on the coordinator thread)."""
    from planning.maps import load_map
    from service.coordination import NodeTraffic
    from service.traffic_share import LeaderMsg

    grid = load_map("service/data/warehouse.yaml")
    routes = _routes(grid, n, seed)
    nt = NodeTraffic()
    nt.worker = nt.leader = "w0"
    nt._grids["m"] = grid
    nt.start()
    end = time.monotonic() + timeout
    got = []
    try:
        for _ in range(repeat + 1):
            k = nt.rebuilds
            nt._q.put(("members", frozenset(["w0"]), "w0"))
            nt._q.put(("lead", LeaderMsg("w0", "sync", routes=routes, members=["w0"]), None))
            while nt.rebuilds == k:
                if time.monotonic() > end:
                    raise TimeoutError(f"no rebuild of {n} robots within {timeout:g} s")
                time.sleep(0.01)
            got.append((float(nt.last_rebuild["ms"]), float(nt.last_rebuild["wall_ms"])))
        # the peer: each robot as a new goal, one at a time
        for rt in routes:
            nt._q.put(("lead", LeaderMsg("w0", "goal", routes=[rt]), None))
        while len(nt.goal_ms) < n:
            if time.monotonic() > end:
                raise TimeoutError("goals not coordinated in time")
            time.sleep(0.01)
        per_goal = statistics.median(list(nt.goal_ms)[-n:])
    finally:
        nt.close()
    return {"robots": n, "first_cpu_ms": round(got[0][0], 1),
            "rebuild_cpu_ms": round(statistics.median(g[0] for g in got[1:]), 1),
            "rebuild_wall_ms": round(statistics.median(g[1] for g in got[1:]), 1),
            "per_goal_cpu_ms": round(per_goal, 2), "goals_x_n_cpu_ms": round(per_goal * n, 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.traffic_rebuild", description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="100,500", help="comma-separated fleet sizes (default 100,500)")
    p.add_argument("--repeat", type=int, default=3, help="rebuilds measured after the first (default 3)")
    add_json_argument(p)
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.robots.split(",") if x]
    except ValueError:
        p.error(f"--robots: expected comma-separated integers, got {args.robots!r}")
    if not sizes or min(sizes) < 1 or args.repeat < 1:
        p.error("--robots needs sizes >= 1 and --repeat >= 1")
    rows = [measure(n, repeat=args.repeat) for n in sizes]
    table = format_table(rows, title="traffic leader rebuild (coordinator thread)")
    emit({"rows": rows}, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
