"""Commands near walls against the wall rule, over runs kept by ``lodestar bench traffic-live --save DIR``.

    python -m bench._wall_bound DIR

Per kept run (``DIR/*.npz`` with its scenario ``.json``): of the fresh commands a robot got while its disc was
within 0.3 m of a wall, how many approached the wall (along the clearance gradient at the robot's TRUE
position) faster than the safety layer's one-tick wall rule allows there (`planning.safety.wall_speed` with
the default ``max_accel`` and ``safety_gap_walls``, age 0): the test of ``over_wall_bound_2s``
(`bench.traffic_live.contact_onsets`) over every command, not only the 2 s before a contact; and the least
distance [m] between a robot's disc and a wall over the run (docs/safety.md, "Live latency").
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

NEAR_M = 0.3


def run_counts(npz: Path) -> dict[str, float]:
    """``near`` commands within `NEAR_M` of a wall, ``over`` of them above the bound, ``least`` [m]."""
    from planning.controller import ControllerParams
    from planning.metrics import _clearance
    from planning.safety import wall_speed
    from planning.scenario import load_scenario

    cp = ControllerParams()
    sc = load_scenario(json.loads(npz.with_suffix(".json").read_text()))
    lg = np.load(npz)
    e = 0.5 * sc.grid.resolution
    near = over = 0
    least = np.inf
    for q in range(lg["pos"].shape[1]):
        p, c = lg["pos"][:, q], lg["cmd"][:, q]
        seen = np.isfinite(p).all(axis=1)
        clear = np.full(len(p), np.inf)
        clear[seen] = _clearance(sc.grid, p[seen]) - lg["robot_radius"][q]
        least = min(least, float(clear.min()))
        win = np.flatnonzero(seen & np.isfinite(c[:, 0]) & (clear < NEAR_M))
        if not len(win):
            continue
        pw = p[win]
        grad = np.stack([_clearance(sc.grid, pw + d) - _clearance(sc.grid, pw - d)
                         for d in ([e, 0.0], [0.0, e])], axis=1) / (2.0 * e)
        approach = -(c[win] * grad).sum(axis=1)
        bound = wall_speed(clear[win] - cp.safety_gap_walls, cp.max_accel, float(sc.dt))
        near += len(win)
        over += int((approach > bound + 1e-3).sum())
    return {"near": near, "over": over, "least": least}


def main(argv: list[str]) -> int:
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print("usage: python -m bench._wall_bound DIR (a --save directory of lodestar bench traffic-live)",
              file=sys.stderr)
        return 2
    for npz in sorted(Path(argv[0]).glob("*.npz")):
        r = run_counts(npz)
        print(f"{npz.stem}: {r['near']} commands within {NEAR_M} m of a wall, {r['over']} "
              f"({100.0 * r['over'] / max(r['near'], 1):.2f} %) over the one-tick bound at the true "
              "position; "
              f"least disc-wall distance {r['least']:.4f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
