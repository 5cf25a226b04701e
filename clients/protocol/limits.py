"""What the wire admits: payload size limits, robot states (and their binary codes), kinematics, replies."""

from __future__ import annotations

import re

from planning.vocabulary import Kinematics, RobotState

__all__ = ["KINEMATICS", "MAX_BATCH_BYTES", "MAX_MESSAGE_BYTES", "STATES"]

#: Largest accepted payload of a single-robot message (pose, cmd, goal, status) [bytes].
MAX_MESSAGE_BYTES = 64 * 1024
#: Largest accepted payload of batched poses/commands, tracks and paths [bytes].
MAX_BATCH_BYTES = 8 * 1024 * 1024

#: Robot states (`planning.vocabulary.RobotState`) in the order of their codes in the binary batch form
#: (DESIGN section 5's five, then "planning", "idle" and "waiting"; the order is part of the wire format).
STATES = tuple(RobotState(s) for s in (
    "navigating", "reached", "stuck", "stale", "failed", "planning", "idle", "waiting"))
#: Robot kinematics a goal may name.
KINEMATICS = tuple(Kinematics)
_REPLIES = ("per_robot", "batched")

_MAP_ID_RE = re.compile(r"[A-Za-z0-9_.:-]{1,128}")
