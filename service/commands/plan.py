"""``lodestar plan``: one A* plan and its pruning from the command line.

::

    lodestar plan MAP --start X,Y --goal X,Y [--frame cell|world] [--radius R]
                  [--allow-unknown] [--prune-method greedy|farthest|shortest]
                  [--timeout-ms MS] [--resolution M] [--origin X,Y] [--json] [--png OUT]

MAP is a map file (.yaml ROS map_server, .map MovingAI, .png/.pgm, .npy,
.json) or the name of a bundled map (``warehouse``). It prints the status,
raw and pruned length and turns, expansions and time; ``--json`` prints one
JSON object instead; ``--png`` draws the map with the raw and the pruned
path. Exit status: 0 on a plan, 1 when the planner answers with another
status (printed as one line, or in the JSON), 2 on bad input (one line on
stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from planning import InvalidRequest, OccupancyGrid, load_map, path_length, path_turns, plan, prune
from planning.errors import MapNotFound
from planning.grid import DEFAULT_MAX_CELLS
from planning.prune import PRUNE_METHODS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan", help="plan one path on a map and prune it",
        description="Plan a shortest 8-connected grid path (A*, no corner cutting) from START to GOAL "
        "and prune it by line of sight (the seed paper's section 3.2). Coordinates are cells I,J "
        "(--frame cell, the default) or world metres X,Y (--frame world); write negative values as "
        "--start=-1.5,2.",
        epilog="exit status: 0 path found; 1 planner status other than OK; 2 bad input")
    p.add_argument("map", metavar="MAP",
                   help="map file (.yaml, .map, .png, .pgm, .npy, .json) or a bundled map name (warehouse)")
    p.add_argument("--start", required=True, metavar="X,Y", help="start: cell I,J or world X,Y [m]")
    p.add_argument("--goal", required=True, metavar="X,Y", help="goal: cell I,J or world X,Y [m]")
    p.add_argument("--frame", choices=("cell", "world"), default="cell",
                   help="frame of --start/--goal and of the lengths printed (default: cell)")
    p.add_argument("--radius", type=float, default=0.0, metavar="R",
                   help="robot radius [m]; the map is inflated by it (default: 0)")
    p.add_argument("--allow-unknown", action="store_true", help="treat unknown cells as free")
    p.add_argument("--prune-method", choices=PRUNE_METHODS, default="greedy",
                   help="greedy: the paper's walk (default); farthest: jump to the farthest waypoint in "
                   "sight; shortest: the shortest sub-sequence of waypoints")
    p.add_argument("--timeout-ms", type=float, default=None, metavar="MS", help="planning budget [ms]")
    p.add_argument("--resolution", type=float, default=None, metavar="M",
                   help="cell size [m] (overrides the map's; MovingAI, .npy and bare images default to 1)")
    p.add_argument("--origin", default=None, metavar="X,Y",
                   help="world position [m] of the map's lower-left corner (overrides the map's)")
    p.add_argument("--max-cells", type=int, default=DEFAULT_MAX_CELLS, metavar="N",
                   help=f"refuse maps with more cells (default: {DEFAULT_MAX_CELLS})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")
    p.add_argument("--png", metavar="OUT", default=None, help="write a picture of the map and both paths")
    p.set_defaults(func=run)


def _pair(text: str, what: str, *, integer: bool) -> tuple[float, float]:
    parts = text.split(",")
    kind = "two integers I,J (frame cell)" if integer else "two numbers X,Y"
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise InvalidRequest(f"{what} must be {kind}, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)) or (integer and (x != int(x) or y != int(y))):
        raise InvalidRequest(f"{what} must be {kind}, got {text!r}")
    return (int(x), int(y)) if integer else (x, y)


def _resolve_map(name: str) -> Path:
    p = Path(name)
    if p.exists() or os.sep in name or "." in p.name:
        return p
    from service import data

    try:
        return data.path(name)
    except MapNotFound:
        return p  # let the loader say the file is missing


def run(args: argparse.Namespace) -> int:
    cell = args.frame == "cell"
    start = _pair(args.start, "--start", integer=cell)
    goal = _pair(args.goal, "--goal", integer=cell)
    if not (math.isfinite(args.radius) and args.radius >= 0):
        raise InvalidRequest(f"--radius must be a number >= 0 [m], got {args.radius}")
    overrides: dict = {}
    if args.resolution is not None:
        overrides["resolution"] = args.resolution
    if args.origin is not None:
        overrides["origin"] = _pair(args.origin, "--origin", integer=False)
    map_path = _resolve_map(args.map)
    grid = load_map(map_path, max_cells=args.max_cells, **overrides)

    # compile (or load from numba's cache) on a tiny map first, so that the time printed is the plan's own
    t0 = time.perf_counter()
    plan(OccupancyGrid(np.zeros((3, 3), bool)), (0, 0), (2, 2))
    warmup_ms = 1000.0 * (time.perf_counter() - t0)
    res = plan(grid, start, goal, args.frame, args.radius, allow_unknown=args.allow_unknown,
               timeout_ms=args.timeout_ms)
    scale = 1.0 if cell else grid.resolution
    unit = "cells" if cell else "m"
    out: dict = {
        "status": res.status,
        "map": {"path": str(map_path), "width": grid.width, "height": grid.height,
                "resolution": grid.resolution, "origin": list(grid.origin)},
        "start": list(start), "goal": list(goal), "frame": args.frame, "robot_radius": args.radius,
        "expansions": res.expansions, "planning_time_ms": res.time_ms, "warmup_ms": warmup_ms,
    }
    if not res.ok:
        out["detail"] = res.detail
        if args.json:
            print(json.dumps(out))
        else:
            print(f"lodestar plan: {res.status}: {res.detail}", file=sys.stderr)
        return 1

    pruned = prune(grid, res.path, args.radius, allow_unknown=args.allow_unknown, method=args.prune_method)
    raw_len, pruned_len = res.length, path_length(pruned, scale)
    raw_turns, pruned_turns = path_turns(res.path), path_turns(pruned)
    out.update({
        "prune_method": args.prune_method,
        "length": raw_len, "pruned_length": pruned_len,
        "turns": raw_turns, "pruned_turns": pruned_turns,
        "path": [list(c) for c in res.path], "pruned_path": [list(c) for c in pruned],
        "pruned_path_world": grid.cells_to_world(pruned).round(6).tolist(),
    })
    if args.png:
        from service.render import Polyline, render_map

        png = render_map(
            grid, frame="cell", inflate=args.radius, allow_unknown=args.allow_unknown,
            paths=[Polyline(res.path, (31, 119, 180), 1.5, "raw A*"),
                   Polyline(pruned, (214, 39, 40), 3.0, f"pruned ({args.prune_method})", dots=True)],
            points=[res.path[0], res.path[-1]],
            title=f"{map_path.name}: {raw_len:.2f} -> {pruned_len:.2f} {unit}, "
                  f"{raw_turns} -> {pruned_turns} turns")
        Path(args.png).write_bytes(png)
        out["png"] = args.png
    if args.json:
        print(json.dumps(out))
        return 0

    def pct(a: float, b: float) -> str:
        return f"{100.0 * (b - a) / a:+.1f} %" if a > 0 else "-"

    print(f"status      {res.status}")
    print(f"map         {map_path} ({grid.width} x {grid.height} cells, {grid.resolution:g} m/cell)")
    print(f"start goal  {res.path[0]} -> {res.path[-1]} (cells)")
    print(f"raw         length {raw_len:.3f} {unit}, {len(res.path)} waypoints, {raw_turns} turns")
    print(f"pruned      length {pruned_len:.3f} {unit} ({pct(raw_len, pruned_len)}), {len(pruned)} "
          f"waypoints, {pruned_turns} turns ({pct(raw_turns, pruned_turns)}) [{args.prune_method}]")
    print(f"expansions  {res.expansions}")
    print(f"time        {res.time_ms:.2f} ms (one-off JIT warm-up {warmup_ms:.0f} ms)")
    if args.png:
        print(f"picture     {args.png}")
    return 0
