"""Record every coordinator call of a simulated one-shot and replay it into this code (exact speed-ups).

The coordination CPU that `lodestar bench traffic` compares with LaCAM's solve is the thread CPU time of
every call into `planning.traffic.coordinator.Coordinator` during the simulated run (new goals, controller
replans, the 20 Hz updates). A speed-up of that code must not change what the coordinator decides; this
script checks it call by call:

- ``record`` runs one-shot instances (`bench.traffic.ONESHOT`) in the simulator with a `Coordinator` that
  logs each outer call: its inputs (route or path, clock, the update's ids, (N, 2) positions [m] and the
  moving obstacles' tracks, if any) and its outputs (every path change: robot, ``hold`` and a SHA-1 of
  the path's float64 bytes; and ``holding``, ``waiting`` and ``waiting_for`` of every robot after the
  call), pickled to one file each;
- ``replay`` feeds a recording's inputs to a new coordinator of the code on ``PYTHONPATH`` and compares
  every output with the recorded one (prints the number of differences and the first few), and times the
  calls (thread CPU [ms], best of ``--repeat``);
- ``compare`` compares the outputs of two recordings (e.g. the simulated runs of two codes).

    PYTHONPATH=$PWD python -m bench.traffic_replay record --instances "narrow aisles 100" --out DIR
    PYTHONPATH=$PWD python -m bench.traffic_replay replay DIR/narrow_aisles_100.pkl [--repeat 3]
    PYTHONPATH=$PWD python -m bench.traffic_replay compare A.pkl B.pkl

To time or check another checkout's code, run this file by path with that checkout on ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["compare", "record", "replay"]


def _digest(changes) -> tuple:
    """(robot, hold, SHA-1 of the path) of each path change, in order."""
    out = []
    for ch in changes:
        if ch is None:
            continue
        path = np.ascontiguousarray(np.asarray(ch.path, np.float64))
        out.append((ch.robot, bool(ch.hold), hashlib.sha1(path.tobytes()).hexdigest()))
    return tuple(out)


def _state(co) -> tuple:
    """``holding``, ``waiting`` and ``waiting_for`` of every robot the coordinator has."""
    return tuple((r, co.holding(r), co.waiting(r), co.waiting_for(r)) for r in co.robots())


def _positions_of(positions) -> tuple[list[str], np.ndarray]:
    ids = list(positions)
    xy = getattr(positions, "xy", None)
    if xy is not None and list(getattr(positions, "ids", ids)) == ids:
        return ids, np.array(xy, np.float64)
    return ids, np.array([np.asarray(positions[r], float)[:2] for r in ids], np.float64).reshape(-1, 2)


def _recording_class(log: list, base):
    """A subclass of ``base`` (the `Coordinator`) that appends every outer call and its outputs to ``log``."""

    class Recording(base):
        _depth = 0

        def _outer(self, entry: tuple, call):
            self._depth += 1
            try:
                out = call()
            finally:
                self._depth -= 1
            if self._depth == 0:
                many = out if isinstance(out, list) else [out]
                log.append(entry + (_digest(many), _state(self)))
            return out

        def set_goal(self, robot, route, *, t, max_speed, radius=None):
            entry = ("goal", robot, np.array(route, float), float(t), float(max_speed), radius)
            return self._outer(entry, lambda: super(Recording, self).set_goal(
                robot, route, t=t, max_speed=max_speed, radius=radius))

        def on_replan(self, robot, path, *, t):
            entry = ("replan", robot, np.array(path, float), float(t))
            return self._outer(entry, lambda: super(Recording, self).on_replan(robot, path, t=t))

        def update(self, t, positions, obstacles=None):
            ids, xy = _positions_of(positions)
            tracks = obstacles if obstacles is not None and len(obstacles) else None
            entry = ("update", float(t), ids, xy, tracks)
            return self._outer(entry, lambda: super(Recording, self).update(t, positions, obstacles))

    return Recording


def record(instance: str) -> dict[str, Any]:
    """Run one one-shot instance with coordination, logging every coordinator call (see the module
    docstring); returns ``{"instance", "radius", "params", "calls", "figures"}``."""
    import planning.traffic.sim as sim
    from bench.traffic import ONESHOT
    from planning.scenario import Scenario, load_scenario
    from planning.simulate import run_scenarios
    from service.commands.warmup import _warm_traffic

    _warm_traffic()
    made = ONESHOT[instance]()
    sc = made if isinstance(made, Scenario) else load_scenario(made)
    log: list = []
    made_with: dict[str, Any] = {}
    base = sim.Coordinator

    class Made(_recording_class(log, base)):
        def __init__(self, grid, radius, params=None):
            made_with.update(grid=grid, radius=radius, params=params)
            super().__init__(grid, radius, params)

    sim.Coordinator = Made
    try:
        res = run_scenarios([sc], coordination=True)[0]
    finally:
        sim.Coordinator = base
    ttg = [m.time_to_goal for m in res.robots if m.time_to_goal is not None]
    figures = {"arrived": sum(m.reached for m in res.robots),
               "contacts": sum(m.wall_collisions + m.robot_collisions for m in res.robots),
               "makespan_s": max(ttg) if ttg else None, "soc_s": float(sum(ttg))}
    made_with.pop("grid", None)       # rebuilt from the instance at replay (it holds a lock: no pickle)
    return {"instance": instance, **made_with, "calls": log, "figures": figures}


def _grid_of(instance: str):
    from bench.traffic import ONESHOT
    from planning.scenario import Scenario, load_scenario

    made = ONESHOT[instance]()
    return (made if isinstance(made, Scenario) else load_scenario(made)).grid


def replay(rec: dict[str, Any], repeat: int = 1) -> tuple[list[tuple], float]:
    """Feed a recording's calls to new coordinators (``repeat`` times); returns (outputs of the last
    replay, one (digest, state) per call; the best total thread CPU of the calls [ms])."""
    from planning.traffic._kernels import PositionTable
    from planning.traffic.coordinator import Coordinator
    from service.commands.warmup import _warm_traffic

    _warm_traffic()
    grid = _grid_of(rec["instance"])
    best = float("inf")
    outs: list[tuple] = []
    for _ in range(max(1, repeat)):
        co = Coordinator(grid, rec["radius"], rec["params"])
        outs = []
        cpu = 0.0
        for call in rec["calls"]:
            kind = call[0]
            if kind == "goal":
                _, robot, route, t, vmax, radius = call[:6]
                c0 = time.thread_time()
                out = [co.set_goal(robot, route, t=t, max_speed=vmax, radius=radius)]
            elif kind == "replan":
                _, robot, path, t = call[:4]
                c0 = time.thread_time()
                out = [co.on_replan(robot, path, t=t)]
            else:
                _, t, ids, xy = call[:4]
                tracks = call[4] if len(call) > 6 else None     # recordings before the tracks: none
                c0 = time.thread_time()
                out = co.update(t, PositionTable(ids, xy), tracks)
            cpu += time.thread_time() - c0
            outs.append((_digest(out), _state(co)))
        best = min(best, cpu * 1e3)
    return outs, best


def compare(a: list[tuple], b: list[tuple], show: int = 5) -> int:
    """The number of calls whose outputs differ (and of calls only one side has); prints the first
    ``show``."""
    diff = abs(len(a) - len(b))
    for k, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            diff += 1
            if show > 0:
                show -= 1
                print(f"  call {k}: path changes {x[0]} != {y[0]}" if x[0] != y[0] else
                      f"  call {k}: states differ: {sorted(set(x[1]) ^ set(y[1]))[:4]}")
    return diff


def _outputs(rec: dict[str, Any]) -> list[tuple]:
    return [tuple(call[-2:]) for call in rec["calls"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--instances", default="narrow aisles 100,warehouse 100,corridor 4+4,doors 16,ring 6")
    r.add_argument("--out", required=True, help="directory for one pickle per instance")
    p = sub.add_parser("replay")
    p.add_argument("files", nargs="+")
    p.add_argument("--repeat", type=int, default=1)
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args(argv)
    bad = 0
    if args.cmd == "record":
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for inst in [s.strip() for s in args.instances.split(",") if s.strip()]:
            rec = record(inst)
            path = out / (inst.replace(" ", "_").replace("+", "p") + ".pkl")
            with open(path, "wb") as f:
                pickle.dump(rec, f, protocol=pickle.HIGHEST_PROTOCOL)
            print(f"{inst}: {len(rec['calls'])} calls, {rec['figures']} -> {path}")
    elif args.cmd == "replay":
        for name in args.files:
            with open(name, "rb") as f:
                rec = pickle.load(f)
            outs, ms = replay(rec, args.repeat)
            n = compare(_outputs(rec), outs)
            bad += n
            print(f"{rec['instance']}: {len(outs)} calls replayed, {n} differences, "
                  f"coordinator thread CPU {ms:.0f} ms (best of {args.repeat})")
    else:
        recs = []
        for name in (args.a, args.b):
            with open(name, "rb") as f:
                recs.append(pickle.load(f))
        bad = compare(_outputs(recs[0]), _outputs(recs[1]))
        print(f"{recs[0]['instance']}: {len(recs[0]['calls'])} / {len(recs[1]['calls'])} calls, "
              f"{bad} differences; figures {recs[0]['figures']} / {recs[1]['figures']}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
