"""Time of one controller step for N robots x M tracks on a 1000 x 1000 map (`lodestar bench controller`).

Times `planning.controller.Controller.step` (what the Zenoh node calls every
tick: gather, the pure step, scatter; other robots count as moving obstacles,
so each robot meets M + N - 1 obstacles) in the ``elliptic`` mode with the
safety layer on (`planning.safety`, the default), against peers measured in
the same run: the same step with the layer off (``off_*`` columns; the
layer's cost is the difference), and the same step without culling (every robot
against every obstacle, dense numpy; only where N x (M + N) <= 3 million pairs)
and the classic ``apf`` mode (fixed rho0, no escape: the cheapest law). The
``predictive`` mode is timed too: in these random worlds most robots have a
time-to-collision threat every tick, its worst case.

Times are thread CPU time (``time.thread_time``: what one core spends,
unaffected by other processes on a shared machine) and wall time; the
ratios compare CPU times.

Set-up (untimed): a 1000 x 1000 grid at 0.1 m (100 m x 100 m) with 5 % of the
cells blocked in random rectangles, its distance field computed once; robots at
random free cells with straight two-waypoint paths, moving at up to 0.5 m/s;
tracks at random positions with velocities up to 1 m/s. Seeded: every run
measures the same worlds.

    lodestar bench controller [--n 10,100,1000,5000] [--m 0,100,500] [--reps R] [--json [PATH]]

``--tick`` times instead one worker's whole tick in process (`bench.tick_cost`: the node's own ``_tick``, no
Zenoh, the scale bench's lattice, another worker's robots as peers): thread CPU per tick and per sub-tick
(``--subticks``), split by phase and by the step's stages, the line fixed + per robot over ``--robots``, and
the sha256 of the commands' bytes and of 200 `Controller.step` outputs (a change meant to be bit-identical
keeps both; run with ``PYTHONHASHSEED=0``: robots' keys are Python hashes):

    lodestar bench controller --tick [--robots 50,500] [--subticks 1,4] [--peers same|N] [--periods 60]
                                     [--digest-robots 90,500] [--json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench._report import add_json_argument, add_png_argument, emit, format_table, progress, write_figure
from planning.controller import Controller, ControllerParams, Tracks
from planning.grid import OccupancyGrid
from service.plots import bench_figure

DENSE_LIMIT = 3_000_000


def make_grid(rng: np.random.Generator, size: int = 1000, resolution: float = 0.1) -> OccupancyGrid:
    occ = np.zeros((size, size), bool)
    while occ.mean() < 0.05:
        i, j = rng.integers(0, size, 2)
        w, h = rng.integers(5, 40, 2)
        occ[j:j + h, i:i + w] = True
    return OccupancyGrid(occ, resolution=resolution)


def make_world(grid: OccupancyGrid, n: int, m: int, rng: np.random.Generator):
    free = np.argwhere(~grid.inflated(0.3))
    pick = free[rng.choice(len(free), size=2 * n, replace=len(free) < 2 * n)]
    pts = grid.cells_to_world(pick[:, ::-1])
    start, goal = pts[:n], pts[n:]
    heading = rng.uniform(-np.pi, np.pi, n)
    speed = rng.uniform(0, 0.5, n)
    poses = {f"r{k}": np.array([start[k, 0], start[k, 1], heading[k], speed[k] * np.cos(heading[k]),
                                speed[k] * np.sin(heading[k])]) for k in range(n)}
    size = grid.width * grid.resolution
    ang = rng.uniform(-np.pi, np.pi, m)
    tv = rng.uniform(0, 1.0, m)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    tracks = Tracks(rng.uniform(0, size, (m, 2)), tv, rng.uniform(0.2, 0.3, m), [f"t{k}" for k in range(m)])
    return start, goal, poses, tracks


def time_step(grid, mode: str, cull: bool | None, start, goal, poses, tracks, reps: int,
              safety: bool = True) -> tuple[list[float], list[float]]:
    c = Controller(ControllerParams(mode=mode, safety=safety), grid, cull=cull)
    for k in range(len(start)):
        c.set_robot(f"r{k}", radius=0.2, max_speed=0.5)
        c.set_path(f"r{k}", np.array([start[k], goal[k]]))
    c.step(0.0, poses, tracks, 0.05)  # warm-up: caches, first allocation
    wall, cpu = [], []
    for r in range(reps):
        c0, t0 = time.thread_time(), time.perf_counter()
        c.step(0.05 * (r + 1), poses, tracks, 0.05)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def tick_main(args: argparse.Namespace) -> int:
    """``--tick``: one worker's tick in process (`bench.tick_cost`)."""
    import os

    from bench.tick_cost import PHASES, fixed_and_per_robot, run_tick, step_digest

    robots = [int(x) for x in args.robots.split(",") if x]
    ks = [int(x) for x in args.subticks.split(",") if x]
    rows = []
    with progress("tick cells", len(robots) * len(ks), args.json) as advance:
        for k in ks:
            for n in robots:
                advance(0, description=f"{n} robots, K = {k}")
                peers = n if args.peers == "same" else int(args.peers)
                rows.append(run_tick(n, k, periods=args.periods, peers=peers, seed=args.seed))
                advance()
    digests = [step_digest(int(n)) for n in args.digest_robots.split(",") if n and int(n) > 0]
    phases = [f"{name}_ms" for name in PHASES]
    stages = sorted({c for r in rows for c in r if c.startswith("stage_")}, key=list(rows[0]).index)
    cols = ["robots", "peers", "subticks", "ticks", "cpu_tick_p50_ms", "cpu_period_ms",
            *phases, "gather_scatter_ms", "pure_step_ms", *stages, "digest"]
    table = format_table([{**r, "digest": r["digest"][:16]} for r in rows], cols,
                         title="One worker's _tick in process (thread CPU per tick [ms]; phases and the "
                         "step's "
                         "stages: mean per tick)")
    fits = fixed_and_per_robot(rows)
    fit_cols = ["subticks", "cpu_tick_p50_fixed_ms", "cpu_tick_p50_per_robot_us",
                *[f"{name}_fixed_ms" for name in (*PHASES, "gather_scatter")]]
    if fits:
        table += "\n\n" + format_table(fits, fit_cols, title="CPU per tick = fixed + per robot x robots "
                                         "(least squares over the robot counts)")
    table += "\n\n" + "\n".join(f"Controller.step x {d['steps']} at {d['robots']} robots: sha256 "
                                 f"{d['step_digest']} (step CPU p50 {d['step_cpu_p50_ms']:.2f} ms)"
                                 for d in digests)
    if os.environ.get("PYTHONHASHSEED") != "0":
        table += "\n(PYTHONHASHSEED is not 0: the commands' digests differ from run to run)"
    emit({"benchmark": "controller-tick", "rows": rows, "fits": fits, "step_digests": digests}, table,
         args.json)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lodestar bench controller", description=__doc__.split("\n\n")[0])
    ap.add_argument("--tick", action="store_true",
                    help="time one worker's whole tick in process instead (bench.tick_cost)")
    ap.add_argument("--robots", default="50,500", help="--tick: the worker's robot counts, comma-separated")
    ap.add_argument("--subticks", default="1,4", help="--tick: sub-ticks per control period, comma-separated")
    ap.add_argument("--peers", default="same",
                    help="--tick: another worker's robots among them ('same': as many as the worker's)")
    ap.add_argument("--periods", type=int, default=60, help="--tick: measured control periods per cell")
    ap.add_argument("--digest-robots", default="90,500",
                    help="--tick: robot counts of the Controller.step digests (200 steps each; 0: none)")
    ap.add_argument("--n", default="10,100,1000,5000", help="robot counts, comma-separated")
    ap.add_argument("--m", default="0,100,500", help="track counts, comma-separated")
    ap.add_argument("--reps", type=int, default=0, help="timed steps per cell (default: adaptive, 5-200)")
    ap.add_argument("--seed", type=int, default=1)
    add_json_argument(ap)
    add_png_argument(ap, "the step time against the number of robots, one curve per track count")
    args = ap.parse_args(argv)
    if args.tick:
        try:
            robots = [int(x) for x in args.robots.split(",") if x]
            ks = [int(x) for x in args.subticks.split(",") if x]
            peers = None if args.peers == "same" else int(args.peers)
        except ValueError:
            ap.error("--robots, --subticks and --peers take integers (--peers also 'same')")
        if not robots or min(robots) < 1 or not ks or min(ks) < 1 or max(ks) > 8 or (peers or 0) < 0 \
                or args.periods < 1:
            ap.error("--robots must be >= 1, --subticks in 1..8, --peers >= 0, --periods >= 1")
        return tick_main(args)
    ns = [int(x) for x in args.n.split(",") if x]
    ms = [int(x) for x in args.m.split(",") if x]
    rng = np.random.default_rng(args.seed)
    grid = make_grid(rng)
    rows = []
    with progress("controller cells", len(ns) * len(ms), args.json) as advance:
        for n, m in ((n, m) for n in ns for m in ms):
            advance(0, description=f"{n} robots x {m} tracks")
            world = make_world(grid, n, m, np.random.default_rng(args.seed + 1000 * n + m))
            probe, _ = time_step(grid, "elliptic", None, *world, 2)
            reps = args.reps or int(np.clip(2000.0 / max(np.median(probe), 1e-3), 5, 200))
            wall, cpu = time_step(grid, "elliptic", None, *world, reps)
            _, off = time_step(grid, "elliptic", None, *world, reps, safety=False)
            _, classic = time_step(grid, "apf", None, *world, reps)
            _, pred = time_step(grid, "predictive", None, *world, max(3, reps // 10))
            dense = None
            if n * (m + n) <= DENSE_LIMIT:
                _, dense = time_step(grid, "elliptic", False, *world, max(3, reps // 4))
            med = float(np.median(cpu))
            row = {"robots": n, "tracks": m, "reps": reps, "cpu_median_ms": med,
                   "cpu_p99_ms": float(np.percentile(cpu, 99)), "wall_median_ms": float(np.median(wall)),
                   "wall_p99_ms": float(np.percentile(wall, 99)),
                   "off_cpu_median_ms": float(np.median(off)),
                   "off_cpu_p99_ms": float(np.percentile(off, 99)),
                   "dense_cpu_ms": float(np.median(dense)) if dense else None,
                   "dense_ratio": float(np.median(dense)) / med if dense else None,
                   "apf_cpu_ms": float(np.median(classic)), "apf_ratio": float(np.median(classic)) / med,
                   "predictive_cpu_ms": float(np.median(pred))}
            rows.append(row)
            advance()
    cols = ["robots", "tracks", "reps", "cpu_median_ms", "cpu_p99_ms", "wall_median_ms", "wall_p99_ms",
            "off_cpu_median_ms", "off_cpu_p99_ms",
            "dense_cpu_ms", "dense_ratio", "apf_cpu_ms", "apf_ratio", "predictive_cpu_ms"]
    table = format_table(rows, cols, title="Controller.step (elliptic, safety layer on, grid-hash culling), "
                         "1000 x 1000 map; off_*: layer off; ratio = peer / ours (dense: no culling; "
                         "apf: classic mode); cpu = thread CPU time")
    emit({"benchmark": "controller", "map": "1000x1000 @ 0.1 m, 5% blocked", "rows": rows}, table, args.json)

    def curve(m: int, key: str) -> tuple[list, list]:
        return [r["robots"] for r in rows if r["tracks"] == m], [r[key] for r in rows if r["tracks"] == m]

    series = {f"{m} tracks": curve(m, "cpu_median_ms") for m in ms}
    series.update({f"{m} tracks, classic apf (peer)": curve(m, "apf_cpu_ms") for m in ms})
    title = "Controller.step CPU time (elliptic, safety layer on), median"
    write_figure(args.png, lambda: bench_figure(title, series, xlabel="robots", ylabel="ms per step",
                                                logx=True, logy=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
