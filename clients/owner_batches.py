"""Per-owner batches: a batched fleet sends each controller worker only the poses of the robots it owns.

A fleet publishing one `clients.protocol.BatchedPoses` for all its robots on ``lodestar/poses/{fleet}`` makes
every worker of a sharded group receive and decode the whole fleet each tick, then drop what it does not own
(1000 robots at 20 Hz: 2 workers served 0.52x, 3 workers 0.41x the robots per worker CPU-second of one). With
per-owner batches the fleet watches the workers' liveliness tokens (as its robots do to follow their owner,
`clients.command_filter`), computes each robot's owner with `clients.ownership.owners` (the rule the workers
use) and publishes one batch per live worker on ``lodestar/poses/{fleet}/[{group}/]{worker}``
(`clients.protocol.owner_poses_key`), which that worker alone subscribes to. No worker known (none started
yet, or membership not watched): the one shared batch on ``lodestar/poses/{fleet}``, heard by every worker.

Membership changes
------------------
The split is recomputed when the set of live workers changes (O(robots x workers) weights, once). The fleet
and the workers learn of a change through the same liveliness tokens, a few milliseconds apart, in no fixed
order; so that a robot in transit loses no more than a tick:

- *a worker leaves* (killed: its token vanishes within ms; hung: after the 1 s lease): its robots go to their
  new owners from the next publication. A survivor that has not yet dealt ignores those rows for that tick
  (it holds no goal for them), then takes them over from its shelf and serves them from the next one;
- *a worker joins*: a robot that moves to it is still sent to its previous owner as well for `GRACE_S`
  (the previous owner may not have seen the new token yet and still commands the robot; once it has, it holds
  no goal for it and ignores the row). The robots follow only their owner's commands either way.

Pure Python and numpy; Zenoh is reached only through the session object handed to `OwnerBatchPublisher`.

Examples
--------
>>> import numpy as np
>>> split = OwnerSplit("east", ["r1", "r2", "r3", "r4"])
>>> split.plan(frozenset(), now=0.0)                       # no worker known: the shared key, every row
[('lodestar/poses/east', array([0, 1, 2, 3]))]
>>> plan = split.plan(frozenset({"w1", "w2"}), now=0.0)
>>> sorted(k for k, _ in plan)
['lodestar/poses/east/w1', 'lodestar/poses/east/w2']
>>> sorted(np.concatenate([rows for _, rows in plan]).tolist())  # each robot to exactly one worker
[0, 1, 2, 3]
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from clients import ownership
from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)

__all__ = ["GRACE_S", "OwnerBatchPublisher", "OwnerSplit"]

#: After a membership change, a robot whose owner changed is also sent to its previous owner (if alive) for
#: this long [s]: longer than the few ms between the fleet and a worker seeing the same token change, and
#: than one 20 Hz tick, so the old owner keeps its pose until it has handed the robot over.
GRACE_S = 0.25


class OwnerSplit:
    """Which rows of a fleet's batch go to which worker's key, under the live membership.

    Parameters
    ----------
    fleet : str
        The fleet id (``lodestar/poses/{fleet}``).
    ids : sequence of str
        The fleet's robot ids, in the order of its pose rows.
    group : str
        The controllers' worker group (``""``: the default group).
    grace_s : float
        How long [s] a robot that moved to another worker is still sent to the previous one (`GRACE_S`).
    """

    def __init__(self, fleet: str, ids: Sequence[str], *, group: str = "", grace_s: float = GRACE_S) -> None:
        self.fleet = P.check_id(fleet, "fleet id")
        self.ids = tuple(ids)
        self.group = group
        self.grace_s = float(grace_s)
        self.shared_key = P.poses_key(fleet)
        self._workers: frozenset[str] | None = None
        self._owner: np.ndarray = np.zeros(0, dtype=object)  # worker id per row under the current split
        self._plan: list[tuple[str, np.ndarray]] = []
        self._grace: list[tuple[str, np.ndarray]] = []  # the previous owners' extra rows until _grace_until
        self._grace_until = -np.inf
        #: how many times the split was recomputed (membership changes seen)
        self.changes = 0

    def key(self, worker: str) -> str:
        """The key of ``worker``'s batch: ``lodestar/poses/{fleet}/[{group}/]{worker}``."""
        return P.owner_poses_key(self.fleet, worker, self.group)

    def owner_of(self) -> dict[str, str]:
        """``{robot: worker}`` under the current split (empty while no worker is known)."""
        return dict(zip(self.ids, self._owner.tolist(), strict=True)) if self._workers else {}

    def plan(self, workers: Iterable[str], *, now: float) -> list[tuple[str, np.ndarray]]:
        """``[(key, row indices)]`` to publish at monotonic time ``now`` [s] for the live ``workers``.

        One entry per live worker that owns at least one robot (rows in fleet order), plus, for `grace_s`
        after a change, the previous owners' entries for the robots they lost (merged into their own entry
        if they still own some). No worker: one entry, the shared key with every row.
        """
        ws = frozenset(workers)
        if ws != self._workers:
            self._recompute(ws, now)
        if now < self._grace_until:
            return self._merged()
        return self._plan

    def _recompute(self, ws: frozenset[str], now: float) -> None:
        old, old_ws = self._owner, self._workers
        self._workers = ws
        self.changes += 1
        n = len(self.ids)
        if not ws:
            self._owner = np.zeros(0, dtype=object)
            self._plan = [(self.shared_key, np.arange(n))]
            self._grace, self._grace_until = [], -np.inf
            return
        got = ownership.owners(self.ids, ws, self.group)
        owner = np.array([got[r] for r in self.ids], dtype=object)
        self._owner = owner
        self._plan = [(self.key(w), np.flatnonzero(owner == w)) for w in sorted(ws)]
        self._plan = [(k, rows) for k, rows in self._plan if len(rows)]
        self._grace = []
        if old_ws and len(old) == n:  # robots that moved, to their previous owner if it is still alive
            moved = owner != old
            for w in sorted(old_ws & ws):
                rows = np.flatnonzero(moved & (old == w))
                if len(rows):
                    self._grace.append((self.key(w), rows))
        self._grace_until = now + self.grace_s if self._grace else -np.inf

    def _merged(self) -> list[tuple[str, np.ndarray]]:
        extra = dict(self._grace)
        out = [(k, np.union1d(rows, extra.pop(k)) if k in extra else rows) for k, rows in self._plan]
        return out + list(extra.items())


