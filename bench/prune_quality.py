"""`lodestar bench prune [--json [PATH]]`: raw A* paths against pruned ones (the paper's Tables 1 and 2).

For every map (the MovingAI maps of tests/data/movingai, scenarios sampled
with a seed, and seeded random maps like the paper's: 20x20 to 60x60 cells,
20-30 % blocked), it plans each query with `planning.plan`, prunes the path
with every `planning.prune` method and reports, per map and method, the mean
length reduction (%) and turn reduction (%) against the raw A* path, next to
the paper's figures (5.4 % shorter, 33.3 % fewer turns on average). Where the
map is small enough (components up to ``--anyangle-max-cells`` free cells),
it also reports the mean ratio pruned / any-angle optimal length, the optimum
computed exactly by `planning.anyangle.anyangle_path` on the same geometry
(cell-centre vertices, the same line-of-sight rule).

Turn reductions average over the queries whose raw path has at least one turn.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench._report import add_json_argument, emit, format_table
from planning import OccupancyGrid, anyangle_path, load_map, path_length, path_turns, plan, prune
from planning.movingai import load_scenarios
from planning.prune import PRUNE_METHODS

#: The seed paper's averages over its experiments (Tables 1 and 2).
PAPER = {"length_reduction_pct": 5.4, "turn_reduction_pct": 33.3}

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "movingai"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lodestar bench prune", description=__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="*", default=None, metavar="MAP",
                   help=f"MovingAI .map files with their .scen (default: every map in {DATA})")
    p.add_argument("--per-map", type=int, default=50, metavar="N", help="scenarios sampled per MovingAI map")
    p.add_argument("--random-maps", type=int, default=12, metavar="K", help="number of seeded random maps")
    p.add_argument("--per-random-map", type=int, default=20, metavar="N", help="queries per random map")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling and of the random maps")
    p.add_argument("--methods", default=",".join(PRUNE_METHODS),
                   help=f"comma-separated prune methods (default: {','.join(PRUNE_METHODS)})")
    p.add_argument("--anyangle-max-cells", type=int, default=6000, metavar="N",
                   help="compute the any-angle optimum on maps whose free component has at most N cells")
    add_json_argument(p)
    return p


def random_map(rng: np.random.Generator) -> tuple[OccupancyGrid, float]:
    """A paper-like random map: side 20..60 cells, 20-30 % of the cells blocked."""
    side = int(rng.integers(20, 61))
    density = float(rng.uniform(0.20, 0.30))
    return OccupancyGrid(rng.random((side, side)) < density), density


def random_queries(grid: OccupancyGrid, n: int, rng: np.random.Generator) -> list[tuple]:
    """n start/goal pairs in the largest component, at least half the map's side apart."""
    labels = grid.components()
    big = int(np.bincount(labels.ravel())[1:].argmax()) + 1
    jj, ii = np.nonzero(labels == big)
    out: list[tuple] = []
    for _ in range(100 * n):
        if len(out) == n:
            break
        a, b = rng.choice(len(ii), 2, replace=False)
        if np.hypot(ii[a] - ii[b], jj[a] - jj[b]) >= grid.width / 2:
            out.append(((int(ii[a]), int(jj[a])), (int(ii[b]), int(jj[b]))))
    return out


def measure(name: str, grid: OccupancyGrid, queries: list[tuple], methods: list[str],
            anyangle_max: int, optimal: list[float] | None = None) -> list[dict]:
    """One row per method: reductions, turns, any-angle ratio, prune time, A* check."""
    free = int(np.bincount(grid.components().ravel())[1:].max())
    with_anyangle = free <= anyangle_max
    acc = {m: {"len_red": [], "turn_red": [], "ratio": [], "turns": [], "raw_turns": [], "ms": []}
           for m in methods}
    mismatches = 0
    aa_ms = []
    for k, (s, t) in enumerate(queries):
        res = plan(grid, s, t)
        if not res.ok:
            mismatches += 1
            continue
        if optimal is not None and abs(res.length - optimal[k]) > 1e-6:
            mismatches += 1
        raw_turns = path_turns(res.path)
        best = None
        if with_anyangle:
            t0 = time.perf_counter()
            best = anyangle_path(grid, s, t, max_vertices=anyangle_max).length
            aa_ms.append(1e3 * (time.perf_counter() - t0))
        for m in methods:
            t0 = time.perf_counter()
            p = prune(grid, res.path, method=m)
            a = acc[m]
            a["ms"].append(1e3 * (time.perf_counter() - t0))
            length, turns = path_length(p), path_turns(p)
            if res.length > 0:
                a["len_red"].append(100.0 * (res.length - length) / res.length)
            if raw_turns > 0:
                a["turn_red"].append(100.0 * (raw_turns - turns) / raw_turns)
            a["turns"].append(turns)
            a["raw_turns"].append(raw_turns)
            if best is not None and best > 0:
                a["ratio"].append(length / best)
    rows = []
    for m in methods:
        a = acc[m]
        rows.append({
            "map": name, "cells": f"{grid.width}x{grid.height}", "queries": len(a["ms"]), "method": m,
            "length_reduction_pct": float(np.mean(a["len_red"])) if a["len_red"] else None,
            "raw_turns": float(np.mean(a["raw_turns"])) if a["raw_turns"] else None,
            "pruned_turns": float(np.mean(a["turns"])) if a["turns"] else None,
            "turn_reduction_pct": float(np.mean(a["turn_red"])) if a["turn_red"] else None,
            "ratio_to_anyangle": float(np.mean(a["ratio"])) if a["ratio"] else None,
            "max_ratio_to_anyangle": float(np.max(a["ratio"])) if a["ratio"] else None,
            "prune_ms": float(np.median(a["ms"])) if a["ms"] else None,
            "anyangle_ms": float(np.median(aa_ms)) if aa_ms else None,
            "astar_mismatches": mismatches,
        })
    return rows


