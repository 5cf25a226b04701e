"""The jam rule's progress tracks, one per robot, as arrays (`planning.traffic.jams`, issue 10).

A robot's track is its progress towards its goal since its last progress: the best straight distance and
the least route length left, the position and time of the last progress, the seconds a walker held it
up since, the route it was measured on and its position at the rule's previous step. The rule measures
the whole fleet's progress on these arrays in one compiled pass
(`planning.traffic._jam_kernels.track_progress`, called by `JamRule._progress_of`); the rest of the rule
reads one robot's track through a `TrackView`. World frame; metres and seconds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ProgressTracks", "TrackView"]


class ProgressTracks:
    """Every robot's progress track as arrays, one slot per robot id (kept for the robot's life: a new goal
    makes a new track in the same slot), so that `planning.traffic.jams.JamRule.step` measures the whole
    fleet's progress in a few array operations instead of a Python loop over its tracks. A mapping robot
    -> track for the rest of the rule (`get`, ``[]``, `pop`, iteration over the robots with a track): the
    track given is a `TrackView` that reads and writes the arrays."""

    __slots__ = ("slot", "ids", "has", "goal", "best", "ref", "t", "t_restart", "route", "left", "last",
                 "held", "popped", "_rows_key", "_rows")

    def __init__(self) -> None:
        self.slot: dict[str, int] = {}     # robot -> its slot
        self.ids: list[str] = []           # slot -> robot
        self.has = np.zeros(0, np.bool_)   # the slot's robot has a track
        # the track's goal [m], position at its last progress [m] and at the rule's previous step (motion:
        # who approaches) [m]
        self.goal, self.ref, self.last = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
        # best straight distance to the goal since the last progress [m], when that was and when the robot
        # was last re-planned for a jam [s]
        self.best, self.t, self.t_restart = np.zeros(0), np.zeros(0), np.zeros(0)
        # least route length left to the goal since the last progress [m]; seconds held up by a walker
        # since then (its clock stopped)
        self.left, self.held = np.zeros(0), np.zeros(0)
        self.route: list = []              # the route ``left`` was measured on (a new one: measured afresh)
        self.popped = 0                    # tracks dropped so far (their routes with them)
        self._rows_key: tuple = ()         # (the robots' list, how many slots) of ``_rows``
        self._rows = np.zeros(0, np.int64)

    def rows(self, ids: list[str]) -> np.ndarray:
        """The slots (N,) int64 of robots ``ids`` (new robots get one, without a track), kept while
        ``ids`` is the same list object and no slot was added."""
        key = self._rows_key
        if key and key[0] is ids and key[1] == len(self.ids):
            return self._rows
        new = [r for r in ids if r not in self.slot]
        if new:
            n0, n = len(self.ids), len(self.ids) + len(new)
            for k, r in enumerate(new):
                self.slot[r] = n0 + k
            self.ids += new
            self.route += [None] * len(new)
            grow = n - n0
            self.has = np.concatenate([self.has, np.zeros(grow, np.bool_)])
            for name in ("goal", "ref", "last"):
                setattr(self, name, np.concatenate([getattr(self, name), np.zeros((grow, 2))]))
            for name in ("best", "t", "left", "held"):
                setattr(self, name, np.concatenate([getattr(self, name), np.zeros(grow)]))
            self.t_restart = np.concatenate([self.t_restart, np.full(grow, -np.inf)])
        self._rows = np.asarray([self.slot[r] for r in ids], np.int64)
        self._rows_key = (ids, len(self.ids))
        return self._rows

    def get(self, robot: str, default=None):
        k = self.slot.get(robot)
        return TrackView(self, k) if k is not None and self.has[k] else default

    def __getitem__(self, robot: str) -> TrackView:
        got = self.get(robot)
        if got is None:
            raise KeyError(robot)
        return got

    def __contains__(self, robot: str) -> bool:
        k = self.slot.get(robot)
        return k is not None and bool(self.has[k])

    def __iter__(self):
        has = self.has
        return iter([r for r, k in self.slot.items() if has[k]])

    def pop(self, robot: str, default=None):
        got = self.get(robot)
        if got is None:
            return default
        self.has[got.k] = False
        self.route[got.k] = None
        self.popped += 1
        return got


def _field(name: str, pair: bool = False):
    def get(self):
        v = getattr(self.store, name)[self.k]
        return v if pair else float(v)

    def put(self, value) -> None:
        getattr(self.store, name)[self.k] = value

    return property(get, put)


class TrackView:
    """One robot's track in a `ProgressTracks` (its fields; the (2,) ones as views of the arrays)."""

    __slots__ = ("store", "k")

    def __init__(self, store: ProgressTracks, k: int) -> None:
        self.store, self.k = store, k

    goal = _field("goal", True)
    ref = _field("ref", True)
    last = _field("last", True)
    best = _field("best")
    t = _field("t")
    t_restart = _field("t_restart")
    left = _field("left")
    held = _field("held")

    @property
    def route(self):
        return self.store.route[self.k]

    @route.setter
    def route(self, value) -> None:
        self.store.route[self.k] = value
