"""`lodestar bench movingai MAP.map [MAP.map.scen] [--limit N] [--json [PATH]]` (architecture section 8).

Plans every scenario of a MovingAI map (or, with ``--limit N``, the N with the
largest optimal length) and compares the planner's length with the file's
optimal one. JSON: ``{"map", "results": [{"index", "start", "goal", "length",
"optimal", "ms"}], "summary": {...}}``; a result is a mismatch when
|length - optimal| > 1e-6 (or no path was found). Exit status: 0, or 1 when
some scenario mismatches, or 2 for a bad file or argument.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from bench._report import add_json_argument, emit, format_table
from planning.astar import plan, prepare, warmup
from planning.errors import InvalidRequest, LodestarError
from planning.maps import load_map
from planning.movingai import hardest, load_scenarios

TOLERANCE = 1e-6


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lodestar bench movingai", description=__doc__.splitlines()[0])
    p.add_argument("map", help="MovingAI .map file")
    p.add_argument("scen", nargs="?", help="scenario file (default: MAP + '.scen')")
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help="only the N scenarios with the largest optimal length")
    p.add_argument("--landmarks", type=int, default=None, metavar="L",
                   help="landmarks precomputed per map first (default: prepare()'s choice; 0: none)")
    p.add_argument("--heuristic", choices=["euclidean", "octile"], default="euclidean")
    p.add_argument("--method", choices=["jps", "astar"], default="jps")
    add_json_argument(p)
    return p


def _landmark_count(grid) -> int:
    from planning.astar import _prepared

    return _prepared(grid, 0.0, False).alt[0].shape[1]


def run(map_path: str, scen_path: str | None = None, *, limit: int | None = None,
        landmarks: int | None = None, heuristic: str = "euclidean", method: str = "jps") -> dict:
    """Plan the scenarios and return the docs/architecture.md section 8 result dictionary."""
    scen_file = scen_path or map_path + ".scen"
    grid = load_map(map_path)
    scenarios = load_scenarios(scen_file)
    if limit is not None:
        if limit < 1:
            raise InvalidRequest(f"--limit must be >= 1, got {limit}")
        scenarios = hardest(scenarios, limit)
    for s in scenarios[:1]:
        if (s.width, s.height) != (grid.width, grid.height):
            raise InvalidRequest(f"{scen_file}: scenarios are for a {s.width} x {s.height} map, "
                                 f"{map_path} is {grid.width} x {grid.height}")
    jit_s = warmup()
    prep_s = prepare(grid, landmarks=landmarks) if landmarks != 0 else 0.0
    results = []
    failures: list[dict] = []
    t_all = time.perf_counter()
    for s in scenarios:
        t0 = time.perf_counter()
        r = plan(grid, s.start, s.goal, heuristic=heuristic, method=method)
        ms = (time.perf_counter() - t0) * 1e3
        results.append({"index": s.index, "start": list(s.start), "goal": list(s.goal),
                        "length": r.length if r.ok else None, "optimal": s.optimal, "ms": ms})
        if not r.ok:
            failures.append({"index": s.index, "status": r.status, "detail": r.detail})
    total = time.perf_counter() - t_all
    ms = np.array([r["ms"] for r in results]) if results else np.zeros(1)
    bad = [r for r in results if r["length"] is None or abs(r["length"] - r["optimal"]) > TOLERANCE]
    summary = {
        "count": len(results),
        "mismatches": len(bad),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
        "total_s": total,
        "jit_warmup_s": jit_s,
        "prepare_s": prep_s,
        "landmarks": int(_landmark_count(grid)),
        "heuristic": heuristic,
        "method": method,
        "tolerance": TOLERANCE,
        "mismatched": [r["index"] for r in bad],
        "failures": failures,
    }
    return {"map": Path(map_path).name, "scen": Path(scen_file).name, "results": results, "summary": summary}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        out = run(args.map, args.scen, limit=args.limit, landmarks=args.landmarks,
                  heuristic=args.heuristic, method=args.method)
    except LodestarError as exc:
        print(f"lodestar bench movingai: error: {exc.detail}", file=sys.stderr)
        return 2
    s = out["summary"]
    rows = [{"map": out["map"], "scenarios": s["count"], "mismatches": s["mismatches"],
             "median ms": s["median_ms"], "p95 ms": s["p95_ms"], "max ms": s["max_ms"],
             "total s": s["total_s"], "prepare s": s["prepare_s"], "jit/load s": s["jit_warmup_s"]}]
    table = format_table(rows, title=f"MovingAI {out['map']} ({out['scen']}), |length - optimal| <= 1e-6, "
                                     f"{s['method']} + {s['heuristic']}, {s['landmarks']} landmarks")
    first = set(s["mismatched"][:10])
    bad = [r for r in out["results"] if r["index"] in first]
    if bad:
        cols = ["index", "start", "goal", "length", "optimal"]
        table += "\n\nfirst mismatches:\n" + format_table(bad, cols)
    emit(out, table, args.json)
    return 1 if s["mismatches"] else 0


if __name__ == "__main__":
    sys.exit(main())
