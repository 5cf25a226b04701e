"""Record the control step's inputs and outputs from the tick harness; replay them bit for bit.

A check for changes that must leave the control law's numbers unchanged (docs/sharding.md "A worker's
per-tick fixed cost, cut (fixedcost)"): `record` drives `bench.tick_cost.run_tick` (one worker of a fleet,
batched binary or per-robot keys, K sub-ticks) and keeps every ``pipeline.step`` call's arguments and its
`StepResult` (pickled, with the commands' digest of the run); `replay` calls the current code's
``pipeline.step`` on the recorded arguments and compares every output array bit for bit (dtype, shape, bytes;
NaN in place counts equal). Record on the old code, replay on the new::

    python -m bench.step_replay record /tmp/steps.pkl     # old code (e.g. a detached worktree of main)
    python -m bench.step_replay replay /tmp/steps.pkl     # new code: "identical" or the first difference
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import sys
from typing import Any

import numpy as np

__all__ = ["CASES", "compare", "record", "replay"]

#: (fleet, sub-ticks K, workers, keys, periods): a worker's share of 1000 robots at 1-3 workers, small
#: shares (its fixed part), K = 4
CASES = ((1000, 1, 1, "batched-bin", 12), (1000, 1, 3, "batched-bin", 12), (60, 1, 3, "batched-bin", 30),
         (30, 1, 1, "per-robot", 30), (200, 4, 2, "per-robot", 10), (1000, 1, 2, "per-robot", 8))


def _leaves(obj: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """The arrays and scalars of a (nested) dataclass, by dotted name."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out: list[tuple[str, Any]] = []
        for f in dataclasses.fields(obj):
            out += _leaves(getattr(obj, f.name), f"{prefix}{f.name}.")
        return out
    return [(prefix.rstrip("."), obj)]


def compare(a: Any, b: Any) -> str | None:
    """None when ``a`` and ``b`` (two `StepResult`) are bit for bit the same, else the first difference."""
    la, lb = _leaves(a), _leaves(b)
    if [k for k, _ in la] != [k for k, _ in lb]:
        return "fields differ"
    for (k, x), (_, y) in zip(la, lb, strict=True):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                return f"{k}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}"
        elif x != y and not (x is None and y is None):
            return f"{k}: {x!r} vs {y!r}"
    return None


def record(path: str, cases: tuple = CASES) -> dict[str, str]:
    """Run each case of ``cases`` with `bench.tick_cost.run_tick` and pickle every step's (kwargs, result)
    to ``path``; returns the commands' digest per case (also stored)."""
    import bench.tick_cost as tc
    from planning.control import controller as ctl

    calls: list[tuple[str, tuple, dict, Any]] = []
    orig = ctl.step
    case = [""]

    def rec(*a: Any, **kw: Any) -> Any:
        args = copy.deepcopy((a, kw))
        res = orig(*a, **kw)
        calls.append((case[0], *args, copy.deepcopy(res)))
        return res

    digests = {}
    ctl.step = rec
    try:
        for fleet, k, w, keys, periods in cases:
            case[0] = f"{fleet}/K{k}/W{w}/{keys}"
            r = tc.run_tick(fleet, k, periods=periods, warmup=2, workers=w, keys=keys, stages=False)
            digests[case[0]] = r["digest"]
    finally:
        ctl.step = orig
    with open(path, "wb") as f:
        pickle.dump({"digests": digests, "calls": calls}, f)
    return digests


def replay(path: str) -> tuple[int, list[str]]:
    """Replay every recorded step on the current code: (steps compared, differences)."""
    from planning.control.pipeline import step

    with open(path, "rb") as f:
        rec = pickle.load(f)
    bad = []
    for k, (case, a, kw, res) in enumerate(rec["calls"]):
        diff = compare(res, step(*a, **kw))
        if diff is not None:
            bad.append(f"{case} step {k}: {diff}")
    return len(rec["calls"]), bad


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("record", "replay"):
        sys.exit("usage: python -m bench.step_replay record|replay PATH")
    if sys.argv[1] == "record":
        for name, d in record(sys.argv[2]).items():
            print(name, d[:12])
    else:
        n, bad = replay(sys.argv[2])
        print(f"{n} steps replayed: " + ("identical" if not bad else f"{len(bad)} differ, first: {bad[0]}"))
        sys.exit(1 if bad else 0)
