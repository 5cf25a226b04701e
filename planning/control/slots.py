"""The capacity-sized per-robot store of the stateful controller (`RobotSlots`).

Robots live in slots (rows) of preallocated numpy columns, so a tick over thousands of robots costs a few
gathers and scatters, not a Python loop per robot. The columns are every field declared with
`planning.control.state.slot`: the robot's own fields of `RobotBatch` (radius, speed, path, ...) and the
carried `ControllerState`. Allocation, growth, reset, gather and scatter all iterate over those
declarations, so a new per-robot field is declared once.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planning.control.batch import RobotBatch
from planning.control.state import ControllerState, SlotSpec, slot_specs
from planning.errors import InvalidRequest

__all__ = ["RobotSlots"]

_ROBOT = slot_specs(RobotBatch)
_STATE = slot_specs(ControllerState)


class RobotSlots:
    """Per-robot columns for up to ``capacity`` robots; grows by doubling, widens paths as needed.

    Attributes
    ----------
    cols : dict of str to ndarray
        One array per declared field, first axis the slot; path columns (``"K"`` in the shape) are
        ``k`` waypoints wide.
    k : int
        Waypoints per path column (the longest path seen).
    """

    def __init__(self, capacity: int = 8) -> None:
        self.cols: dict[str, np.ndarray] = {}
        self._specs: dict[str, SlotSpec] = {**_ROBOT, **_STATE}
        self._slot: dict[str, int] = {}
        self._free: list[int] = []
        self._cap = 0
        self.k = 1
        self.version = 0  # bumped when the robot -> slot map changes
        self._last_ids: list[str] = []
        self._last_idx = np.zeros(0, np.int64)
        self._last_version = -1
        self._grow(capacity)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.cols[name]

    def _shape(self, s: SlotSpec) -> tuple[int, ...]:
        return tuple(self.k if d == "K" else d for d in s.shape)

    def _grow(self, cap: int) -> None:
        old = self._cap
        for name, s in self._specs.items():
            new = np.full((cap, *self._shape(s)), s.fill, dtype=s.dtype)
            if old:
                new[:old] = self.cols[name][:old]
            self.cols[name] = new
        self._free.extend(range(cap - 1, old - 1, -1))
        self._cap = cap

    def widen(self, k: int) -> None:
        """Make path columns ``k`` waypoints wide: waypoints padded with the last one, the rest with fill."""
        if k <= self.k:
            return
        for name, s in self._specs.items():
            if "K" not in s.shape:
                continue
            a = self.cols[name]
            new = np.full((self._cap, k, *a.shape[2:]), s.fill, dtype=s.dtype)
            new[:, : self.k] = a
            if name == "waypoints":
                new[:, self.k:] = a[:, -1:]
            self.cols[name] = new
        self.k = k

    # -- robots ----------------------------------------------------------------------------
    def add(self, robot_id: str) -> tuple[int, bool]:
        """The slot of ``robot_id``, allocating a fresh (filled) one if new; (slot, is new)."""
        k = self._slot.get(robot_id)
        if k is not None:
            return k, False
        if not self._free:
            self._grow(2 * self._cap)
        k = self._free.pop()
        self._slot[robot_id] = k
        self.version += 1
        for name, s in self._specs.items():
            self.cols[name][k] = s.fill
        return k, True

    def refill(self, ids: list[str]) -> np.ndarray:
        """Slots (N,) of ``ids``, each filled as a new robot's (allocated where unknown): `add` for many at
        once, in one assignment per column whatever their number."""
        slot = self._slot
        try:  # all known (the same robots come and go): the C loop
            idx = np.fromiter(map(slot.__getitem__, ids), np.int64, len(ids))
        except KeyError:
            idx = np.fromiter((slot[r] if r in slot else self.add(r)[0] for r in ids), np.int64, len(ids))
        for name, s in self._specs.items():
            self.cols[name][idx] = s.fill
        return idx

    def remove(self, robot_id: str) -> None:
        """Free the slot of ``robot_id`` (no-op if unknown)."""
        k = self._slot.pop(robot_id, None)
        if k is not None:
            self._free.append(k)
            self.version += 1

    def slot(self, robot_id: str) -> int:
        """The slot of a known robot; `InvalidRequest` naming it otherwise."""
        try:
            return self._slot[robot_id]
        except KeyError:
            raise InvalidRequest(f"unknown robot {robot_id!r}") from None

    @property
    def ids(self) -> list[str]:
        return list(self._slot)

    def slots(self) -> Any:
        return self._slot.values()

    def index(self, ids: list[str]) -> np.ndarray:
        """Slots (N,) of ``ids``; `InvalidRequest` naming the first unknown one. Cached while the same ids
        come in the same order (the node sends the same robots tick after tick)."""
        if ids == self._last_ids and self.version == self._last_version:
            return self._last_idx
        try:
            idx = np.fromiter(map(self._slot.__getitem__, ids), np.int64, len(ids))
        except KeyError:
            bad = next(k for k in ids if k not in self._slot)
            raise InvalidRequest(f"pose for unknown robot {bad!r}") from None
        self._last_ids, self._last_idx, self._last_version = ids, idx, self.version
        return idx

    # -- state ------------------------------------------------------------------------------
    def reset(self, k: int) -> None:
        """Reset slot ``k``'s carried state (the fields declared with ``reset=True``) to their fill."""
        for name, s in self._specs.items():
            if s.reset:
                self.cols[name][k] = s.fill

    def batch(self, idx: np.ndarray, poses: np.ndarray, default_mode: int,
              pose_age: np.ndarray | None = None) -> RobotBatch:
        """The `RobotBatch` of slots ``idx`` with poses (N, 5) [x, y, yaw, vx, vy]; mode -1: the default;
        ``pose_age`` (N,) [s] as `RobotBatch.pose_age`."""
        cols = {name: self.cols[name][idx] for name in _ROBOT}
        cols["mode"] = np.where(cols["mode"] < 0, default_mode, cols["mode"])
        return RobotBatch(pos=poses[:, :2], vel=poses[:, 3:5], yaw=poses[:, 2], pose_age=pose_age, **cols)

    def gather(self, idx: np.ndarray, pos: np.ndarray, t: float, rows: Any = None) -> ControllerState:
        """The carried state of slots ``idx``; rows never stepped (NaN ``ref_pos``) start at ``pos``, t.

        ``rows`` (a slice or indices into ``idx``; None: all) are the rows the step serves
        (`planning.control.pipeline.served_rows`): only they are started; the others' state is gathered as
        stored (the step passes it through unread)."""
        sel = idx if rows is None else idx[rows]
        fresh = np.isnan(self.cols["ref_pos"][sel, 0])
        if np.count_nonzero(fresh):
            p = pos if rows is None else pos[rows]
            for name, s in _STATE.items():
                if s.initial == "pos":
                    self.cols[name][sel[fresh]] = p[fresh]
                elif s.initial == "t":
                    self.cols[name][sel[fresh]] = t
        return ControllerState(**{name: self.cols[name][idx] for name in _STATE})

    def scatter(self, idx: np.ndarray, state: ControllerState, rows: Any = None) -> None:
        """Store ``state`` (rows in the order of ``idx``) into slots ``idx``; with ``rows`` (as `gather`'s)
        only those rows."""
        if rows is None:
            for name in _STATE:
                self.cols[name][idx] = getattr(state, name)
            return
        sel = idx[rows]
        for name in _STATE:
            self.cols[name][sel] = getattr(state, name)[rows]
