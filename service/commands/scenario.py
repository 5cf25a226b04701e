"""`lodestar scenario run FILE... | table3`: deterministic scenario runs and the paper's Table 3.

``run`` exits 0 when every robot of every file reached its goal without a
collision, 1 otherwise, 2 for an invalid file or arguments (`InvalidRequest`,
printed as one line by `service.cli`). ``table3`` runs the Table 3 protocol
(docs/architecture.md section 7) and the other shipped rows for every controller mode and
prints them next to the paper's figures, with the regression goals checked:
each mode as published (the safety layer off, ``ControllerParams.safety`` =
False) and, beside it, the same mode with the layer on.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from planning.controller import DEFAULT_CONTROLLER, MODES
from planning.errors import InvalidRequest
from planning.scenario import Scenario, load_scenario
from planning.simulate import ScenarioResult, max_miss_distance, run_scenarios
from planning.vocabulary import Mode
from service.progress import interactive, progress

#: The seed paper's Table 3 (response time [s], avoidance distance [m]); None where it reports none.
PAPER = {
    (0.1, 0.2): {"traditional": (3.0, 5.08), "improved": (2.0, 5.64)},
    (0.1, 0.4): {"traditional": (2.2, 2.88), "improved": (1.6, 4.41)},
    (0.1, 0.8): {"traditional": (1.6, 1.8), "improved": (1.2, 2.95)},
    (0.125, 1.25): {"traditional": (None, None), "improved": (0.125, 2.31)},
}

#: Rows of `lodestar scenario table3`, files under the scenarios directory, in print order.
TABLE3_FILES = [
    "table3-0.1-0.2.json", "table3-0.1-0.4.json", "table3-0.1-0.8.json", "table3-0.125-1.25.json",
    "trap-0.1-0.2.json", "trap-0.1-0.4.json", "trap-0.1-0.8.json", "trap-0.125-1.25.json",
    "ratio-0.1-2.json", "ratio-0.05-1.json", "ratio-trap-0.1-2.json", "ratio-trap-0.05-1.json",
    "beyond-bound-0.1-2.0.json", "crossing.json", "multi-obstacle.json", "u-trap.json",
    "narrow-passage.json",
]


def with_layer(sc: Scenario, on: bool) -> Scenario:
    """``sc`` with the safety layer switched on or off (``controller.params.safety``).

    The paper's rows run with it off: the modes as published.
    """
    return dataclasses.replace(sc, params={**sc.params, "safety": bool(on)})


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenario", help="run scenario files in simulated time; the paper's Table 3",
                       description="Deterministic scenario simulation with the APF controller "
                       "(docs/architecture.md sections 6-7).")
    ss = p.add_subparsers(dest="scenario_command", metavar="SUBCOMMAND")
    ss.required = True
    run = ss.add_parser("run", help="run scenario files",
                        description="Exit 0 when every robot reached its goal without collision, "
                        "1 otherwise, 2 for an invalid file or arguments.")
    run.add_argument("files", nargs="+", metavar="FILE",
                     help="scenario JSON files (docs/architecture.md section 7)")
    run.add_argument("--mode", choices=MODES, help="controller mode overriding the files'")
    run.add_argument("--controller", metavar="NAME", default=None,
                     help="local controller overriding the files' controller.plugin (default: the files', "
                     f"else {DEFAULT_CONTROLLER}; plugins: docs/plugins.md)")
    run.add_argument("--json", action="store_true",
                     help="print the result object of docs/architecture.md section 7 (a list of them for "
                     "several files)")
    run.add_argument("--live", action="store_true",
                     help="run through the real Zenoh loop in real time (controller node, simulated robots "
                     "and obstacle publisher as separate processes; clients.live), same metrics")
    run.add_argument("--png", metavar="OUT", help="draw map, anchors, trajectories and the closest approach "
                     "(several files: OUT-<k>.png)")
    run.add_argument("--no-coordination", dest="coordination", action="store_false",
                     help="turn fleet traffic coordination off (on by default in every mode but apf: robots "
                     "take turns in passages too narrow for two; docs/traffic.md)")
    run.add_argument("--record", metavar="FILE.mcap",
                     help="write the run as an MCAP recording for Foxglove, in simulated time "
                     "(several files: FILE-<k>.mcap; docs/foxglove-and-ros2.md)")
    run.set_defaults(func=_run)
    t3 = ss.add_parser("table3", help="the paper's Table 3 for every mode, next to its figures",
                       description="Every speed pair x every mode: response time, avoidance distance, min "
                       "separation, collided, reached, next to the seed paper's figures; plus the dynamic "
                       "trap, higher ratios, a row beyond the evasion bound and the static traps.")
    t3.add_argument("--json", action="store_true", help="print the rows and goals as JSON")
    t3.add_argument("--png", metavar="OUT", help="draw response time and avoidance distance per speed pair "
                    "and mode, next to the paper's figures (needs matplotlib)")
    t3.add_argument("--dir", metavar="DIR",
                    help="directory of the scenario files (default: the shipped scenarios/)")
    t3.set_defaults(func=_table3)


# --------------------------------------------------------------------------- run


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
    return str(v)


def _table(rows: list[dict[str, Any]], cols: list[str]) -> str:
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    w = [max([len(c)] + [len(x[k]) for x in cells]) for k, c in enumerate(cols)]
    out = ["  ".join(c.ljust(n) for c, n in zip(cols, w, strict=True)),
           "  ".join("-" * n for n in w)]
    out += ["  ".join(v.rjust(n) for v, n in zip(x, w, strict=True)) for x in cells]
    return "\n".join(out)


_RUN_COLS = ["id", "reached", "collided", "time_to_goal", "path_length", "min_separation", "min_clearance",
             "response_time", "avoidance_distance", "wall", "robot", "obstacle", "path_ratio", "safety_steps",
             "state"]


def _numbered(path: str, k: int, n: int, suffix: str) -> Path:
    """``path`` itself for one file, ``stem-k.suffix`` for the k-th of several."""
    out = Path(path)
    return out if n == 1 else out.with_name(f"{out.stem}-{k}{out.suffix or suffix}")


def _record(scs: list[Scenario], results: list[ScenarioResult], target: str) -> None:
    from clients.recording import Recorder, RecordingError, record_result

    for k, (sc, r) in enumerate(zip(scs, results, strict=True)):
        out = _numbered(target, k, len(scs), ".mcap")
        try:
            with Recorder(out) as rec:
                record_result(rec, sc, r)
        except RecordingError as exc:
            raise InvalidRequest(str(exc)) from None
        print(f"wrote {out} ({sum(rec.counts.values())} messages on {len(rec.counts)} channels)",
              file=sys.stderr)


def _run(args: argparse.Namespace) -> int:
    scs = [load_scenario(f) for f in args.files]
    if args.record and not Path(args.record).resolve().parent.is_dir():
        raise InvalidRequest(f"--record: directory {str(Path(args.record).parent)!r} does not exist")
    if args.live:
        from clients.live import run_live

        plugged = [sc.source for sc in scs if (args.controller or sc.controller) != DEFAULT_CONTROLLER]
        if plugged:
            raise InvalidRequest(f"--live runs the controller node's {DEFAULT_CONTROLLER} controller; "
                                 f"{plugged[0]} asks for another (run it without --live)")
        with progress("live runs", len(args.files), enabled=interactive(args.json)) as advance:
            results = []
            for f in args.files:
                results.append(run_live(f, mode=args.mode, coordination=args.coordination))
                advance()
    else:
        if args.controller is not None:
            from planning.controller import make_controller

            make_controller(args.controller, scs[0].controller_params())  # names an unknown one up front
        with progress("scenario runs", len(scs), enabled=interactive(args.json) and len(scs) > 1) as advance:
            results = run_scenarios(scs, mode=args.mode, controller=args.controller, on_done=advance,
                                    coordination=args.coordination)
    if args.record:
        _record(scs, results, args.record)
    if args.json:
        objs = [r.to_json() for r in results]
        print(json.dumps(objs[0] if len(objs) == 1 else objs, indent=2))
    else:
        for sc, r in zip(scs, results, strict=True):
            plugin = f" {r.controller}" if r.controller != DEFAULT_CONTROLLER else ""
            print(f"{r.name} [{r.mode}{plugin}] {sc.source}: {'OK' if r.success else 'FAILED'} "
                  f"(simulated {r.sim_time:.1f} s)")
            rows = [{**(j := m.to_json()), **j["collisions"], "state": s}
                    for m, s in zip(r.robots, r.final_state, strict=True)]
            print(_table(rows, _RUN_COLS))
    if args.png:
        for k, (sc, r) in enumerate(zip(scs, results, strict=True)):
            out = _numbered(args.png, k, len(scs), ".png")
            try:
                out.write_bytes(_picture(sc, r))
            except OSError as exc:
                raise InvalidRequest(f"--png: cannot write {str(out)!r}: {exc.strerror or exc}") from exc
            print(f"wrote {out}", file=sys.stderr)
    return 0 if all(r.success for r in results) else 1


def _picture(sc: Scenario, res: ScenarioResult) -> bytes:
    """The matplotlib figure (`service.plots.scenario_figure`), or without matplotlib the Pillow map."""
    from service.plots import MissingMatplotlib, scenario_figure

    try:
        return scenario_figure(sc, res)
    except MissingMatplotlib as exc:
        print(f"lodestar scenario: {exc.detail}; drawing the map picture only", file=sys.stderr)
        return render_result(sc, res)


def render_result(sc: Scenario, res: ScenarioResult) -> bytes:
    """PNG (via `service.render.render_map`) of the map, the robots' anchors, all trajectories and,
    for each robot, both discs at its closest approach to a scripted obstacle."""
    from service.render import Disc, Marker, Polyline, render_map

    lg = res.log
    paths, trajectories, discs, markers = [], [], [], []
    for q, rid in enumerate(lg.robot_ids):
        if len(lg.paths[q]):
            paths.append(Polyline(lg.paths[q].tolist(), width=1.5, dots=True, label=f"{rid} anchors"))
        tr = lg.pos[:, q]
        tr = tr[np.isfinite(tr[:, 0])][:: max(1, len(tr) // 4000)]
        if len(tr) >= 2:
            trajectories.append(Polyline(tr.tolist(), width=2.0, label=f"{rid} trajectory"))
        markers += [Marker(tuple(sc.robots[q].start), "start"), Marker(tuple(sc.robots[q].goal), "goal")]
    for j, oid in enumerate(lg.track_ids):
        tr = lg.track_pos[:, j]
        tr = tr[np.isfinite(tr[:, 0])][:: max(1, len(tr) // 4000)]
        if len(tr) >= 2:
            trajectories.append(Polyline(tr.tolist(), color=(214, 39, 40), width=1.0,
                                         label=f"{oid}" if j == 0 else ""))
    for q, rid in enumerate(lg.robot_ids):
        if not lg.track_ids:
            break
        rel = lg.pos[:, q, None, :] - lg.track_pos
        gap = np.hypot(rel[..., 0], rel[..., 1]) - lg.track_radius[None, :] - lg.robot_radius[q]
        if not np.isfinite(gap).any():
            continue
        k, j = np.unravel_index(np.nanargmin(gap), gap.shape)
        discs.append(Disc(tuple(lg.pos[k, q]), float(lg.robot_radius[q]), color=(31, 119, 180),
                          label=f"{rid} t={lg.t[k]:.1f}s"))
        discs.append(Disc(tuple(lg.track_pos[k, j]), float(lg.track_radius[j]), color=(214, 39, 40),
                          label=f"{lg.track_ids[j]} gap {gap[k, j]:.2f} m"))
    title = f"{res.name} [{res.mode}] {'OK' if res.success else 'FAILED'}"
    return render_map(sc.grid, paths=paths, trajectories=trajectories, discs=discs, markers=markers,
                      title=title, max_side=1200)


# --------------------------------------------------------------------------- table3


def _scenario_dir(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    for cand in (Path(__file__).resolve().parents[2] / "scenarios", Path.cwd() / "scenarios"):
        if (cand / TABLE3_FILES[0]).is_file():
            return cand
    raise InvalidRequest("cannot find the shipped scenarios/ directory; pass --dir")


def _head_on(sc: Scenario) -> dict[str, Any] | None:
    """Speeds and geometry of a one-robot, one-obstacle spawn-ahead scenario, with the evasion bound."""
    if len(sc.robots) != 1 or len(sc.obstacles) != 1:
        return None
    r, o = sc.robots[0], sc.obstacles[0]
    if o.relative_to is None or o.velocity is None:
        return None
    rsum = r.radius + o.radius
    # At the trigger the robot drives straight at +x; the obstacle is `offset` away.
    miss = max_miss_distance(np.asarray(o.offset) * -1.0, np.asarray(o.velocity), r.max_speed)
    return {"pair": (r.max_speed, float(math.hypot(*o.velocity))), "offset": o.offset[1],
            "ahead": o.offset[0],
            "radius_sum": rsum, "best_miss": miss, "feasible": miss >= rsum}


def _row(f: str, mode: str, sc: Scenario, res: ScenarioResult, safety: bool) -> dict[str, Any]:
    m = res.robots[0]
    info = _head_on(sc)
    paper = None
    if not safety and info and info["offset"] != 0 and info["pair"] in PAPER and mode != Mode.PREDICTIVE:
        paper = PAPER[info["pair"]]["traditional" if mode in (Mode.APF, Mode.GUIDED) else "improved"]
    seps = [x.min_separation for x in res.robots if x.min_separation is not None]
    return {
        "scenario": f.removesuffix(".json"), "mode": mode, "safety": safety,
        "response_time": m.response_time, "avoidance_distance": m.avoidance_distance,
        "min_separation": min(seps) if seps else None,
        "min_clearance": m.min_clearance,
        "collided": any(x.collided for x in res.robots),
        "reached": all(x.reached for x in res.robots),
        "time_to_goal": m.time_to_goal,
        "safety_steps": sum(x.safety_steps for x in res.robots),
        "state": ",".join(sorted(set(res.final_state))),
        "paper_response": paper[0] if paper else None, "paper_avoidance": paper[1] if paper else None,
        "feasible": info["feasible"] if info else None,
    }


def table3_rows(d: Path, *, layer: bool = True, files: list[str] | None = None,
                modes: tuple[str, ...] = tuple(m.value for m in Mode),
                on_done: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """The rows of ``lodestar scenario table3``: every file in every mode with the safety layer off
    (the paper's modes as published) and, with ``layer``, on; all in as few lockstep batches as
    possible (the layer's two settings are two batches). ``on_done(k)``: k more runs finished."""
    files = files or TABLE3_FILES
    scs = [load_scenario(d / f) for f in files]
    jobs = [(mode, f, with_layer(dataclasses.replace(sc, mode=mode), on), on)
            for on in ((False, True) if layer else (False,)) for mode in modes
            for f, sc in zip(files, scs, strict=True)]
    results = run_scenarios([j[2] for j in jobs], on_done=on_done)
    return [_row(f, mode, sc, res, on) for (mode, f, sc, on), res in zip(jobs, results, strict=True)]


def _table3(args: argparse.Namespace) -> int:
    d = _scenario_dir(args.dir)
    scs = [load_scenario(d / f) for f in TABLE3_FILES]
    t0 = time.perf_counter()
    n_runs = len(TABLE3_FILES) * len(MODES) * 2
    with progress("Table 3 runs", n_runs, enabled=interactive(args.json)) as advance:
        rows = table3_rows(d, on_done=advance)
    by = {(r["scenario"], r["mode"]): r for r in rows if not r["safety"]}
    on = {(r["scenario"], r["mode"]): r for r in rows if r["safety"]}
    elapsed = time.perf_counter() - t0
    goals = _goals(by, scs)
    layer_bad = _layer_collisions(on)
    if args.png:
        from service.plots import table3_figure

        try:
            Path(args.png).write_bytes(table3_figure(rows))
        except OSError as exc:
            raise InvalidRequest(f"--png: cannot write {args.png!r}: {exc.strerror or exc}") from exc
        print(f"wrote {args.png}", file=sys.stderr)
    if args.json:
        print(json.dumps({"rows": rows, "goals": goals, "layer_on_collisions_within_bound": layer_bad,
                          "seconds": round(elapsed, 2)}, indent=2))
    else:
        cols = ["scenario", "mode", "response_time", "avoidance_distance", "paper_response",
                "paper_avoidance", "min_separation", "collided", "reached", "state", "feasible"]
        side = []
        for key, r in by.items():
            row = dict(r)
            if key in on:
                o = on[key]
                row.update({"layer_on_min_sep": o["min_separation"], "layer_on_collided": o["collided"],
                            "layer_on_reached": o["reached"], "layer_on_steps": o["safety_steps"]})
            side.append(row)
        if on:
            cols += ["layer_on_min_sep", "layer_on_collided", "layer_on_reached", "layer_on_steps"]
        print("Seed paper Table 3 protocol (architecture s. 7), beyond; paper figures: traditional APF for "
              "apf/guided,\nimproved APF for elliptic. Times from the obstacle's start [s], distances [m]. "
              "Each mode as published\n(safety layer off)" + (", and beside it with the layer on "
              "(layer_on_*; steps: control steps the layer changed)." if on else
              "; this controller has no safety layer."))
        print(_table(side, cols))
        print()
        for g in goals:
            detail = f"  ({g['detail']})" if g["detail"] else ""
            print(f"{'PASS' if g['ok'] else 'FAIL'}  {g['goal']}{detail}")
        if on:
            print(f"NOTE  with the safety layer on, rows within the evasion bound that still collide: "
                  f"{', '.join(layer_bad) or 'none'}")
        print(f"\n{len(rows)} runs in {elapsed:.1f} s")
    return 0 if all(g["ok"] for g in goals) else 1


def _layer_collisions(on: dict[tuple[str, str], dict[str, Any]]) -> list[str]:
    """Rows (scenario/mode) that collide with the layer on although within the evasion bound.

    Reported, not a goal: the layer looks ``safety_tau_obstacles`` ahead, while
    the dynamic traps need the evasion to start many seconds earlier (the
    predictive mode's job); the exit status stays the paper goals'.
    """
    return [f"{s}/{m}" for (s, m), row in on.items() if row["collided"] and row["feasible"] is not False]


def _goals(by: dict[tuple[str, str], dict[str, Any]], scs: list[Scenario]) -> list[dict[str, Any]]:
    goals = []
    pairs = ["table3-0.1-0.2", "table3-0.1-0.4", "table3-0.1-0.8", "table3-0.125-1.25"]
    bad = [p for p in pairs if by[(p, Mode.ELLIPTIC)]["collided"]]
    goals.append({"goal": "elliptic never collides in the paper's four speed pairs", "ok": not bad,
                  "detail": ", ".join(bad)})
    bad = []
    for p in pairs:
        e, g = by[(p, Mode.ELLIPTIC)], by[(p, Mode.GUIDED)]
        if g["response_time"] is None:
            continue  # guided never responds: elliptic is earlier by definition if it does
        earlier = (e["response_time"] is not None and e["response_time"] < g["response_time"]
                   and e["avoidance_distance"] > g["avoidance_distance"])
        if not earlier:
            bad.append(p)
    goals.append({"goal": "elliptic responds earlier (smaller response time, larger avoidance distance) "
                  "than guided in each pair", "ok": not bad, "detail": ", ".join(bad)})
    bad = [f"{s}/{m}" for s in ("u-trap", "narrow-passage") for m in (Mode.GUIDED, Mode.ELLIPTIC)
           if not by[(s, m)]["reached"]]
    bad += [f"{s}/apf not stuck" for s in ("u-trap", "narrow-passage") if by[(s, Mode.APF)]["reached"]]
    goals.append({"goal": "guided and elliptic reach the goal in the U-trap and narrow passage, "
                          "where apf is stuck",
                  "ok": not bad, "detail": ", ".join(bad)})
    bad, beyond = [], []
    for (s, m), row in by.items():
        if m != Mode.PREDICTIVE:
            continue
        ok = row["reached"] and not row["collided"]
        if row["feasible"] is False:
            beyond.append(f"{s}: {'reached' if ok else 'FAILED as expected'}")
            continue
        if not ok:
            bad.append(s)
    goals.append({"goal": "predictive reaches without collision in every row within the evasion bound",
                  "ok": not bad, "detail": ", ".join(bad)})
    goals.append({"goal": "rows beyond the evasion bound are reported, not hidden", "ok": bool(beyond),
                  "detail": "; ".join(beyond)})
    return goals
