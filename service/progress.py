"""Progress bars for long commands, on stderr, only where a person watches.

A bar is drawn (with rich) only when both stdout and stderr are terminals and
the command was not asked for JSON; otherwise every call is a no-op, so piped,
logged or ``--json`` runs print nothing extra, and nothing at all goes to stdout.

Examples
--------
>>> with progress("runs", total=3, enabled=False) as advance:
...     for _ in range(3):
...         advance()
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator

__all__ = ["interactive", "progress", "timed_progress"]


def interactive(json_output: bool | str | None = False) -> bool:
    """True when a progress bar may be drawn: no JSON asked, stdout and stderr are terminals.

    ``LODESTAR_PROGRESS=0`` turns bars off, ``=1`` forces them on stderr (for screenshots and tests).
    """
    forced = os.environ.get("LODESTAR_PROGRESS", "").strip().lower()
    if forced in ("0", "false", "no", "off"):
        return False
    if json_output:
        return False
    if forced in ("1", "true", "yes", "on"):
        return True
    return sys.stdout.isatty() and sys.stderr.isatty()


@contextlib.contextmanager
def progress(description: str, total: float | None, *, enabled: bool) -> Iterator[Callable[..., None]]:
    """A progress bar on stderr; yields ``advance(n=1, description=None)``.

    Parameters
    ----------
    description : str
        What is counted ("scenario runs", "maps").
    total : float or None
        Units of work in all; None: an open-ended counter.
    enabled : bool
        Draw it (see `interactive`); False yields a no-op.
    """
    if not enabled:
        yield lambda n=1, description=None: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TimeElapsedColumn(), TimeRemainingColumn(),
                   console=Console(file=sys.stderr, force_terminal=True), transient=True)
    with bar:
        task = bar.add_task(description, total=total)

        def advance(n: float = 1, description: str | None = None) -> None:
            if description is None:
                bar.advance(task, n)
            else:
                bar.update(task, advance=n, description=description)

        yield advance


@contextlib.contextmanager
def timed_progress(description: str, total_s: float, *,
                   enabled: bool) -> Iterator[Callable[[float, str], None]]:
    """A bar over a run's time [s]; yields ``update(elapsed_s, text)`` (``text`` replaces the description)."""
    with progress(description, total_s, enabled=enabled) as advance:
        done = [0.0]

        def update(elapsed_s: float, text: str) -> None:
            step = max(0.0, min(float(elapsed_s), total_s) - done[0])
            done[0] += step
            advance(step, description=text)

        yield update
