"""The fleet emulator's CPU per round in process, without Zenoh: what `bench.fleet_emulator` spends in Python.

    python -m bench.emulator_cost [--robots 500] [--rounds 200] [--repeats 5] [--json [PATH]]

One emulator process of the per-robot scale bench (`lodestar bench scale --keys per-robot --emulators 2`: 500
robots a process at 20 Hz) does, every round: apply each robot's command as it came
(`bench.zenoh_loop.apply_reply`: decode, velocity, validity horizon), the velocities held to their horizons
(`held_velocity`), the positions advanced, and one pose encoded per robot (`fleet_emulator._pose_encoder`,
stamped as it goes). This times those with ``time.thread_time`` (the thread's CPU: not the load's wall time),
on real encoded commands with a horizon (``hold_s``, ``brake``, ``pose_t``, as the workers send them).
What it leaves out is Zenoh's: the puts (~3 us a pose) and the receive callbacks on Zenoh's threads (~10-25
us a command, `bench.publish_paths`); so at 20 Hz a process's CPU is about ``20 x (round + 500 x 30 us)``.

Reported [ms per round]: ``apply`` (every command), ``held`` (held_velocity and the step), ``encode`` (the
poses), ``round`` (their sum), each the median over ``repeats`` of the mean per round, with the minimum.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

from bench._report import add_json_argument, emit, format_table
from bench.fleet_emulator import _pose_encoder
from bench.zenoh_loop import _layout, apply_reply, held_velocity
from clients import protocol as wire

__all__ = ["main", "run_rounds"]

PERIOD = 0.05


def _commands(m: int, rounds: int, seed: int) -> list[list[bytes]]:
    """``rounds`` distinct rounds of ``m`` encoded per-robot commands with a validity horizon."""
    rng = np.random.default_rng(seed)
    t0 = 1.8e9
    return [[wire.Command(t0 + PERIOD * r, float(rng.normal(0, 0.3)), float(rng.normal(0, 0.3)), 0.0, 0.0,
                          r + 1, pose_t=t0 + PERIOD * r - 0.01, state="navigating", worker="w0",
                          hold_s=0.125, brake=0.26).encode() for _ in range(m)] for r in range(rounds)]


def run_rounds(m: int = 500, rounds: int = 200, repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """One emulator process's Python per round for ``m`` robots (see the module) [ms of thread CPU]."""
    cmds = _commands(m, 4, seed)
    index: dict[str, int] = {}
    pos = _layout(m)[0].copy()
    vel, heard, horizon = np.zeros((m, 2)), np.zeros(m, bool), np.full((m, 3), np.nan)
    encode, clock = _pose_encoder(), time.time
    per: dict[str, list[float]] = {"apply": [], "held": [], "encode": [], "round": []}
    sent = 0
    for _ in range(repeats):
        a = h = e = 0.0
        for r in range(rounds):
            c0 = time.thread_time()
            at = clock()
            for j, b in enumerate(cmds[r % len(cmds)]):
                apply_reply(b, j, index, vel, heard, horizon, at)
            c1 = time.thread_time()
            drive = held_velocity(vel, horizon, clock())
            pos += drive * PERIOD
            c2 = time.thread_time()
            for x, y, vx, vy in np.column_stack([pos, drive]).tolist():
                encode(clock(), x, y, vx, vy)
                sent += 1
            c3 = time.thread_time()
            a, h, e = a + c1 - c0, h + c2 - c1, e + c3 - c2
        for name, v in (("apply", a), ("held", h), ("encode", e), ("round", a + h + e)):
            per[name].append(1e3 * v / rounds)
    out: dict[str, Any] = {"robots": m, "rounds": rounds, "repeats": repeats, "poses": sent,
                           "heard": int(heard.sum()), "numpy": np.__version__}
    for name, v in per.items():
        out[f"{name}_ms"] = float(np.median(v))
        out[f"{name}_min_ms"] = float(min(v))
    out["cpu_per_s_at_20hz"] = 20.0 * out["round_ms"] / 1e3
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.emulator_cost", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=500, help="robots of one emulator process (default 500)")
    ap.add_argument("--rounds", type=int, default=200, help="rounds per repeat (default 200)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats: medians, minima over them (default 5)")
    add_json_argument(ap)
    args = ap.parse_args(argv)
    if args.robots < 1 or args.rounds < 1 or args.repeats < 1:
        ap.error("--robots, --rounds and --repeats must be at least 1")
    row = run_rounds(args.robots, args.rounds, args.repeats)
    load = os.getloadavg()[0]
    cols = ["robots", "numpy", "apply_ms", "held_ms", "encode_ms", "round_ms", "round_min_ms",
            "cpu_per_s_at_20hz"]
    text = format_table([row], cols, "the emulator's Python per round [ms of thread CPU]") \
        + f"\nload average (1 min) {load:.1f}"
    emit({"benchmark": "emulator_cost", "rows": [row], "loadavg": load}, text, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
