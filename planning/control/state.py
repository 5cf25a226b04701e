"""What the control law carries from one tick to the next, per robot (`ControllerState`), the state codes it
reports (`STATES`), and `slot`, the per-robot column declaration the capacity-sized store
(`planning.control.slots`) is built from.

Every per-robot field is declared once, as a dataclass field whose metadata (`slot`) gives its fill value,
dtype and trailing shape: `ControllerState` for what the step carries between ticks,
`planning.control.batch.RobotBatch` for what a robot is (radius, speed, path). The store allocates, grows,
resets, gathers and scatters every declared field from that one declaration, so a new per-robot field is
one edit here (or in `RobotBatch`) and one use in a stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from planning.vocabulary import RobotState

__all__ = ["STATES", "ControllerState", "SlotSpec", "slot", "slot_specs"]


@dataclass(frozen=True)
class SlotSpec:
    """How one per-robot field is stored.

    Attributes
    ----------
    fill : Any             value of a new or reset row
    dtype : type           numpy dtype of the column
    shape : tuple          trailing shape per robot; the string "K" stands for the widest path's
                           waypoint count (the store widens such columns as longer paths arrive)
    reset : bool           reset to ``fill`` when a robot gets a new path (`ControllerState` fields)
    initial : str or None  `ControllerState.initial`: "pos" starts the row at the robot's position,
                           "t" at the time; None at ``fill``
    """

    fill: Any
    dtype: Any = float
    shape: tuple = ()
    reset: bool = False
    initial: str | None = None


def slot(fill: Any, dtype: Any = float, shape: tuple = (), *, reset: bool = False, initial: str | None = None,
         **kw: Any) -> Any:
    """A dataclass field declared as a per-robot column (`SlotSpec`); ``kw`` go to `dataclasses.field`."""
    return field(metadata={"slot": SlotSpec(fill, dtype, shape, reset, initial)}, **kw)


def slot_specs(cls: type) -> dict[str, SlotSpec]:
    """The fields of dataclass ``cls`` declared with `slot`, name -> spec, in declaration order."""
    return {f.name: f.metadata["slot"] for f in fields(cls) if "slot" in f.metadata}


@dataclass(frozen=True)
class ControllerState:
    """What `step` carries from one tick to the next, per robot (N rows).

    Attributes
    ----------
    anchor_index : ndarray (N,) int   current anchor (index into the waypoints)
    reached : ndarray (N,) bool       goal reached (latched until a new path)
    ref_pos : ndarray (N, 2)          progress checker: position [m] at ``ref_t`` (NaN: not yet set)
    ref_t : ndarray (N,)              progress checker: time [s] of the last progress
    stuck : ndarray (N,) bool
    evade_key : ndarray (N,) int64    predictive: key of the obstacle the side is committed against (-1 none)
    evade_side : ndarray (N,) int8    predictive: committed side, -1 pass right, +1 pass left
    cmd : ndarray (N, 2)              the world velocity [m/s] this step last commanded (0 until ``cmd_t``);
                                      kept across new paths (a new path does not change what the robot drives)
    cmd_t : ndarray (N,)              time [s] of that command (-inf: none)
    """

    anchor_index: np.ndarray = slot(0, np.int64, reset=True)
    reached: np.ndarray = slot(False, bool, reset=True)
    ref_pos: np.ndarray = slot(np.nan, float, (2,), reset=True, initial="pos")
    ref_t: np.ndarray = slot(0.0, float, reset=True, initial="t")
    stuck: np.ndarray = slot(False, bool, reset=True)
    evade_key: np.ndarray = slot(-1, np.int64, reset=True)
    evade_side: np.ndarray = slot(0, np.int8, reset=True)
    cmd: np.ndarray = slot(0.0, float, (2,))
    cmd_t: np.ndarray = slot(-np.inf, float)

    @classmethod
    def initial(cls, pos: np.ndarray, t: float) -> ControllerState:
        """The state of robots at ``pos`` (N, 2) [m] that start at time ``t`` [s]."""
        pos = np.asarray(pos, float).reshape(-1, 2)
        n = len(pos)
        cols = {}
        for name, s in slot_specs(cls).items():
            if s.initial == "pos":
                cols[name] = pos.copy()
            elif s.initial == "t":
                cols[name] = np.full(n, float(t))
            else:
                cols[name] = np.full((n, *s.shape), s.fill, dtype=s.dtype)
        return cls(**cols)


#: Per-robot states the control law reports, in code order (`StepResult.state_code` indexes this); the
#: node adds "stale" and "planning", fleet coordination "waiting" (`planning.vocabulary.RobotState`).
#: Plain strings (the members' values), so lists of them print as they go on the wire.
STATES: tuple[str, ...] = tuple(s.value for s in (RobotState.IDLE, RobotState.NAVIGATING, RobotState.REACHED,
                                                  RobotState.STUCK, RobotState.FAILED))
IDLE, NAVIGATING, REACHED, STUCK, FAILED = range(len(STATES))