def _mean(rows: list[dict], key: str) -> float | None:
    vals = [r[key] for r in rows if r[key] is not None]
    return float(np.mean(vals)) if vals else None


def run(*, maps: list[str] | None = None, per_map: int = 50, random_maps: int = 12, per_random_map: int = 20,
        seed: int = 0, methods: list[str] | None = None, anyangle_max: int = 6000) -> dict:
    """Run the benchmark and return its JSON-ready result."""
    methods = methods or list(PRUNE_METHODS)
    unknown = set(methods) - set(PRUNE_METHODS)
    if unknown:
        raise ValueError(f"unknown prune method {sorted(unknown)[0]!r} (expected {', '.join(PRUNE_METHODS)})")
    rng = np.random.default_rng(seed)
    map_paths = maps if maps is not None else sorted(str(p) for p in DATA.glob("*.map"))
    plan(OccupancyGrid(np.zeros((3, 3), bool)), (0, 0), (2, 2))  # compile outside the timings
    rows: list[dict] = []
    t0 = time.perf_counter()
    for mp in map_paths:
        grid = load_map(mp)
        scen = [s for s in load_scenarios(mp + ".scen") if s.optimal > 0]
        pick = sorted(rng.choice(len(scen), min(per_map, len(scen)), replace=False).tolist())
        chosen = [scen[k] for k in pick]
        rows += measure(Path(mp).stem, grid, [(s.start, s.goal) for s in chosen], methods, anyangle_max,
                        [s.optimal for s in chosen])
    for k in range(random_maps):
        grid, density = random_map(rng)
        queries = random_queries(grid, per_random_map, rng)
        rows += measure(f"random-{k}-{round(100 * density)}%", grid, queries, methods, anyangle_max)
    summary = {}
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        rnd = [r for r in mine if r["map"].startswith("random-")]
        summary[m] = {
            "length_reduction_pct": _mean(mine, "length_reduction_pct"),
            "turn_reduction_pct": _mean(mine, "turn_reduction_pct"),
            "ratio_to_anyangle": _mean(mine, "ratio_to_anyangle"),
            "random_maps_length_reduction_pct": _mean(rnd, "length_reduction_pct"),
            "random_maps_turn_reduction_pct": _mean(rnd, "turn_reduction_pct"),
        }
    return {"benchmark": "prune", "paper": PAPER, "rows": rows, "summary": summary,
            "config": {"per_map": per_map, "random_maps": random_maps, "per_random_map": per_random_map,
                       "seed": seed, "methods": methods, "anyangle_max_cells": anyangle_max},
            "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name, v in (("--per-map", args.per_map), ("--per-random-map", args.per_random_map)):
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    if args.random_maps < 0:
        raise ValueError(f"--random-maps must be >= 0, got {args.random_maps}")
    result = run(maps=args.maps, per_map=args.per_map, random_maps=args.random_maps,
                 per_random_map=args.per_random_map, seed=args.seed,
                 methods=[m.strip() for m in args.methods.split(",") if m.strip()],
                 anyangle_max=args.anyangle_max_cells)
    cols = ["map", "cells", "queries", "method", "length_reduction_pct", "raw_turns", "pruned_turns",
            "turn_reduction_pct", "ratio_to_anyangle", "max_ratio_to_anyangle", "prune_ms",
            "astar_mismatches"]
    table = format_table(result["rows"], cols,
                         title="Raw A* against pruned paths (per map, mean over queries)")
    mean_rows = [{"method": m, **v} for m, v in result["summary"].items()]
    mean_rows.append({"method": "paper (Tables 1-2)", "length_reduction_pct": PAPER["length_reduction_pct"],
                      "turn_reduction_pct": PAPER["turn_reduction_pct"]})
    table += "\n\n" + format_table(
        mean_rows, ["method", "length_reduction_pct", "turn_reduction_pct", "ratio_to_anyangle",
                    "random_maps_length_reduction_pct", "random_maps_turn_reduction_pct"],
        title="Mean over maps (ratio_to_anyangle: pruned / exact any-angle optimum, maps where computed)")
    table += f"\n({result['seconds']:.1f} s)"
    emit(result, table, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
