"""MovingAI scenario files (``.map.scen``): start/goal pairs with optimal lengths.

Format (movingai.com/benchmarks/formats.html): a first line ``version 1``
(``version 1.0`` also occurs), then one scenario a line, nine fields
separated by tabs (or any whitespace)::

    bucket  map  map_width  map_height  start_x  start_y  goal_x  goal_y  optimal_length

MovingAI cell (x, y) is lodestar cell (i, j) unchanged (docs/architecture.md section 2).
The optimal lengths assume 8-connected moves costing 1 and sqrt(2) with no
corner cutting, the rules of `planning.astar.plan`.

References
----------
N. Sturtevant, "Benchmarks for Grid-Based Pathfinding", IEEE Trans. Comput.
Intell. AI Games 4(2):144-148, 2012, doi:10.1109/TCIAIG.2012.2197681.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from planning.errors import InvalidRequest

__all__ = ["Scenario", "hardest", "load_scenarios", "parse_scenarios"]


@dataclass(frozen=True)
class Scenario:
    """One MovingAI scenario.

    Attributes
    ----------
    index : int
        Position in the file, 0-based (the first scenario line is 0).
    bucket : int
        The file's bucket, floor(optimal / 4) in the published sets.
    map : str
        Map file name as written in the scenario file.
    width, height : int
        Map size [cells] as written in the scenario file.
    start, goal : tuple of int
        Cells (i, j) = MovingAI (x, y).
    optimal : float
        Optimal path length [cells] given by the file.
    """

    index: int
    bucket: int
    map: str
    width: int
    height: int
    start: tuple[int, int]
    goal: tuple[int, int]
    optimal: float


def parse_scenarios(text: str, *, source: str = "scenarios") -> list[Scenario]:
    """Parse the text of a ``.map.scen`` file.

    Parameters
    ----------
    text : str
        File contents (LF or CRLF line endings).
    source : str
        Name used in error messages.

    Returns
    -------
    list of Scenario
        In file order.

    Raises
    ------
    InvalidRequest
        The version line is missing, or a line has not nine fields of the right types.

    Examples
    --------
    >>> s = parse_scenarios("version 1\\n0\\tm.map\\t4\\t3\\t0\\t0\\t3\\t2\\t3.82842712\\n")
    >>> s[0].start, s[0].goal, s[0].optimal
    ((0, 0), (3, 2), 3.82842712)
    """
    lines = text.splitlines()
    if not lines or not lines[0].strip().lower().startswith("version"):
        raise InvalidRequest(f"{source}: first line must be 'version 1', got {lines[0][:40]!r}"
                             if lines else f"{source}: file is empty")
    out: list[Scenario] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split("\t") if line.count("\t") == 8 else line.split()
        if len(f) != 9:
            raise InvalidRequest(f"{source}: line {n} has {len(f)} fields, expected 9: {line[:60]!r}")
        try:
            b, w, h, sx, sy, gx, gy = (int(f[k]) for k in (0, 2, 3, 4, 5, 6, 7))
            opt = float(f[8])
        except ValueError as exc:
            raise InvalidRequest(f"{source}: line {n}: bad number in {line[:60]!r}") from exc
        if not math.isfinite(opt) or opt < 0:
            raise InvalidRequest(f"{source}: line {n}: optimal length {f[8]!r} is not a number >= 0")
        out.append(Scenario(len(out), b, f[1].strip(), w, h, (sx, sy), (gx, gy), opt))
    return out


def load_scenarios(path: str | os.PathLike) -> list[Scenario]:
    """Read a MovingAI ``.map.scen`` file; see `parse_scenarios`.

    Raises
    ------
    InvalidRequest
        The file cannot be read or is malformed.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InvalidRequest(f"cannot read scenario file {str(p)!r}: {exc.strerror or exc}") from exc
    return parse_scenarios(text, source=str(p))


def hardest(scenarios: list[Scenario], n: int) -> list[Scenario]:
    """The ``n`` scenarios with the largest optimal length (ties: file order), in that order.

    >>> s = parse_scenarios("version 1\\n" + "".join(
    ...     f"0\\tm\\t9\\t9\\t0\\t0\\t{k}\\t0\\t{k}\\n" for k in (2, 5, 3)))
    >>> [x.optimal for x in hardest(s, 2)]
    [5.0, 3.0]
    """
    return sorted(scenarios, key=lambda s: (-s.optimal, s.index))[: max(0, int(n))]
