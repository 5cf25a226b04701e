"""Which controller worker owns which robot: rendezvous (highest-random-weight) hashing.

Thaler and Ravishankar, "Using name-based mappings to increase hit rates", IEEE/ACM Trans. Networking 6(1),
1998. Every party that knows the same set of live worker ids (through Zenoh liveliness tokens) computes the
same owner for every robot, with no coordinator; adding or removing a worker moves only that worker's share
of the robots. Controller workers use it to decide whom they command, robots (simulated robots, fleets) to
decide whose commands they follow: one rule, one module.

The weight of (robot, worker) is the first 8 bytes of BLAKE2b over ``group/worker/robot``, so it is stable
across processes, machines and Python versions (unlike `hash`). Pure Python, no Zenoh import.

Examples
--------
>>> owner("r1", ["w1", "w2", "w3"]) in {"w1", "w2", "w3"}
True
>>> owner("r1", ["w2", "w1"]) == owner("r1", ["w1", "w2"])
True
>>> owner("r1", []) is None
True
"""

from __future__ import annotations

from collections.abc import Iterable
from hashlib import blake2b

__all__ = ["owner", "owners", "weight"]


def weight(robot: str, worker: str, group: str = "") -> int:
    """The rendezvous weight of ``worker`` for ``robot`` in worker group ``group``: a 64-bit integer."""
    h = blake2b(f"{group}/{worker}/{robot}".encode(), digest_size=8)
    return int.from_bytes(h.digest(), "big")


def owner(robot: str, workers: Iterable[str], group: str = "") -> str | None:
    """The worker of ``workers`` that owns ``robot`` (highest weight; ties by worker id), None if none."""
    best: tuple[int, str] | None = None
    for w in workers:
        key = (weight(robot, w, group), w)
        if best is None or key > best:
            best = key
    return None if best is None else best[1]


def owners(robots: Iterable[str], workers: Iterable[str], group: str = "") -> dict[str, str]:
    """``{robot: owner}`` for every robot (empty if there are no workers)."""
    ws = sorted(set(workers))
    if not ws:
        return {}
    return {r: owner(r, ws, group) for r in robots}  # type: ignore[misc]
