"""Text reports of a fleet run: the per-robot table and the progress line (`lodestar fleet`, `lodestar demo`).

`clients.fleet` re-exports both; they read a `clients.fleet.FleetResult` /
`clients.fleet.FleetProgress` by attribute only.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from clients.fleet import FleetProgress, FleetResult

__all__ = ["format_progress", "format_table"]


def format_table(result: FleetResult) -> str:
    """The per-robot summary as a fixed-width text table (robot, tasks, reached, time, path, ...).

    ``time s`` is the first task's time to goal (``once``) or the mean time per
    task (``lifelong``); ``collided`` gives the onsets of contact as
    wall/robot/obstacle.
    """
    from clients.fleet import COLLISION_KINDS  # (at call time: clients.fleet imports this module)

    lifelong = result.task_mode == "lifelong"
    head = ("robot", "tasks", "reached", "task s" if lifelong else "time s", "path m", "min sep m", "clear m",
            "collided", "1st cmd s", "max gap s", "lat p50 ms", "lat p99 ms", "state")
    rows = []

    def f(v: float | None, spec: str) -> str:
        return "-" if v is None or not math.isfinite(v) else format(v, spec)

    for r in result.robots:
        hits = "/".join(str(r.collisions.get(kind, 0)) for kind in COLLISION_KINDS)
        rows.append((r.id, str(r.tasks_done), "yes" if r.reached else "NO",
                     f(r.mean_task_time if lifelong else r.time_to_goal, ".1f"), f(r.path_length, ".1f"),
                     f(r.min_separation, ".2f"), f(r.min_clearance, ".2f"),
                     f"YES {hits}" if r.collided else "no", f(r.first_command_s, ".2f"),
                     f(r.max_cmd_gap_s, ".3f"),
                     f(r.cmd_latency_ms, ".1f"), f(r.cmd_latency_p99_ms, ".1f"),
                     r.state + (f" ({r.code})" if r.code else "")))
    widths = [max(len(h), *(len(row[c]) for row in rows)) for c, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    s = result.summary()
    kinds = ", ".join(f"{kind} {s['collisions'][kind]}" for kind in COLLISION_KINDS)
    lines.append(f"{s['reached']}/{s['robots']} finished their tasks, {s['collided']} collided "
                 f"(collisions: {kinds}); {s['tasks_done']} tasks done in {s['duration_s']:.1f} s "
                 f"({f(s['tasks_per_minute'], '.1f')} per minute)")
    lines.append(f"min separation {f(s['min_separation'], '.2f')} m, min wall clearance "
                 f"{f(s['min_clearance'], '.2f')} m, max command gap {s['max_cmd_gap_s']:.3f} s, "
                 f"command latency p50 {f(s['cmd_latency_p50_ms'], '.1f')} ms / "
                 f"p99 {f(s['cmd_latency_p99_ms'], '.1f')} ms"
                 + (f"; {s['foreign_statuses']} statuses about foreign goals ignored"
                    if s["foreign_statuses"] else ""))
    ignored = sum(s["ignored_commands"].values())
    if s["workers"] or ignored:
        why = ", ".join(f"{k} {v}" for k, v in s["ignored_commands"].items())
        lines.append(f"workers {', '.join(s['workers']) or '-'}; longest two-worker stretch "
                     f"{s['max_dual_commands']} commands ({s['max_dual_command_s']:.3f} s); "
                     f"{ignored} commands not followed ({why})")
    return "\n".join(lines)


def format_progress(p: FleetProgress) -> str:
    """One progress line: elapsed time, tasks done, states, collisions, least separation so far."""
    states = ", ".join(f"{k} {v}" for k, v in sorted(p.states.items()))
    sep = "-" if p.min_separation is None else f"{p.min_separation:.2f} m"
    return (f"[{p.elapsed_s:5.1f} s] {p.tasks_done} tasks done, {p.reached}/{p.robots} finished, "
            f"{p.collided} collided, min separation {sep} ({states})")
