"""`lodestar bench peers`: lodestar's planner against pyastar2d, pathfinding and scipy Dijkstra.

One process, one run, interleaved: every round, each peer in turn plans all
queries of a map, and the order of the peers rotates from round to round, so
load on a shared machine hits all of them alike (``--interleave query``
alternates peers at every query instead, so each finds the caches cold).
Maps: the 20 hardest scenarios (largest optimal length) of maze512-1-0,
random512-10-0 and Berlin_0_256, and a seeded 1000 x 1000 map with 20% random
obstacles (random start/goal pairs in its largest component).

Peers
-----
lodestar
    `planning.plan` with default options on a map `planning.prepare`-d once
    (landmarks; its time is reported apart, like the JIT warm-up). The
    "unprepared" column is the same planner on a fresh, unprepared grid.
pyastar2d
    C++ A* (``allow_diagonal=True``, blocked cells weight inf). It solves an
    easier problem: by its source a diagonal move costs the target's weight
    (1, not sqrt 2), diagonal neighbours are added without looking at the
    orthogonal ones (corner cutting; the table counts the cuts in its paths),
    and its heuristic is Chebyshev. Its paths are measured with our metric
    against the optimum ("pyastar len/opt").
pathfinding
    Pure Python A*, configured to our exact rules:
    ``DiagonalMovement.only_when_no_obstacle`` (a diagonal needs both
    orthogonal neighbours free) and ``Grid.calc_cost``, which charges sqrt 2
    for diagonals; its default octile heuristic. Slow, so only the first
    ``--pathfinding-limit`` queries of each map, in the first round; its ratio
    compares lodestar's median on the same queries.
scipy
    `scipy.sparse.csgraph.dijkstra` from the start on a CSR grid graph with
    our move rules (graph built once per map, not timed), then the path from
    the predecessors.

The memory part (``--skip-memory`` to skip) plans corner to corner across
4000 x 4000 maps (empty; Berlin_0_256 scaled up, a city; 20% random, the
worst case: the search expands a fifth of the map) in a fresh subprocess each
and reports the peak resident memory (``VmHWM``: as ``ru_maxrss``, but not
inherited across exec). The JIT line reports the warm-up in this process
(numba's on-disk cache) and, unless ``--skip-jit``, a cold compile in a
subprocess with an empty cache directory.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._gridgraph import grid_graph
from bench._report import add_json_argument, add_png_argument, emit, format_table, progress, write_figure

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "movingai"
MOVINGAI_MAPS = ["maze512-1-0", "random512-10-0", "Berlin_0_256"]
SQRT2 = math.sqrt(2.0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lodestar bench peers", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA,
                   help="folder with the MovingAI .map/.scen files")
    p.add_argument("--queries", type=int, default=20, help="queries per map (the hardest scenarios)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds over all queries")
    p.add_argument("--interleave", choices=["block", "query"], default="block",
                   help="block: each round, each peer plans all queries of the map in a row, the peer order "
                   "rotating per round (a service serving a stream of requests); query: every query by "
                   "every peer in turn (each peer finds the caches cold)")
    p.add_argument("--pathfinding-limit", type=int, default=3, metavar="N",
                   help="queries per map given to the pure-Python pathfinding (first round only; 0: skip)")
    p.add_argument("--random-size", type=int, default=1000, help="side of the seeded random map [cells]")
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--maps", nargs="*", default=None,
                   help=f"subset of {MOVINGAI_MAPS + ['random1000']} (default: all)")
    p.add_argument("--skip-memory", action="store_true", help="skip the 4000 x 4000 memory measurement")
    p.add_argument("--memory-size", type=int, default=4000)
    p.add_argument("--skip-jit", action="store_true", help="skip the cold JIT compile measurement")
    p.add_argument("--memory-child", help=argparse.SUPPRESS)
    add_json_argument(p)
    add_png_argument(p, "median time per query against map size (cells), one curve per planner")
    return p


# -- problems ----------------------------------------------------------------


def random_map(size: int, seed: int, density: float = 0.2) -> np.ndarray:
    """Seeded (size, size) bool map, ``density`` of the cells blocked, built in row blocks."""
    rng = np.random.default_rng(seed)
    occ = np.empty((size, size), bool)
    for j in range(0, size, 256):
        occ[j:j + 256] = rng.random((min(256, size - j), size), dtype=np.float32) < density
    return occ


def random_pairs(occ: np.ndarray, n: int, seed: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """``n`` random (start, goal) cell pairs inside the largest connected component."""
    from scipy import ndimage

    labels, _ = ndimage.label(~occ)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    jj, ii = np.nonzero(labels == np.argmax(counts))
    rng = np.random.default_rng(seed + 1)
    picks = rng.integers(0, len(ii), (n, 2))
    return [((int(ii[a]), int(jj[a])), (int(ii[b]), int(jj[b]))) for a, b in picks]


def problems(args) -> list[dict]:
    from planning.maps import load_map
    from planning.movingai import hardest, load_scenarios

    wanted = args.maps or MOVINGAI_MAPS + ["random1000"]
    out = []
    for name in MOVINGAI_MAPS:
        if name in wanted:
            grid = load_map(args.data / f"{name}.map")
            top = hardest(load_scenarios(args.data / f"{name}.map.scen"), args.queries)
            out.append({"name": name, "occ": grid.occupied, "queries": [(s.start, s.goal) for s in top],
                        "optimal": [s.optimal for s in top]})
    if "random1000" in wanted:
        occ = random_map(args.random_size, args.seed)
        out.append({"name": f"random{args.random_size}-20%-seed{args.seed}", "occ": occ,
                    "queries": random_pairs(occ, args.queries, args.seed), "optimal": None})
    return out


# -- peers -------------------------------------------------------------------


def our_length(path) -> float:
    """Length of a cell path with our metric (1 straight, sqrt 2 diagonal)."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    d = np.abs(np.diff(p, axis=0))
    return float(np.where((d[:, 0] > 0) & (d[:, 1] > 0), SQRT2, d.max(axis=1)).sum())


