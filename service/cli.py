"""The ``lodestar`` command line: one sub-command per module in `service.commands`.

Each module under ``service/commands/`` defines ``register(subparsers)``, which
adds its parser and sets ``func(args) -> int``. Errors the user can fix end
as one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from planning.errors import LodestarError

#: Sub-command modules, in the order ``lodestar --help`` lists them.
COMMANDS = ["serve", "controller", "router", "demo", "plan", "scenario", "replay", "fleet", "bench", "secure",
            "warmup"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lodestar",
        description="Path planning for robot fleets: A* + line-of-sight pruning over HTTP, "
        "APF control over Zenoh.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"service.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except LodestarError as exc:
        print(f"lodestar {args.command}: {exc.code}: {exc.detail}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"lodestar {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
