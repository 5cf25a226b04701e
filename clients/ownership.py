"""Which controller worker owns which robot: rendezvous (highest-random-weight) hashing.

Thaler and Ravishankar, "Using name-based mappings to increase hit rates", IEEE/ACM Trans. Networking 6(1),
1998. Every party that knows the same set of live worker ids (through Zenoh liveliness tokens) computes the
same owner for every robot, with no coordinator; adding or removing a worker moves only that worker's share
of the robots. Controller workers use it to decide whom they command, robots (simulated robots, fleets) to
decide whose commands they follow: one rule, one module.

Workers announce themselves with liveliness tokens ``lodestar/alive/controller/[{group}/]{worker}``
(`alive_key`); the default group ``""`` keeps the one-segment key of a single controller.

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

from clients import protocol as wire

__all__ = ["alive_key", "owner", "owners", "parse_alive_key", "watch_key", "weight"]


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


def alive_key(worker: str, group: str = "") -> str:
    """The liveliness key of ``worker`` in ``group``: ``lodestar/alive/controller/[{group}/]{worker}``."""
    if not group:
        return wire.alive_controller_key(worker)
    group = wire.check_id(group, "workers group")
    return f"{wire.ALIVE_CONTROLLER_PREFIX}/{group}/{wire.check_id(worker, 'node id')}"


def watch_key(group: str = "") -> str:
    """The key expression of every worker token of ``group`` (one segment per worker, groups apart)."""
    if not group:
        return wire.ALIVE_CONTROLLER_SUB
    return f"{wire.ALIVE_CONTROLLER_PREFIX}/{wire.check_id(group, 'workers group')}/*"


def parse_alive_key(key: str) -> tuple[str, str] | None:
    """``(group, worker)`` of a controller token ``lodestar/alive/controller/[{group}/]{worker}``.

    A key with one segment after the prefix is in the default group ``""``; anything else (not under
    the prefix, empty, or more than two segments) is None.
    """
    head = wire.ALIVE_CONTROLLER_PREFIX + "/"
    if not key.startswith(head):
        return None
    parts = key[len(head):].split("/")
    if len(parts) == 1 and parts[0]:
        return "", parts[0]
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1]
    return None
