"""What the wire admits: payload size limits, robot states (and their binary codes), kinematics, replies,
and the constrained field types the messages are declared with (ids, map ids, bounded strings)."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from msgspec import Meta

from clients.protocol.keys import ID_PATTERN
from planning.vocabulary import Kinematics, RobotState

__all__ = ["KINEMATICS", "MAX_BATCH_BYTES", "MAX_MESSAGE_BYTES", "REPLIES", "STATES"]

#: Largest accepted payload of a single-robot message (pose, cmd, goal, status) [bytes].
MAX_MESSAGE_BYTES = 64 * 1024
#: Largest accepted payload of batched poses/commands, tracks and paths [bytes].
MAX_BATCH_BYTES = 8 * 1024 * 1024

#: Robot states (`planning.vocabulary.RobotState`) in the order of their codes in the binary batch form
#: (the design card's five, then "planning", "idle" and "waiting"; the order is part of the wire format).
STATES = tuple(RobotState(s) for s in (
    "navigating", "reached", "stuck", "stale", "failed", "planning", "idle", "waiting"))
#: Robot kinematics a goal may name.
KINEMATICS = tuple(Kinematics)
#: How a controller answers a `BatchedPoses`: one `Command` per robot, or one `BatchedCommands`.
REPLIES = ("per_robot", "batched")
_REPLIES = REPLIES

#: Map ids: 1 to 128 characters of [A-Za-z0-9_.:-] (a store digest, a file stem, "tenant:map").
MAP_ID_PATTERN = "^[A-Za-z0-9_.:-]{1,128}$"
_MAP_ID_RE = re.compile(MAP_ID_PATTERN)

# ----------------------------------------------------------------- field types (JSON Schema and checks)

RobotId = Annotated[str, Meta(pattern=ID_PATTERN, description="1..64 characters of [A-Za-z0-9_-]")]
MapId = Annotated[str, Meta(pattern=MAP_ID_PATTERN, description="1..128 characters of [A-Za-z0-9_.:-]")]
#: A map id as paths and plans carry it (the node's own map: any short string).
MapName = Annotated[str, Meta(max_length=128)]
Code = Annotated[str, Meta(max_length=64)]
Detail = Annotated[str, Meta(max_length=1024)]
GoalId = Annotated[str, Meta(max_length=128)]
TrackId = Annotated[str, Meta(max_length=64)] | int
Seq = Annotated[int, Meta(ge=-(2**63), le=2**63 - 1)]
Radius = Annotated[float, Meta(ge=0.0, le=100.0)]
Speed = Annotated[float, Meta(gt=0.0, le=100.0)]
NonNegative = Annotated[float, Meta(ge=0.0)]
Reply = Literal["per_robot", "batched"]
