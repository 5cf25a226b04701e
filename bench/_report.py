"""Shared output for benchmarks: a plain-text table, optional JSON, progress bars and figures.

Every benchmark takes ``--json [PATH]`` (``-`` or no value: JSON on stdout
instead of the table) and reports ratios against a peer measured in the same run.
`progress` draws a bar on stderr only on a terminal and never with ``--json``;
``--png OUT`` (where a benchmark offers it) writes a matplotlib figure
(`service.plots.bench_figure`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["add_json_argument", "add_png_argument", "emit", "format_table", "machine_info", "progress",
           "write_figure"]


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--json [PATH]``: write results as JSON (stdout when PATH is '-' or omitted)."""
    parser.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                        help="write results as JSON to PATH ('-' or no value: stdout, table suppressed)")


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:.3g}"
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def format_table(
    rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None, title: str = ""
) -> str:
    """Render ``rows`` (dicts) as an aligned text table with the given column order."""
    cols = list(columns or (rows[0].keys() if rows else []))
    cells = [[_cell(r.get(c)) for c in cols] for r in rows]
    widths = [max([len(c)] + [len(row[k]) for row in cells]) for k, c in enumerate(cols)]
    lines = [title] if title else []
    lines.append("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)


def machine_info() -> dict[str, Any]:
    """Where the figures were measured (goes into every JSON report)."""
    import os

    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count()}


def emit(result: dict[str, Any], table: str, json_target: str | None) -> None:
    """Print ``table`` (unless JSON goes to stdout) and write ``result`` as JSON if asked."""
    result = {**result, "machine": machine_info()}
    if json_target in (None, ""):
        print(table)
        return
    text = json.dumps(result, indent=2, default=float)
    if json_target == "-":
        print(text)
    else:
        print(table)
        with open(json_target, "w") as f:
            f.write(text + "\n")
        print(f"wrote {json_target}", file=sys.stderr)


def add_png_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--png OUT``: draw ``what`` with matplotlib (the ``plot`` extra)."""
    parser.add_argument("--png", metavar="OUT", default=None, help=f"draw {what} (needs matplotlib)")


@contextlib.contextmanager
def progress(description: str, total: float | None, json_target: str | None) -> Iterator[Callable[..., None]]:
    """A progress bar on stderr (`service.progress`), quiet with ``--json`` or without a terminal."""
    from service.progress import interactive
    from service.progress import progress as bar

    with bar(description, total, enabled=interactive(json_target is not None)) as advance:
        yield advance


def write_figure(path: str | None, png: Callable[[], bytes]) -> None:
    """Write the PNG ``png()`` makes to ``path`` (nothing without a path); the message goes to stderr."""
    if not path:
        return
    data = png()
    with open(path, "wb") as f:
        f.write(data)
    print(f"wrote {path}", file=sys.stderr)
