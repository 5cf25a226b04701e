"""`lodestar replay FILE.mcap [--png OUT] [--json]`: summarise a recording and redraw the run.

Reads a recording made with ``--record`` (`clients.recording`): prints the robots,
the duration, the messages per channel and the collisions (judged by the
simulator's rule on the recorded discs), and with ``--png`` draws the map, every
robot's trajectory and path and the obstacles' tracks. Exit 0 when no robot
collided, 1 when one did, 2 for a file that is not a readable recording.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from planning.errors import InvalidRequest


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="summarise an MCAP recording and redraw the run",
                       description="Summary of a recording made with --record: robots, duration, messages "
                       "per channel, collisions; --png redraws the run. Exit 0 without collisions, 1 with, "
                       "2 for an unreadable file.")
    p.add_argument("file", metavar="FILE.mcap", help="recording (lodestar ... --record FILE.mcap)")
    p.add_argument("--png", metavar="OUT", help="draw the map, trajectories, paths and obstacles")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (nothing else on stdout)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from clients.recording import RecordingFormatError, read_recording, summarize

    try:
        rec = read_recording(args.file)
        s = summarize(rec)
    except RecordingFormatError as exc:
        raise InvalidRequest(str(exc)) from None
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(format_summary(args.file, s))
    if args.png:
        from service.plots import replay_figure

        try:
            Path(args.png).write_bytes(replay_figure(rec, title=Path(args.file).name))
        except OSError as exc:
            raise InvalidRequest(f"--png: cannot write {args.png!r}: {exc.strerror or exc}") from exc
        print(f"wrote {args.png}", file=sys.stderr)
    col = s["collisions"]
    return 1 if col and col["robots_collided"] else 0


def format_summary(name: str, s: dict[str, Any]) -> str:
    """The human-readable summary of `clients.recording.summarize`."""
    lines = [f"{name}: {len(s['robots'])} robots ({', '.join(s['robots'][:12])}"
             f"{', ...' if len(s['robots']) > 12 else ''}), {s['duration_s']:.1f} s, "
             f"{sum(s['messages'].values())} messages on {len(s['messages'])} channels"]
    w = max((len(t) for t in s["messages"]), default=5)
    lines.append(f"  {'channel'.ljust(w)}  {'schema'.ljust(22)}  messages")
    for t, n in s["messages"].items():
        lines.append(f"  {t.ljust(w)}  {s['schemas'].get(t, '-').ljust(22)}  {n:8d}")
    col = s["collisions"]
    if col is None:
        lines.append("collisions: not judged (no /lodestar/map or /lodestar/robots in the recording)")
    else:
        tot = col["total"]
        sep = col["min_separation"]
        lines.append(f"collisions (contacts per robot, over {col['samples']} samples): wall {tot['wall']}, "
                     f"robot {tot['robot']}, obstacle {tot['obstacle']}; robots that collided: "
                     f"{', '.join(col['robots_collided']) or 'none'}; least separation "
                     + ("-" if sep is None else f"{sep:.3f} m"))
    if "result" in s:
        r = s["result"]
        ok = all(x["reached"] and not x["collided"] for x in r["robots"])
        lines.append(f"recorded result: {r['name']} [{r['mode']}] {'OK' if ok else 'FAILED'}")
    return "\n".join(lines)
