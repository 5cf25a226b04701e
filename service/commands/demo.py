"""`lodestar demo` (placeholder: its owner replaces this module)."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="(not yet available)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    print("lodestar demo: not available yet", file=sys.stderr)
    return 2
