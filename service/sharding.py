"""Which robots one controller worker serves: live membership of its group and the goals of the others.

Several controller workers (``lodestar serve``'s node, ``lodestar controller --connect ...``) share a fleet
with no coordinator. Each declares a liveliness token ``lodestar/alive/controller/[{group}/]{worker}`` (the
default group ``""`` keeps the one-segment key of a single node) and watches the tokens of its group with a
liveliness subscriber *with history*, so it sees the same membership as every other worker and every robot
(``clients.command_filter`` on the robot side). A robot belongs to the worker that
`clients.ownership.owner` names among the live workers (rendezvous hashing: a worker that joins or leaves
moves only its own share). One rule, on both sides.

`Shard` holds that view for one worker:

- the live workers of the group (the liveliness callback runs on a Zenoh thread: it only updates a set under
  a lock and bumps `version`; the tick thread re-deals robots when the version moved);
- whether the worker may command: its token is declared (*active*) and it is not *suspended* (a worker
  whose tick loop stopped for a lease, e.g. SIGSTOP, may already have been replaced; it commands nothing
  until it has re-read the membership, see `service.node`);
- the *shelf*: the last goal of every robot owned by another worker (goals are rare and small: a few hundred
  bytes per robot). When an owner vanishes the survivors take its robots over from the shelf at once,
  without waiting for the robots to re-send their goals (they do too, on every membership change: that
  second path covers a worker started after the goal). Poses of shelved robots never reach this worker
  while other workers are alive: it subscribes to its own robots' pose keys only
  (``service.node_intake.PoseSubscriptions``). The shelf is bounded (oldest goal out).

Examples
--------
>>> s = Shard("w1")
>>> s.token_key, s.watch_key
('lodestar/alive/controller/w1', 'lodestar/alive/controller/*')
>>> s.join("w2"); sorted(s.workers())
['w1', 'w2']
>>> owned = [r for r in ("a", "b", "c", "d") if s.owns(r)]
>>> Shard("w1", "east").token_key
'lodestar/alive/controller/east/w1'
"""

from __future__ import annotations

import collections
import math
import re
import struct
import threading
from typing import Any

import numpy as np

from clients import ownership
from clients import protocol as wire
from clients.ownership import alive_key, parse_alive_key, watch_key

__all__ = ["PEERS_PREFIX", "PEERS_SUB", "Shard", "alive_key", "decode_peers", "encode_peers",
           "parse_alive_key", "watch_key"]

#: ``lodestar/peers/{worker}``: a worker's robots, once per tick, for the other workers of its group.
PEERS_PREFIX = "lodestar/peers"
PEERS_SUB = PEERS_PREFIX + "/*"
_PEERS_MAGIC = b"LPR1"
_IDS_RE = re.compile(rb"[A-Za-z0-9_-]{1,64}(?:\n[A-Za-z0-9_-]{1,64})*")  # N of them, newline-joined
_PEERS_HEAD = struct.Struct("<dII")  # t [s, sender's clock], N robots, byte length of the ids


def encode_peers(t: float, ids: list[str], rows: np.ndarray) -> bytes:
    """A worker's robots as one binary message: ``LPR1``, ``<dII`` (t, N, ids length), the ids joined by
    newlines (UTF-8), then N x 5 little-endian float64 rows ``[x, y, vx, vy, radius]`` (world frame: m,
    m/s, m). Binary because every worker decodes every other worker's message every tick."""
    raw = "\n".join(ids).encode()
    body = np.ascontiguousarray(rows, dtype="<f8").reshape(len(ids), 5)
    return _PEERS_MAGIC + _PEERS_HEAD.pack(float(t), len(ids), len(raw)) + raw + body.tobytes()


def decode_peers(payload: bytes) -> tuple[float, list[str], np.ndarray]:
    """``(t, ids, rows)`` of an `encode_peers` message; raises `clients.protocol.ProtocolError`."""
    b = bytes(payload)
    if b[:4] != _PEERS_MAGIC or len(b) < 4 + _PEERS_HEAD.size:
        raise wire.ProtocolError("peers: not an LPR1 message")
    t, n, m = _PEERS_HEAD.unpack_from(b, 4)
    off = 4 + _PEERS_HEAD.size
    if len(b) != off + m + 40 * n:
        raise wire.ProtocolError(f"peers: header says {n} robots and {m} bytes of ids, the message has "
                                 f"{len(b)} bytes")
    raw = b[off:off + m]
    if n and _IDS_RE.fullmatch(raw) is None:  # one C pass over all ids (ASCII by the pattern)
        raise wire.ProtocolError("peers: bad robot ids")
    ids = raw.decode("ascii").split("\n") if n else []
    if len(ids) != n:
        raise wire.ProtocolError("peers: bad robot ids")
    rows = np.frombuffer(b, dtype="<f8", count=5 * n, offset=off + m).reshape(n, 5).astype(np.float64)
    if not (math.isfinite(t) and np.isfinite(rows).all() and (rows[:, 4] > 0).all()):
        raise wire.ProtocolError("peers: a number is not finite (or a radius not > 0)")
    return t, ids, rows

