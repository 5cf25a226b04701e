"""Admission control of the controller node: bounded intake between Zenoh and the tick, fair planning.

Whatever arrives over Zenoh, one tick of `service.node.ControllerNode` does a
bounded amount of work. The node's limits (`NodeOptions`, settings
``LODESTAR_MAX_ROBOTS``, ``LODESTAR_GOAL_BUDGET``, ``LODESTAR_NO_POSE_TIMEOUT_S``,
``LODESTAR_FORGET_AFTER_S``) use the two structures of this module:

- `GoalIntake`: the goals waiting to be taken by a tick, at most one per key
  (the newest payload wins). Zenoh samples carry no trustworthy sender id, so
  the *source* of a goal is its key, i.e. its robot: one goal per robot and
  tick, and a global budget of goals per tick. Goals for robots the node
  already knows are taken first, the others in arrival order; the backlog of
  goals for unknown robots is bounded (``capacity``), one more is refused and
  counted (the sender re-sends: `lodestar fleet` does every second).
- `PlanQueue`: the global plans waiting for the planner thread, at most one per
  robot (a newer goal replaces its robot's pending job), robots the node has
  already served first, then the others in order of submission. Plans are only
  ever submitted for robots that send poses, so goals from robots that never
  send one cost no planning, and a flood of new robots never delays the plan of
  a robot that is already driving.

Both are plain thread-safe containers (one lock or condition each); the node
holds the policy (what is known, what is served).
"""

from __future__ import annotations

import collections
import threading
from typing import Generic, TypeVar

__all__ = ["MAX_FORGETS_PER_SWEEP", "MAX_NEW_KEYS_PER_TICK", "MAX_NEW_ROBOTS_PER_TICK", "MAX_PLANS_PER_TICK",
           "MAX_TRACK_SOURCES", "MAX_TRACKS", "GoalIntake", "PlanQueue"]

#: Batched-pose (fleet) and track-source keys the node has not seen before, accepted per tick; more
#: are dropped and counted (reason ``too_many_keys``). Known keys are always accepted.
MAX_NEW_KEYS_PER_TICK = 16
#: Robots a tick starts serving at most (declares their command publisher and liveliness token); a
#: robot beyond stays waiting and its next pose tries again.
MAX_NEW_ROBOTS_PER_TICK = 50
#: Finished plans a tick applies at most (set the path, publish path and status); the rest wait.
MAX_PLANS_PER_TICK = 50
#: Silent robots forgotten per sweep (four sweeps a second: 100/s) at most; the rest go at the next sweeps.
MAX_FORGETS_PER_SWEEP = 25
#: Track sources held at once, and tracks over all sources (a source that would exceed either is
#: dropped and counted, reason ``too_many_tracks``): the controller step's obstacle count is bounded.
MAX_TRACK_SOURCES = 256
MAX_TRACKS = 4096

T = TypeVar("T")


class GoalIntake(Generic[T]):
    """Goals between the Zenoh callbacks and the tick: newest per key, known robots first, bounded.

    Parameters
    ----------
    capacity : int
        Most goals for *unknown* robots held at once. Goals for known robots
        are bounded by the number of robots the node holds.

    Examples
    --------
    >>> g = GoalIntake(capacity=2)
    >>> g.offer("a", 1, known=False), g.offer("b", 2, known=False), g.offer("c", 3, known=False)
    (True, True, False)
    >>> g.offer("z", 9, known=True), g.offer("a", 4, known=False)
    (True, True)
    >>> g.take(2), g.take(5), len(g)
    ([('z', 9), ('a', 4)], [('b', 2)], 0)
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._lock = threading.Lock()
        self._known: collections.OrderedDict[str, T] = collections.OrderedDict()
        self._other: collections.OrderedDict[str, T] = collections.OrderedDict()

    def __contains__(self, key: str) -> bool:
        return key in self._known or key in self._other

    def __len__(self) -> int:
        return len(self._known) + len(self._other)

    def offer(self, key: str, item: T, *, known: bool) -> bool:
        """Keep ``item`` as the newest goal of ``key``; False if the backlog of unknown robots is full."""
        with self._lock:
            if key in self._known:
                self._known[key] = item
            elif known:
                self._other.pop(key, None)
                self._known[key] = item
            elif key in self._other or len(self._other) < self.capacity:
                self._other[key] = item
            else:
                return False
            return True

    def take(self, budget: int) -> list[tuple[str, T]]:
        """Remove and return up to ``budget`` goals: known robots' first, each class oldest first."""
        out: list[tuple[str, T]] = []
        with self._lock:
            for d in (self._known, self._other):
                while d and len(out) < budget:
                    out.append(d.popitem(last=False))
        return out

    def clear(self) -> None:
        with self._lock:
            self._known.clear()
            self._other.clear()


class PlanQueue(Generic[T]):
    """Pending plan jobs: one per robot (the newest replaces), served robots first, FIFO within a class.

    `get` blocks until a job is there or the queue is closed (then it returns None).

    Examples
    --------
    >>> q = PlanQueue()
    >>> q.put("new1", "a"); q.put("new2", "b"); q.put("old", "c", priority=True); q.put("new1", "d")
    >>> [q.get(), q.get(), q.get(), len(q)]
    ['c', 'b', 'd', 0]
    """

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._first: collections.OrderedDict[str, T] = collections.OrderedDict()
        self._rest: collections.OrderedDict[str, T] = collections.OrderedDict()
        self._closed = False

    def __len__(self) -> int:
        return len(self._first) + len(self._rest)

    def put(self, robot: str, job: T, *, priority: bool = False) -> None:
        """Queue ``job`` as ``robot``'s only pending plan (a pending older one is discarded)."""
        with self._cv:
            self._first.pop(robot, None)
            self._rest.pop(robot, None)
            (self._first if priority else self._rest)[robot] = job
            self._cv.notify()

    def discard(self, robot: str) -> None:
        """Forget ``robot``'s pending job, if any."""
        with self._cv:
            self._first.pop(robot, None)
            self._rest.pop(robot, None)

    def get(self, timeout: float | None = None) -> T | None:
        """The next job (served robots first); None once closed or after ``timeout`` seconds."""
        with self._cv:
            if not self._cv.wait_for(lambda: self._closed or self._first or self._rest, timeout):
                return None
            if self._closed:
                return None
            d = self._first if self._first else self._rest
            return d.popitem(last=False)[1]

    def close(self) -> None:
        """Wake every waiting `get` with None; later gets return None at once."""
        with self._cv:
            self._closed = True
            self._first.clear()
            self._rest.clear()
            self._cv.notify_all()

    def reopen(self) -> None:
        with self._cv:
            self._closed = False