def corner_cuts(occ: np.ndarray, path) -> int:
    """Diagonal steps of a cell path (i, j) that cut a blocked corner."""
    p = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    if len(p) < 2:
        return 0
    a, b = p[:-1], p[1:]
    diag = (a[:, 0] != b[:, 0]) & (a[:, 1] != b[:, 1])
    a, b = a[diag], b[diag]
    return int((occ[a[:, 1], b[:, 0]] | occ[b[:, 1], a[:, 0]]).sum())


class Peers:
    """Per-map state of every peer; each ``run_*`` plans one query and returns a cell path (i, j)."""

    def __init__(self, occ: np.ndarray, with_pathfinding: bool) -> None:
        import pyastar2d

        from planning import OccupancyGrid, prepare

        self.occ = occ
        self.grid = OccupancyGrid(occ)
        self.prepare_s = prepare(self.grid)
        from planning.astar import _prepared

        self.landmarks = _prepared(self.grid, 0.0, False).alt[0].shape[1]
        self.raw = OccupancyGrid(occ)
        self._pyastar = pyastar2d.astar_path
        self.weights = np.where(occ, np.inf, 1.0).astype(np.float32)
        t0 = time.perf_counter()
        self.graph = grid_graph(occ)
        self.graph_s = time.perf_counter() - t0
        self.pf_grid = None
        if with_pathfinding:
            from pathfinding.core.diagonal_movement import DiagonalMovement
            from pathfinding.core.grid import Grid
            from pathfinding.finder.a_star import AStarFinder

            self.pf_grid = Grid(matrix=(~occ).astype(np.int8))
            self.pf_finder = AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)

    def run_lodestar(self, s, t):
        from planning import plan

        r = plan(self.grid, s, t)
        return r.path if r.ok else None

    def run_unprepared(self, s, t):
        from planning import plan

        r = plan(self.raw, s, t)
        return r.path if r.ok else None

    def run_pyastar2d(self, s, t):
        p = self._pyastar(self.weights, (s[1], s[0]), (t[1], t[0]), allow_diagonal=True)
        return None if p is None else p[:, ::-1]

    def run_scipy(self, s, t):
        from scipy.sparse.csgraph import dijkstra

        W = self.occ.shape[1]
        src, dst = s[1] * W + s[0], t[1] * W + t[0]
        _, pred = dijkstra(self.graph, indices=src, return_predecessors=True)
        if pred[dst] < 0 and dst != src:
            return None
        nodes = [dst]
        while nodes[-1] != src:
            nodes.append(int(pred[nodes[-1]]))
        nodes.reverse()
        return [(n % W, n // W) for n in nodes]

    def run_pathfinding(self, s, t):
        g = self.pf_grid
        path, _ = self.pf_finder.find_path(g.node(*s), g.node(*t), g)
        return [(n.x, n.y) for n in path] or None


PEERS = ["lodestar", "unprepared", "pyastar2d", "scipy", "pathfinding"]


def bench_map(prob: dict, rounds: int, pf_limit: int, interleave: str = "block") -> dict:
    peers = Peers(prob["occ"], pf_limit > 0)
    queries = prob["queries"]
    times: dict[str, list[list[float]]] = {p: [[] for _ in queries] for p in PEERS}
    paths: dict[str, list] = {p: [None] * len(queries) for p in PEERS}
    k = 0

    def one(name: str, q: int, rnd: int) -> None:
        if name == "pathfinding" and (rnd > 0 or q >= pf_limit):
            return
        s, t = queries[q]
        run = getattr(peers, "run_" + name)
        t0 = time.perf_counter()
        path = run(s, t)
        times[name][q].append((time.perf_counter() - t0) * 1e3)
        if paths[name][q] is None:
            paths[name][q] = path

    for rnd in range(rounds):
        if interleave == "query":
            for q in range(len(queries)):
                for name in PEERS[k % len(PEERS):] + PEERS[: k % len(PEERS)]:
                    one(name, q, rnd)
                k += 1
        else:
            for name in PEERS[rnd % len(PEERS):] + PEERS[: rnd % len(PEERS)]:
                for q in range(len(queries)):
                    one(name, q, rnd)
    # the optimum: the scenario file, else scipy's exact Dijkstra
    optimal = prob["optimal"] or [our_length(p) for p in paths["scipy"]]
    exact = {}
    for name in ("lodestar", "unprepared", "scipy", "pathfinding"):
        lens = [(our_length(p), o) for p, o in zip(paths[name], optimal, strict=True) if p is not None]
        exact[name] = all(abs(a - b) <= 1e-6 for a, b in lens) if lens else None
    pya = [(our_length(p) / o if o > 0 else 1.0, corner_cuts(prob["occ"], p))
           for p, o in zip(paths["pyastar2d"], optimal, strict=True) if p is not None]

    def med(name, qs=None):
        vals = [v for q, ts in enumerate(times[name]) if qs is None or q in qs for v in ts]
        return float(np.median(vals)) if vals else None

    pf_qs = set(range(min(pf_limit, len(queries))))
    row = {
        "map": prob["name"], "queries": len(queries), "cells": int(np.asarray(prob["occ"]).size),
        "lodestar_ms": med("lodestar"), "unprepared_ms": med("unprepared"),
        "pyastar2d_ms": med("pyastar2d"), "scipy_ms": med("scipy"), "pathfinding_ms": med("pathfinding"),
        "lodestar_on_pf_queries_ms": med("lodestar", pf_qs),
        "prepare_s": peers.prepare_s, "scipy_graph_s": peers.graph_s,
        "landmarks": int(peers.landmarks),
        "exact": exact,
        "pyastar2d_len_over_opt_mean": float(np.mean([a for a, _ in pya])) if pya else None,
        "pyastar2d_corner_cuts_total": int(sum(c for _, c in pya)),
        "times_ms": times,
    }
    row["ratio_pyastar2d"] = row["lodestar_ms"] / row["pyastar2d_ms"]
    row["ratio_scipy"] = row["lodestar_ms"] / row["scipy_ms"]
    row["ratio_unprepared_pyastar2d"] = row["unprepared_ms"] / row["pyastar2d_ms"]
    if row["pathfinding_ms"]:
        row["ratio_pathfinding"] = row["lodestar_on_pf_queries_ms"] / row["pathfinding_ms"]
    return row


# -- memory and JIT (subprocesses) -------------------------------------------


def _rss_mb() -> float:
    """Peak resident memory of this process [MB]: VmHWM (Linux), else ru_maxrss.

    ru_maxrss survives execve, so a child started by a big parent would
    report the parent's peak; VmHWM belongs to the new address space.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory_child(path: str) -> int:
    """Runs in a fresh process: load the .npy map, plan across it, print peak RSS as JSON."""
    import planning

    planning.warmup()
    base = _rss_mb()
    meta = json.loads(Path(path + ".json").read_text())
    grid = planning.load_map(path)
    t0 = time.perf_counter()
    r = planning.plan(grid, tuple(meta["start"]), tuple(meta["goal"]))
    print(json.dumps({"baseline_mb": base, "peak_mb": _rss_mb(), "status": r.status, "length": r.length,
                      "components_mb": grid.components().nbytes / 2**20,
                      "expansions": r.expansions, "plan_s": time.perf_counter() - t0,
                      "cells": grid.width * grid.height}))
    return 0


def _far_pair(occ: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
    """Free cells of the largest component nearest the lower-left and the upper-right corners."""
    from scipy import ndimage

    labels, _ = ndimage.label(~occ)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    jj, ii = np.nonzero(labels == np.argmax(counts))
    a, b = np.argmin(ii + jj), np.argmax(ii + jj)
    return (int(ii[a]), int(jj[a])), (int(ii[b]), int(jj[b]))


def measure_memory(size: int, seed: int, data: Path) -> list[dict]:
    """Peak RSS of planning corner to corner on size x size maps: empty, a city, 20% random."""
    from planning.maps import load_map

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("empty", "Berlin_0_256 scaled up", "random 20%"):
            if kind == "empty":
                occ = np.zeros((size, size), bool)
            elif kind.startswith("Berlin"):
                small = load_map(data / "Berlin_0_256.map").occupied
                k = -(-size // small.shape[0])
                occ = np.ascontiguousarray(np.kron(small, np.ones((k, k), bool))[:size, :size])
            else:
                occ = random_map(size, seed)
            start, goal = _far_pair(occ)
            path = os.path.join(tmp, "map.npy")
            np.save(path, occ)
            Path(path + ".json").write_text(json.dumps({"start": start, "goal": goal}))
            del occ
            p = subprocess.run([sys.executable, "-m", "bench.astar_peers", "--memory-child", path],
                               capture_output=True, text=True, timeout=600,
                               cwd=Path(__file__).resolve().parents[1])
            if p.returncode != 0:
                out.append({"map": f"{size}x{size} {kind}", "error": p.stderr.strip().splitlines()[-1:]})
                continue
            res = json.loads(p.stdout.strip().splitlines()[-1])
            out.append({"map": f"{size}x{size} {kind}", "start": start, "goal": goal, **res})
    return out


def measure_cold_jit() -> dict:
    """Compile every kernel from scratch in a subprocess with an empty numba cache directory."""
    code = ("import time; t=time.perf_counter(); import planning; i=time.perf_counter()-t; "
            "w=planning.warmup(); print(i, w)")
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": tmp}
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
        cold = [float(v) for v in p.stdout.split()] if p.returncode == 0 else [math.nan, math.nan]
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
        warm = [float(v) for v in p.stdout.split()] if p.returncode == 0 else [math.nan, math.nan]
    return {"cold_compile_s": cold[1], "cached_load_s": warm[1], "import_s": warm[0]}


# -- main --------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.memory_child:
        return memory_child(args.memory_child)
    import planning

    warm_s = planning.warmup()
    rows = []
    probs = list(problems(args))
    with progress("maps", len(probs), args.json) as advance:
        for prob in probs:
            advance(0, description=f"map {prob['name']}")
            rows.append(bench_map(prob, args.rounds, args.pathfinding_limit, args.interleave))
            advance()
    jit = {"warmup_this_process_s": warm_s}
    if not args.skip_jit:
        jit.update(measure_cold_jit())
    memory = [] if args.skip_memory else measure_memory(args.memory_size, args.seed, args.data)

    def yes(v):
        return "-" if v is None else ("yes" if v else "NO")

    table_rows = [{
        "map": r["map"], "n": r["queries"],
        "lodestar ms": r["lodestar_ms"], "pyastar2d ms": r["pyastar2d_ms"],
        "lode/pyastar": r["ratio_pyastar2d"],
        "pathfinding ms": r["pathfinding_ms"], "lode/pf": r.get("ratio_pathfinding"),
        "scipy ms": r["scipy_ms"], "lode/scipy": r["ratio_scipy"],
        "unprepared ms": r["unprepared_ms"], "unprep/pyastar": r["ratio_unprepared_pyastar2d"],
        "prepare s": r["prepare_s"], "landmarks": r["landmarks"],
        "exact": yes(r["exact"]["lodestar"] and r["exact"]["unprepared"]),
        "pf/scipy exact": f"{yes(r['exact']['pathfinding'])}/{yes(r['exact']['scipy'])}",
        "pyastar len/opt": r["pyastar2d_len_over_opt_mean"], "pyastar cuts": r["pyastar2d_corner_cuts_total"],
    } for r in rows]
    table = format_table(table_rows, title=(
        f"Median ms per query, {args.rounds} interleaved rounds ({args.interleave}; pathfinding: first "
        f"{args.pathfinding_limit} "
        "queries, 1 round; lode/pf on those queries). Ratios are lodestar/peer (< 1: lodestar faster).\n"
        "lodestar = plan() on a prepare()d map (landmarks, 'prepare s' once per map); "
        "unprepared = plain JPS.\n"
        "pyastar2d solves an easier problem: diagonal cost 1, corner cutting allowed ('cuts' in its paths; "
        "'len/opt' = its paths under our metric / optimum)."))
    table += f"\n\nJIT: warm-up in this process {warm_s:.2f} s (numba cache)"
    if "cold_compile_s" in jit:
        table += ", cold compile {:.1f} s (empty cache), cached load {:.2f} s, import {:.2f} s".format(
            jit["cold_compile_s"], jit["cached_load_s"], jit["import_s"])
    if memory:
        table += "\n\n" + format_table([{
            "memory map": m["map"], "status": m.get("status", m.get("error")),
            "peak RSS MB": m.get("peak_mb"), "after imports MB": m.get("baseline_mb"),
            "of it labels MB": m.get("components_mb"),
            "plan s": m.get("plan_s"), "expansions": m.get("expansions"),
        } for m in memory], title="Peak resident memory planning corner to corner (fresh process, VmHWM)")
    emit({"benchmark": "peers", "rounds": args.rounds, "interleave": args.interleave, "maps": rows,
          "jit": jit, "memory": memory}, table, args.json)

    def figure() -> bytes:
        from service.plots import bench_figure

        series = {name: ([r["cells"] for r in rows if r.get(key) is not None],
                         [r[key] for r in rows if r.get(key) is not None])
                  for name, key in (("lodestar (prepared)", "lodestar_ms"),
                                    ("lodestar unprepared", "unprepared_ms"), ("pyastar2d", "pyastar2d_ms"),
                                    ("scipy Dijkstra", "scipy_ms"), ("pathfinding", "pathfinding_ms"))}
        return bench_figure("Median time per query against map size", series, xlabel="map size [cells]",
                            ylabel="ms per query", logx=True, logy=True)

    write_figure(args.png, figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