#: Goals of other workers' robots kept per worker by default.
SHELF_SIZE = 20_000


class Shard:
    """One worker's view of its group: live workers, the robots it owns, the goals of the others.

    Parameters
    ----------
    worker : str
        This worker's id (``NodeOptions.node_id``).
    group : str
        Workers group (``--workers-group``; ``""``: the default group).
    shelf_size : int
        Goals of other workers' robots kept at most (oldest out).
    """

    def __init__(self, worker: str, group: str = "", *, shelf_size: int = SHELF_SIZE) -> None:
        self.worker = worker
        self.group = group
        self.token_key = alive_key(worker, group)
        self.watch_key = watch_key(group)
        self._lock = threading.Lock()
        self._live: set[str] = set()
        self._version = 0
        self._owners: dict[str, bool] = {}
        self._owners_version = -1
        self._workers_sorted: list[str] = [worker]
        #: robot -> its last goal (`clients.protocol.Goal`), for robots another worker owns
        self.shelf: collections.OrderedDict[str, Any] = collections.OrderedDict()
        self.shelf_size = int(shelf_size)
        #: False while the worker's token is withdrawn (the tick watchdog found the tick stalled)
        self.active = True
        #: True from a stall of about a lease until the membership was read again
        self.suspended = False

    # -- membership (any thread) ------------------------------------------------------

    @property
    def version(self) -> int:
        """Bumped on every membership change (read without the lock: an int)."""
        return self._version

    def on_alive(self, sample: Any) -> None:
        """Liveliness callback (Zenoh thread): a worker token of any group appeared or vanished."""
        parsed = parse_alive_key(str(sample.key_expr))
        if parsed is None or parsed[0] != self.group:
            return
        if str(sample.kind).upper().endswith("DELETE"):
            self.leave(parsed[1])
        else:
            self.join(parsed[1])

    def join(self, worker: str) -> None:
        with self._lock:
            if worker not in self._live:
                self._live.add(worker)
                self._version += 1

    def leave(self, worker: str) -> None:
        with self._lock:
            if worker in self._live:
                self._live.discard(worker)
                self._version += 1

    def reset(self, workers: set[str]) -> None:
        """Replace the membership by ``workers`` (re-read after a suspension)."""
        with self._lock:
            self._live = set(workers)
            self._version += 1

    def workers(self) -> frozenset[str]:
        """The workers robots are dealt among: the live ones and this worker."""
        with self._lock:
            return frozenset(self._live | {self.worker})

    def others(self) -> frozenset[str]:
        """Live workers other than this one."""
        with self._lock:
            return frozenset(self._live - {self.worker})

    # -- ownership (tick thread) ------------------------------------------------------

    def owns(self, robot: str) -> bool:
        """Whether this worker owns ``robot`` under the current membership (cached per version)."""
        v = self._version
        if v != self._owners_version:
            self._owners.clear()
            self._workers_sorted = sorted(self.workers())
            self._owners_version = v
        got = self._owners.get(robot)
        if got is None:
            ws = self._workers_sorted
            got = len(ws) == 1 or ownership.owner(robot, ws, self.group) == self.worker
            if len(self._owners) > 4 * self.shelf_size:
                self._owners.clear()
            self._owners[robot] = got
        return got

    def owner(self, robot: str) -> str | None:
        """The owner of ``robot`` among `workers`."""
        return ownership.owner(robot, self.workers(), self.group)

    # -- the shelf (tick thread; the intake thread only reads membership) ---------------

    def shelve(self, robot: str, goal: Any) -> None:
        """Keep ``goal`` as ``robot``'s last goal (another worker serves it)."""
        shelf = self.shelf
        shelf[robot] = goal
        shelf.move_to_end(robot)
        while len(shelf) > self.shelf_size:
            shelf.popitem(last=False)