class OwnerBatchPublisher:
    """Publish a fleet's poses as per-owner batches on a Zenoh session (see the module docstring).

    Parameters
    ----------
    session : zenoh.Session
        An open session (the caller owns it and closes it).
    fleet, ids, group, grace_s
        As `OwnerSplit`.

    Notes
    -----
    One declared publisher per key in use, kept while its worker is alive and undeclared when it leaves;
    `close` undeclares them all.
    """

    def __init__(self, session: Any, fleet: str, ids: Sequence[str], *, group: str = "",
                 grace_s: float = GRACE_S) -> None:
        self.session = session
        self.split = OwnerSplit(fleet, ids, group=group, grace_s=grace_s)
        self._pubs: dict[str, Any] = {}
        self._changes = -1
        #: messages and rows published so far
        self.messages = 0
        self.rows = 0

    def publish(self, stamp: float, rows: np.ndarray, workers: Iterable[str], *, now: float,
                reply: str = "per_robot", binary: bool = False) -> int:
        """Publish ``rows`` (N x 5 ``[x, y, yaw, vx, vy]``, world frame, m, rad, m/s, in fleet order) stamped
        ``stamp`` (sender's clock [s]) to the owners among ``workers`` at monotonic ``now`` [s]; returns how
        many messages went out."""
        plan = self.split.plan(workers, now=now)
        if self.split.changes != self._changes:
            self._changes = self.split.changes
            self._retire({k for k, _ in plan} | {self.split.shared_key})
        ids = self.split.ids
        sent = 0
        for key, idx in plan:
            if len(idx) == len(ids):
                sub_ids, sub_rows = ids, rows
            else:
                sub_ids, sub_rows = tuple(ids[i] for i in idx.tolist()), rows[idx]
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self.session.declare_publisher(key)
            pub.put(P.BatchedPoses(stamp, sub_ids, sub_rows, reply).encode(binary=binary))
            sent += 1
            self.rows += len(idx)
        self.messages += sent
        return sent

    def _retire(self, keep: set[str]) -> None:
        for key in [k for k in self._pubs if k not in keep]:
            with contextlib.suppress(Exception):  # already gone with the session
                self._pubs.pop(key).undeclare()

    def close(self) -> None:
        """Undeclare every publisher (the session stays open)."""
        self._retire(set())
