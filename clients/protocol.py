"""Lodestar's wire protocol over Zenoh: key expressions, messages, strict codecs.

This module is the contract a robot-side user installs without FastAPI (DESIGN
section 5); the controller node, simulated robots, fleets and benchmarks all
speak it by importing it. Pure Python + numpy, no Zenoh import.

Keys (disjoint prefixes, one kind per prefix)::

    lodestar/pose/{robot}          robot -> controller       Pose
    lodestar/poses/{fleet}         fleet -> controller       BatchedPoses
    lodestar/cmd/{robot}           controller -> robot       Command
    lodestar/cmds/{fleet}          controller -> fleet       BatchedCommands (addition, see below)
    lodestar/goal/{robot}          anyone -> controller      Goal
    lodestar/tracks/{source}       perception -> controller  Tracks
    lodestar/path/{robot}          controller -> viewers     PathMsg (pruned path, world frame)
    lodestar/plan/{robot}          controller -> viewers     TimedPlan (fleet coordination: path with times)
    lodestar/status/{robot}        controller -> anyone      Status
    lodestar/alive/controller/{node_id}   liveliness token of a controller node
    lodestar/alive/robot/{robot}          liveliness token the controller holds per robot it serves

Identifiers (robot, fleet, source, node id) are 1 to 64 characters of
``[A-Za-z0-9_-]``; anything else in a key is a `ProtocolError`.

Messages are JSON objects (compact, UTF-8). ``decode`` is strict: bad JSON,
a missing or unknown field, a wrong type, a bool where a number belongs, NaN or
infinite numbers, and a payload larger than the kind's limit
(`MAX_MESSAGE_BYTES` for one robot's message, `MAX_BATCH_BYTES` for batched
poses/commands, tracks and paths) each raise `ProtocolError` naming the problem.

Times ``t`` are seconds (float) on the *sender's* clock. Receivers never compare
them with their own clock: the controller judges a pose's age on its own
receive clock (monotonic), and ``Command.pose_t`` echoes the ``t`` of the pose a
command answers, so a robot measures pose-to-command latency on its own clock.

Additions to DESIGN section 5 (optional fields, all backward compatible):

- ``Goal``: optional ``radius`` [m], ``max_speed`` [m/s], ``kinematics``
  ("holonomic" | "diff-drive"): the robot's parameters, else the node's defaults.
  Optional ``goal_id`` (str) lets a robot tell a re-sent goal from a new one.
- ``Command``: optional ``pose_t`` (the ``t`` of the pose it answers) and
  ``state`` (the robot's controller state at that tick).
- ``BatchedPoses`` on ``lodestar/poses/{fleet}``: ``{"t", "ids", "poses":
  [[x, y, yaw, vx, vy], ...], "reply"?}``; all poses share ``t``. With
  ``"reply": "batched"`` the controller answers with one ``BatchedCommands`` on
  ``lodestar/cmds/{fleet}`` per tick instead of one ``Command`` per robot (a
  sender that owns all robots of the batch gets one message back);
  the default ``"per_robot"`` answers on ``lodestar/cmd/{robot}``.
- ``BatchedCommands``: ``{"t", "seq", "ids", "cmds": [[vx, vy, v, w], ...],
  "pose_t": [...], "states": [...]}``.
- Both batches have a compact binary form behind a flag (``encode(binary=True)``;
  magic ``LSP1`` / ``LSC1``, numpy rows); a controller answers binary poses
  with binary commands. JSON stays the default and every decoder takes both.
- States add "planning" (goal known, plan pending: zero commands), "idle"
  (the controller's robot without a path) and "waiting" (holding for another
  robot to clear a passage; ``Status.waiting_for`` names it) to DESIGN's five.
  The names are `planning.vocabulary.RobotState`.
- ``Command``: optional ``worker`` (id of the controller worker that sent it),
  so a robot can follow only the worker that owns it.
- ``Goal``: optional ``planner`` (a registered global planner's name, e.g.
  "astar" or "anyangle"; None: the node's default).
- ``TimedPlan`` on ``lodestar/plan/{robot}``: ``{"t", "map_id", "points":
  [[x, y, t], ...]}``: the robot's coordinated plan, each point a world
  position [m] and the controller-clock time [s] the robot is due there; two
  consecutive points at the same place are a wait.

Restart behaviour: the controller keeps no goals on disk. A robot (or fleet)
that has an unfinished goal re-publishes it when a controller's liveliness
token ``lodestar/alive/controller/*`` appears (subscribe with history), and
the controller treats a goal equal to the one it already has (same x, y, map)
as a no-op, so re-sending is always safe.

Examples
--------
>>> p = Pose(t=1.0, x=2.0, y=3.0, yaw=0.0, vx=0.0, vy=0.0)
>>> Pose.decode(p.encode()) == p
True
>>> pose_key("r1")
'lodestar/pose/r1'
>>> robot_from_key("lodestar/pose/r1", POSE_PREFIX)
'r1'
>>> Pose.decode(b'{"t": 1, "x": NaN, "y": 0, "yaw": 0, "vx": 0, "vy": 0}')
Traceback (most recent call last):
...
clients.protocol.ProtocolError: pose: NaN is not allowed
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from planning.vocabulary import Kinematics, RobotState

__all__ = [
    "ALIVE_CONTROLLER_PREFIX",
    "ALIVE_CONTROLLER_SUB",
    "ALIVE_PREFIX",
    "ALIVE_ROBOT_PREFIX",
    "ALIVE_ROBOT_SUB",
    "CMDS_PREFIX",
    "CMDS_SUB",
    "CMD_PREFIX",
    "CMD_SUB",
    "GOAL_PREFIX",
    "GOAL_SUB",
    "KINEMATICS",
    "MAX_BATCH_BYTES",
    "MAX_ID_LENGTH",
    "MAX_MESSAGE_BYTES",
    "PATH_PREFIX",
    "PATH_SUB",
    "PLAN_PREFIX",
    "PLAN_SUB",
    "POSES_PREFIX",
    "POSES_SUB",
    "POSE_PREFIX",
    "POSE_SUB",
    "PREFIX",
    "STATES",
    "STATUS_PREFIX",
    "STATUS_SUB",
    "TRACKS_PREFIX",
    "TRACKS_SUB",
    "BatchedCommands",
    "BatchedPoses",
    "Command",
    "Goal",
    "PathMsg",
    "Pose",
    "ProtocolError",
    "Status",
    "TimedPlan",
    "Track",
    "Tracks",
    "alive_controller_key",
    "alive_robot_key",
    "check_id",
    "cmd_key",
    "cmds_key",
    "encode_batched_commands",
    "encode_command",
    "encode_pose",
    "goal_key",
    "path_key",
    "plan_key",
    "pose_key",
    "poses_key",
    "robot_from_key",
    "status_key",
    "tracks_key",
]

PREFIX = "lodestar"
POSE_PREFIX = "lodestar/pose"
POSES_PREFIX = "lodestar/poses"
CMD_PREFIX = "lodestar/cmd"
CMDS_PREFIX = "lodestar/cmds"
GOAL_PREFIX = "lodestar/goal"
TRACKS_PREFIX = "lodestar/tracks"
PATH_PREFIX = "lodestar/path"
PLAN_PREFIX = "lodestar/plan"
STATUS_PREFIX = "lodestar/status"
ALIVE_PREFIX = "lodestar/alive"
ALIVE_CONTROLLER_PREFIX = "lodestar/alive/controller"
ALIVE_ROBOT_PREFIX = "lodestar/alive/robot"

#: Subscription patterns (one chunk wildcard: ids never contain '/').
POSE_SUB = POSE_PREFIX + "/*"
POSES_SUB = POSES_PREFIX + "/*"
CMD_SUB = CMD_PREFIX + "/*"
CMDS_SUB = CMDS_PREFIX + "/*"
GOAL_SUB = GOAL_PREFIX + "/*"
TRACKS_SUB = TRACKS_PREFIX + "/*"
PATH_SUB = PATH_PREFIX + "/*"
PLAN_SUB = PLAN_PREFIX + "/*"
STATUS_SUB = STATUS_PREFIX + "/*"
ALIVE_CONTROLLER_SUB = ALIVE_CONTROLLER_PREFIX + "/*"
ALIVE_ROBOT_SUB = ALIVE_ROBOT_PREFIX + "/*"

#: Longest robot / fleet / source / node id (characters of [A-Za-z0-9_-]).
MAX_ID_LENGTH = 64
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

_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_MAP_ID_RE = re.compile(r"[A-Za-z0-9_.:-]{1,128}")


class ProtocolError(ValueError):
    """A key or payload that does not follow the protocol; the message names the problem."""


# --------------------------------------------------------------------------- keys


def check_id(value: str, what: str = "robot id") -> str:
    """Return ``value`` if it is a valid identifier, else raise `ProtocolError`."""
    if not isinstance(value, str) or _ID_RE.fullmatch(value) is None:
        shown = value[:80] if isinstance(value, str) else type(value).__name__
        raise ProtocolError(f"bad {what} {shown!r}: expected 1..{MAX_ID_LENGTH} characters of [A-Za-z0-9_-]")
    return value


def pose_key(robot: str) -> str:
    """``lodestar/pose/{robot}``."""
    return f"{POSE_PREFIX}/{check_id(robot)}"


def poses_key(fleet: str) -> str:
    """``lodestar/poses/{fleet}``."""
    return f"{POSES_PREFIX}/{check_id(fleet, 'fleet id')}"


def cmd_key(robot: str) -> str:
    """``lodestar/cmd/{robot}``."""
    return f"{CMD_PREFIX}/{check_id(robot)}"


def cmds_key(fleet: str) -> str:
    """``lodestar/cmds/{fleet}``."""
    return f"{CMDS_PREFIX}/{check_id(fleet, 'fleet id')}"


def goal_key(robot: str) -> str:
    """``lodestar/goal/{robot}``."""
    return f"{GOAL_PREFIX}/{check_id(robot)}"


def tracks_key(source: str) -> str:
    """``lodestar/tracks/{source}``."""
    return f"{TRACKS_PREFIX}/{check_id(source, 'track source id')}"


def path_key(robot: str) -> str:
    """``lodestar/path/{robot}``."""
    return f"{PATH_PREFIX}/{check_id(robot)}"


def plan_key(robot: str) -> str:
    """``lodestar/plan/{robot}``."""
    return f"{PLAN_PREFIX}/{check_id(robot)}"


def status_key(robot: str) -> str:
    """``lodestar/status/{robot}``."""
    return f"{STATUS_PREFIX}/{check_id(robot)}"


def alive_controller_key(node_id: str) -> str:
    """``lodestar/alive/controller/{node_id}``."""
    return f"{ALIVE_CONTROLLER_PREFIX}/{check_id(node_id, 'node id')}"


def alive_robot_key(robot: str) -> str:
    """``lodestar/alive/robot/{robot}``."""
    return f"{ALIVE_ROBOT_PREFIX}/{check_id(robot)}"


def robot_from_key(key: str, prefix: str) -> str:
    """The id after ``prefix + '/'`` in ``key`` (robot, fleet or source), validated.

    Raises
    ------
    ProtocolError
        If ``key`` does not start with the prefix or the id is malformed.
    """
    key = str(key)
    head = prefix + "/"
    if not key.startswith(head):
        raise ProtocolError(f"key {key[:100]!r} is not under {head!r}")
    return check_id(key[len(head):], "id in key " + repr(key[:100]))


# --------------------------------------------------------------------------- validation helpers


def _reject_constant(name: str) -> Any:
    raise ProtocolError(f"{name} is not allowed")


_DECODER = json.JSONDecoder(parse_constant=_reject_constant)


def _loads(kind: str, payload: bytes | bytearray | memoryview | str, limit: int) -> dict[str, Any]:
    n = len(payload)
    if n > limit:
        raise ProtocolError(f"{kind}: message of {n} bytes is larger than the limit of {limit} bytes")
    try:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        obj = _DECODER.decode(text)
    except ProtocolError as exc:
        raise ProtocolError(f"{kind}: {exc}") from None
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise ProtocolError(f"{kind}: bad JSON: {exc}") from None
    if type(obj) is not dict:
        raise ProtocolError(f"{kind}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _check_fields(kind: str, obj: dict[str, Any], required: frozenset[str], optional: frozenset[str]) -> None:
    keys = obj.keys()
    if keys == required:
        return
    missing = required - keys
    if missing:
        raise ProtocolError(f"{kind}: missing field {sorted(missing)[0]!r}")
    extra = keys - required - optional
    if extra:
        raise ProtocolError(f"{kind}: unknown field {sorted(extra)[0]!r}")


def _num(kind: str, name: str, v: Any) -> float:
    t = type(v)
    if t is float:
        if v - v != 0.0:  # inf - inf and nan - nan are nan
            raise ProtocolError(f"{kind}: field {name!r} is not finite")
        return v
    if t is int:
        try:
            return float(v)
        except OverflowError:
            raise ProtocolError(f"{kind}: field {name!r} is too large") from None
    raise ProtocolError(f"{kind}: field {name!r} must be a number, got {_tname(v)}")


def _tname(v: Any) -> str:
    if isinstance(v, bool):
        return "a bool"
    if v is None:
        return "null"
    return {str: "a string", list: "an array", dict: "an object", int: "an integer",
            float: "a number"}.get(type(v), type(v).__name__)


def _int(kind: str, name: str, v: Any) -> int:
    if type(v) is not int:
        raise ProtocolError(f"{kind}: field {name!r} must be an integer, got {_tname(v)}")
    if not -(2**63) <= v < 2**63:
        raise ProtocolError(f"{kind}: field {name!r} is out of range")
    return v


def _str(kind: str, name: str, v: Any, max_len: int = 256) -> str:
    if type(v) is not str:
        raise ProtocolError(f"{kind}: field {name!r} must be a string, got {_tname(v)}")
    if len(v) > max_len:
        raise ProtocolError(f"{kind}: field {name!r} is longer than {max_len} characters")
    return v


def _choice(kind: str, name: str, v: Any, choices: tuple[str, ...]) -> str:
    _str(kind, name, v)
    if v not in choices:
        raise ProtocolError(f"{kind}: field {name!r} must be one of {', '.join(choices)}; got {v[:40]!r}")
    return v


def _list(kind: str, name: str, v: Any) -> list[Any]:
    if type(v) is not list:
        raise ProtocolError(f"{kind}: field {name!r} must be an array, got {_tname(v)}")
    return v


def _xy(kind: str, name: str, v: Any) -> tuple[float, float]:
    _list(kind, name, v)
    if len(v) != 2:
        raise ProtocolError(f"{kind}: field {name!r} must be [x, y]")
    return (_num(kind, name, v[0]), _num(kind, name, v[1]))


def _dumps(kind: str, obj: dict[str, Any]) -> bytes:
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError as exc:
        raise ProtocolError(f"{kind}: cannot encode: {exc}") from None


def _finite(kind: str, name: str, v: float) -> float:
    if not math.isfinite(v):
        raise ProtocolError(f"{kind}: field {name!r} is not finite")
    return v


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Pose:
    """A robot's pose and velocity, ``lodestar/pose/{robot}``.

    Attributes
    ----------
    t : float
        Sender's clock [s].
    x, y : float
        World frame position [m].
    yaw : float
        Heading, counter-clockwise from +x [rad].
    vx, vy : float
        World frame velocity [m/s].
    """

    t: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float

    KIND: ClassVar[str] = "pose"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "x", "y", "yaw", "vx", "vy"})

    def encode(self) -> bytes:
        return _dumps(self.KIND, {"t": self.t, "x": self.x, "y": self.y, "yaw": self.yaw,
                                  "vx": self.vx, "vy": self.vy})

    @classmethod
    def decode(cls, payload: bytes) -> Pose:
        return cls(*cls.decode_fields(payload))

    @classmethod
    def decode_fields(cls, payload: bytes) -> tuple[float, float, float, float, float, float]:
        """``(t, x, y, yaw, vx, vy)`` of a pose payload, validated as `decode` (no object built)."""
        k = cls.KIND
        d = _loads(k, payload, MAX_MESSAGE_BYTES)
        if d.keys() == cls._REQUIRED:  # the hot path: six plain floats, finite
            t, x, y, yaw, vx, vy = d["t"], d["x"], d["y"], d["yaw"], d["vx"], d["vy"]
            if (type(t) is float and type(x) is float and type(y) is float and type(yaw) is float
                    and type(vx) is float and type(vy) is float and math.isfinite(t + x + y + yaw + vx + vy)):
                return t, x, y, yaw, vx, vy
        _check_fields(k, d, cls._REQUIRED, frozenset())
        return (_num(k, "t", d["t"]), _num(k, "x", d["x"]), _num(k, "y", d["y"]),
                _num(k, "yaw", d["yaw"]), _num(k, "vx", d["vx"]), _num(k, "vy", d["vy"]))

    def as_row(self) -> list[float]:
        """``[x, y, yaw, vx, vy]``, the row shape of `BatchedPoses` and the controller step."""
        return [self.x, self.y, self.yaw, self.vx, self.vy]


@dataclass(frozen=True, slots=True)
class Command:
    """A velocity command, ``lodestar/cmd/{robot}``.

    Attributes
    ----------
    t : float
        Controller's wall clock at the scheduled start of the tick that computed
        it [s] (tick k of a rate-R node is due at t0 + k / R), so a robot can
        learn the controller's tick phase from it.
    vx, vy : float
        Holonomic command, world frame [m/s].
    v : float
        Diff-drive forward speed [m/s].
    w : float
        Diff-drive yaw rate, counter-clockwise [rad/s].
    seq : int
        Per-robot sequence number, +1 per command sent to this robot.
    pose_t : float or None
        ``t`` of the pose this command answers (sender's clock of that pose), for
        latency measurement on the robot's own clock. Addition to DESIGN 5.
    state : str or None
        The robot's controller state at this tick (one of `STATES`). Addition.
    worker : str or None
        Id of the controller worker that sent it (a robot follows only its owner). Addition.
    """

    t: float
    vx: float
    vy: float
    v: float
    w: float
    seq: int
    pose_t: float | None = None
    state: str | None = None
    worker: str | None = None

    KIND: ClassVar[str] = "cmd"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "vx", "vy", "v", "w", "seq"})
    _OPTIONAL: ClassVar[frozenset[str]] = frozenset({"pose_t", "state", "worker"})

    @property
    def is_zero(self) -> bool:
        """True for a stop command (all velocities zero)."""
        return self.vx == 0.0 and self.vy == 0.0 and self.v == 0.0 and self.w == 0.0

    def encode(self) -> bytes:
        d: dict[str, Any] = {"t": self.t, "vx": self.vx, "vy": self.vy, "v": self.v, "w": self.w,
                             "seq": self.seq}
        if self.pose_t is not None:
            d["pose_t"] = self.pose_t
        if self.state is not None:
            d["state"] = self.state
        if self.worker is not None:
            d["worker"] = self.worker
        return _dumps(self.KIND, d)

    @classmethod
    def decode(cls, payload: bytes) -> Command:
        k = cls.KIND
        d = _loads(k, payload, MAX_MESSAGE_BYTES)
        _check_fields(k, d, cls._REQUIRED, cls._OPTIONAL)
        pose_t = d.get("pose_t")
        state = d.get("state")
        worker = d.get("worker")
        return cls(_num(k, "t", d["t"]), _num(k, "vx", d["vx"]), _num(k, "vy", d["vy"]),
                   _num(k, "v", d["v"]), _num(k, "w", d["w"]), _int(k, "seq", d["seq"]),
                   None if pose_t is None else _num(k, "pose_t", pose_t),
                   None if state is None else _choice(k, "state", state, STATES),
                   None if worker is None else check_id(_str(k, "worker", worker, 64), "worker id"))


def encode_pose(t: float, x: float, y: float, yaw: float, vx: float, vy: float) -> bytes:
    """``Pose(...).encode()`` without building the object (same bytes; for fleets of many robots).

    Raises
    ------
    ProtocolError
        If a number is not finite.
    """
    vals = (float(t), float(x), float(y), float(yaw), float(vx), float(vy))
    if not math.isfinite(sum(vals)) and not all(math.isfinite(v) for v in vals):
        raise ProtocolError("pose: cannot encode a number that is not finite")
    return ('{{"t":{!r},"x":{!r},"y":{!r},"yaw":{!r},"vx":{!r},"vy":{!r}}}'.format(*vals)).encode()


def encode_command(t: float, vx: float, vy: float, v: float, w: float, seq: int,
                   pose_t: float | None = None, state: str | None = None,
                   worker: str | None = None) -> bytes:
    """``Command(...).encode()`` without building the object (the node's hot path, same bytes).

    Raises
    ------
    ProtocolError
        If a number is not finite.
    """
    if not (math.isfinite(t) and math.isfinite(vx) and math.isfinite(vy) and math.isfinite(v)
            and math.isfinite(w)):
        raise ProtocolError("cmd: cannot encode a number that is not finite")
    out = (f'{{"t":{float(t)!r},"vx":{float(vx)!r},"vy":{float(vy)!r},"v":{float(v)!r},"w":{float(w)!r},'
           f'"seq":{int(seq)}')
    if pose_t is not None and math.isfinite(pose_t):
        out += f',"pose_t":{float(pose_t)!r}'
    if state is not None:
        out += f',"state":"{state}"'
    if worker is not None:
        out += f',"worker":"{worker}"'
    return (out + "}").encode()


@dataclass(frozen=True, slots=True)
class Goal:
    """A navigation goal, ``lodestar/goal/{robot}``.

    Attributes
    ----------
    x, y : float
        World frame goal position [m].
    map_id : str or None
        Map of the store to plan on; None: the controller's default map.
    radius : float or None
        Robot radius [m] (>= 0); None: the controller's default. Addition to DESIGN 5.
    max_speed : float or None
        Robot speed limit [m/s] (> 0); None: the controller's default. Addition.
    kinematics : str or None
        "holonomic" or "diff-drive"; None: the controller's default. Addition.
    goal_id : str or None
        Free label chosen by the sender, echoed in `Status`. Addition.
    planner : str or None
        Name of a registered global planner ("astar", "anyangle", or a plugin's); None: the node's
        default. Addition.
    """

    x: float
    y: float
    map_id: str | None = None
    radius: float | None = None
    max_speed: float | None = None
    kinematics: str | None = None
    goal_id: str | None = None
    planner: str | None = None

    KIND: ClassVar[str] = "goal"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"x", "y"})
    _OPTIONAL: ClassVar[frozenset[str]] = frozenset(
        {"map_id", "radius", "max_speed", "kinematics", "goal_id", "planner"})

    def __post_init__(self) -> None:
        k = self.KIND
        _finite(k, "x", self.x)
        _finite(k, "y", self.y)
        if self.map_id is not None and _MAP_ID_RE.fullmatch(self.map_id) is None:
            raise ProtocolError(f"{k}: bad map_id {self.map_id[:80]!r}: expected 1..128 of [A-Za-z0-9_.:-]")
        if self.radius is not None and not (math.isfinite(self.radius) and 0.0 <= self.radius <= 100.0):
            raise ProtocolError(f"{k}: radius {self.radius!r} must be within [0, 100] m")
        ms = self.max_speed
        if ms is not None and not (math.isfinite(ms) and 0.0 < ms <= 100.0):
            raise ProtocolError(f"{k}: max_speed {self.max_speed!r} must be within (0, 100] m/s")
        if self.kinematics is not None and self.kinematics not in KINEMATICS:
            raise ProtocolError(f"{k}: kinematics must be one of {', '.join(KINEMATICS)}")
        if self.planner is not None and _ID_RE.fullmatch(self.planner) is None:
            raise ProtocolError(f"{k}: bad planner name {self.planner[:80]!r}: expected 1..64 of "
                                "[A-Za-z0-9_-]")

    def same_target(self, other: Goal | None) -> bool:
        """True if ``other`` asks for the same place on the same map with the same robot parameters."""
        return other is not None and (self.x, self.y, self.map_id, self.radius, self.max_speed,
                                      self.kinematics, self.planner) == (
            other.x, other.y, other.map_id, other.radius, other.max_speed, other.kinematics, other.planner)

    def encode(self) -> bytes:
        d: dict[str, Any] = {"x": self.x, "y": self.y}
        for name in ("map_id", "radius", "max_speed", "kinematics", "goal_id", "planner"):
            v = getattr(self, name)
            if v is not None:
                d[name] = v
        return _dumps(self.KIND, d)

    @classmethod
    def decode(cls, payload: bytes) -> Goal:
        k = cls.KIND
        d = _loads(k, payload, MAX_MESSAGE_BYTES)
        _check_fields(k, d, cls._REQUIRED, cls._OPTIONAL)
        opt = {}
        if d.get("map_id") is not None:
            opt["map_id"] = _str(k, "map_id", d["map_id"], 128)
        for name in ("radius", "max_speed"):
            if d.get(name) is not None:
                opt[name] = _num(k, name, d[name])
        if d.get("kinematics") is not None:
            opt["kinematics"] = _choice(k, "kinematics", d["kinematics"], KINEMATICS)
        if d.get("goal_id") is not None:
            opt["goal_id"] = _str(k, "goal_id", d["goal_id"], 128)
        if d.get("planner") is not None:
            opt["planner"] = _str(k, "planner", d["planner"], 64)
        return cls(_num(k, "x", d["x"]), _num(k, "y", d["y"]), **opt)


@dataclass(frozen=True, slots=True)
class Track:
    """One tracked moving obstacle: world position [m], velocity [m/s], disc radius [m]."""

    id: str
    x: float
    y: float
    vx: float
    vy: float
    radius: float

    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"id", "x", "y", "vx", "vy", "radius"})

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "y": self.y, "vx": self.vx, "vy": self.vy, "radius": self.radius}


@dataclass(frozen=True, slots=True)
class Tracks:
    """Moving obstacles seen by one source, ``lodestar/tracks/{source}``.

    ``t`` is the source's clock [s]. Track ``id`` is a string (an integer on the
    wire is accepted and turned into its decimal string); ids are unique per source.
    """

    t: float
    tracks: tuple[Track, ...] = ()

    KIND: ClassVar[str] = "tracks"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "tracks"})

    def encode(self) -> bytes:
        return _dumps(self.KIND, {"t": self.t, "tracks": [tr.as_dict() for tr in self.tracks]})

    @classmethod
    def decode(cls, payload: bytes) -> Tracks:
        k = cls.KIND
        d = _loads(k, payload, MAX_BATCH_BYTES)
        _check_fields(k, d, cls._REQUIRED, frozenset())
        items = _list(k, "tracks", d["tracks"])
        out = []
        seen = set()
        for n, item in enumerate(items):
            kk = f"tracks[{n}]"
            if type(item) is not dict:
                raise ProtocolError(f"{k}: {kk} must be an object, got {_tname(item)}")
            _check_fields(kk, item, Track._REQUIRED, frozenset())
            tid = item["id"]
            if type(tid) is int:
                tid = str(tid)
            tid = _str(kk, "id", tid, MAX_ID_LENGTH)
            if tid in seen:
                raise ProtocolError(f"{k}: duplicate track id {tid!r}")
            seen.add(tid)
            radius = _num(kk, "radius", item["radius"])
            if radius < 0:
                raise ProtocolError(f"{k}: {kk} radius must be >= 0")
            out.append(Track(tid, _num(kk, "x", item["x"]), _num(kk, "y", item["y"]),
                             _num(kk, "vx", item["vx"]), _num(kk, "vy", item["vy"]), radius))
        return cls(_num(k, "t", d["t"]), tuple(out))


@dataclass(frozen=True, slots=True)
class PathMsg:
    """The pruned global path of a robot, ``lodestar/path/{robot}``.

    Attributes
    ----------
    t : float
        Controller's clock [s].
    map_id : str
        Map the path was planned on.
    waypoints : tuple of (float, float)
        World frame [m], start..goal (the robot's position when planned, then the pruned waypoints).
    length : float
        Sum of segment lengths [m].
    """

    t: float
    map_id: str
    waypoints: tuple[tuple[float, float], ...]
    length: float

    KIND: ClassVar[str] = "path"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "map_id", "waypoints", "length"})

    def encode(self) -> bytes:
        return _dumps(self.KIND, {"t": self.t, "map_id": self.map_id,
                                  "waypoints": [[float(x), float(y)] for x, y in self.waypoints],
                                  "length": self.length})

    @classmethod
    def decode(cls, payload: bytes) -> PathMsg:
        k = cls.KIND
        d = _loads(k, payload, MAX_BATCH_BYTES)
        _check_fields(k, d, cls._REQUIRED, frozenset())
        wps = tuple(_xy(k, f"waypoints[{n}]", p) for n, p in enumerate(_list(k, "waypoints", d["waypoints"])))
        return cls(_num(k, "t", d["t"]), _str(k, "map_id", d["map_id"], 128), wps,
                   _num(k, "length", d["length"]))


@dataclass(frozen=True, slots=True)
class TimedPlan:
    """A robot's coordinated plan, ``lodestar/plan/{robot}`` (fleet coordination, for viewers).

    Attributes
    ----------
    t : float
        Controller's clock when the plan was made [s].
    map_id : str
        Map the plan is on.
    points : tuple of (float, float, float)
        ``(x, y, t)``: world frame position [m] and the controller-clock time [s] the robot is due there,
        in order; two consecutive points at the same position are a wait.
    """

    t: float
    map_id: str
    points: tuple[tuple[float, float, float], ...]

    KIND: ClassVar[str] = "plan"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "map_id", "points"})

    def encode(self) -> bytes:
        return _dumps(self.KIND, {"t": self.t, "map_id": self.map_id,
                                  "points": [[float(x), float(y), float(t)] for x, y, t in self.points]})

    @classmethod
    def decode(cls, payload: bytes) -> TimedPlan:
        k = cls.KIND
        d = _loads(k, payload, MAX_BATCH_BYTES)
        _check_fields(k, d, cls._REQUIRED, frozenset())
        pts = []
        for n, p in enumerate(_list(k, "points", d["points"])):
            row = _list(k, f"points[{n}]", p)
            if len(row) != 3:
                raise ProtocolError(f"{k}: points[{n}] must be [x, y, t], got {len(row)} numbers")
            pts.append(tuple(_num(k, f"points[{n}][{j}]", v) for j, v in enumerate(row)))
        return cls(_num(k, "t", d["t"]), _str(k, "map_id", d["map_id"], 128), tuple(pts))


@dataclass(frozen=True, slots=True)
class Status:
    """A robot's controller state, ``lodestar/status/{robot}``.

    Attributes
    ----------
    t : float
        Controller's clock [s].
    state : str
        One of `STATES` (`planning.vocabulary.RobotState`).
    code : str or None
        With ``failed``: the planner's error code (DESIGN 4, e.g. NO_VALID_PATH).
    detail : str or None
        Human-readable reason.
    goal_id : str or None
        The goal's ``goal_id``, if it had one.
    distance : float or None
        Straight-line distance to the goal [m].
    waiting_for : str or None
        With ``waiting``: the robot this one holds for. Addition.
    """

    t: float
    state: str
    code: str | None = None
    detail: str | None = None
    goal_id: str | None = None
    distance: float | None = None
    waiting_for: str | None = None

    KIND: ClassVar[str] = "status"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "state"})
    _OPTIONAL: ClassVar[frozenset[str]] = frozenset({"code", "detail", "goal_id", "distance", "waiting_for"})

    def encode(self) -> bytes:
        d: dict[str, Any] = {"t": self.t, "state": self.state}
        for name in ("code", "detail", "goal_id", "distance", "waiting_for"):
            v = getattr(self, name)
            if v is not None:
                d[name] = v
        return _dumps(self.KIND, d)

    @classmethod
    def decode(cls, payload: bytes) -> Status:
        k = cls.KIND
        d = _loads(k, payload, MAX_MESSAGE_BYTES)
        _check_fields(k, d, cls._REQUIRED, cls._OPTIONAL)
        return cls(_num(k, "t", d["t"]), _choice(k, "state", d["state"], STATES),
                   None if d.get("code") is None else _str(k, "code", d["code"], 64),
                   None if d.get("detail") is None else _str(k, "detail", d["detail"], 1024),
                   None if d.get("goal_id") is None else _str(k, "goal_id", d["goal_id"], 128),
                   None if d.get("distance") is None else _num(k, "distance", d["distance"]),
                   None if d.get("waiting_for") is None
                   else check_id(_str(k, "waiting_for", d["waiting_for"], 64), "robot id"))


def _check_ids(kind: str, ids: Any) -> tuple[str, ...]:
    _list(kind, "ids", ids)
    for rid in ids:
        if type(rid) is not str or _ID_RE.fullmatch(rid) is None:
            raise ProtocolError(f"{kind}: bad robot id {str(rid)[:80]!r} in 'ids'")
    if len(set(ids)) != len(ids):
        raise ProtocolError(f"{kind}: duplicate robot id in 'ids'")
    return tuple(ids)


def _rows(kind: str, name: str, rows: Any, n: int, width: int) -> np.ndarray:
    _list(kind, name, rows)
    if len(rows) != n:
        raise ProtocolError(f"{kind}: {name!r} has {len(rows)} rows for {n} ids")
    for r, row in enumerate(rows):
        if type(row) is not list or len(row) != width:
            raise ProtocolError(f"{kind}: {name}[{r}] must be an array of {width} numbers")
        for v in row:
            tv = type(v)
            if tv is not float and tv is not int:
                raise ProtocolError(f"{kind}: {name}[{r}] must hold numbers, got {_tname(v)}")
    try:
        arr = np.array(rows, dtype=np.float64).reshape(n, width)
    except OverflowError:
        raise ProtocolError(f"{kind}: {name!r} holds a number too large") from None
    if not np.isfinite(arr).all():
        raise ProtocolError(f"{kind}: {name!r} holds a number that is not finite")
    return arr


_BIN_MAGIC = b"LSP1"


@dataclass(frozen=True)
class BatchedPoses:
    """Poses of many robots in one message, ``lodestar/poses/{fleet}``.

    Attributes
    ----------
    t : float
        Sender's clock for all poses [s].
    ids : tuple of str
        Robot ids, unique.
    poses : ndarray of shape (N, 5), dtype float64
        Rows ``[x, y, yaw, vx, vy]`` in the world frame (m, rad, m/s), one per id.
    reply : str
        "per_robot" (commands on ``lodestar/cmd/{robot}``) or "batched" (one
        `BatchedCommands` on ``lodestar/cmds/{fleet}`` per tick, binary if the
        poses came binary).
    binary : bool
        Set by `decode`: the message was in the binary form.

    Notes
    -----
    ``encode(binary=True)`` gives a compact binary form (magic ``LSP1``, then a
    little-endian header ``<dIB`` of t, N, reply flag, the ids as UTF-8 joined by
    newlines with a ``<I`` length prefix, then N x 5 float64). `decode` accepts
    both forms; JSON stays the default.
    """

    t: float
    ids: tuple[str, ...]
    poses: np.ndarray
    reply: str = "per_robot"
    binary: bool = False

    KIND: ClassVar[str] = "poses"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "ids", "poses"})
    _OPTIONAL: ClassVar[frozenset[str]] = frozenset({"reply"})

    def encode(self, *, binary: bool = False) -> bytes:
        if binary:
            ids = "\n".join(self.ids).encode()
            arr = np.ascontiguousarray(self.poses, dtype="<f8")
            if not np.isfinite(arr).all():
                raise ProtocolError("poses: cannot encode a number that is not finite")
            return (_BIN_MAGIC + struct.pack("<dIB", self.t, len(self.ids), self.reply == "batched")
                    + struct.pack("<I", len(ids)) + ids + arr.tobytes())
        d: dict[str, Any] = {"t": self.t, "ids": list(self.ids), "poses": np.asarray(self.poses).tolist()}
        if self.reply != "per_robot":
            d["reply"] = self.reply
        return _dumps(self.KIND, d)

    @classmethod
    def decode(cls, payload: bytes) -> BatchedPoses:
        k = cls.KIND
        if len(payload) > MAX_BATCH_BYTES:
            raise ProtocolError(f"{k}: message of {len(payload)} bytes is larger than the limit of "
                                f"{MAX_BATCH_BYTES} bytes")
        if bytes(payload[:4]) == _BIN_MAGIC:
            return cls._decode_binary(bytes(payload))
        d = _loads(k, payload, MAX_BATCH_BYTES)
        _check_fields(k, d, cls._REQUIRED, cls._OPTIONAL)
        ids = _check_ids(k, d["ids"])
        poses = _rows(k, "poses", d["poses"], len(ids), 5)
        reply = _choice(k, "reply", d.get("reply", "per_robot"), _REPLIES)
        return cls(_num(k, "t", d["t"]), ids, poses, reply)

    @classmethod
    def _decode_binary(cls, b: bytes) -> BatchedPoses:
        k = cls.KIND + " (binary)"
        try:
            t, n, flag = struct.unpack_from("<dIB", b, 4)
            (m,) = struct.unpack_from("<I", b, 17)
            ids_raw = b[21:21 + m]
            if len(ids_raw) != m:
                raise ProtocolError(f"{k}: truncated ids")
            ids = ids_raw.decode().split("\n") if m else []
            body = b[21 + m:]
        except (struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{k}: malformed: {exc}") from None
        if len(ids) != n or len(body) != 40 * n:
            raise ProtocolError(f"{k}: header says {n} robots, body has {len(ids)} ids and {len(body)} bytes")
        ids_t = _check_ids(k, ids)
        arr = np.frombuffer(body, dtype="<f8").reshape(n, 5).astype(np.float64)
        if not (math.isfinite(t) and np.isfinite(arr).all()):
            raise ProtocolError(f"{k}: a number is not finite")
        return cls(t, ids_t, arr, "batched" if flag else "per_robot", True)


@dataclass(frozen=True)
class BatchedCommands:
    """One tick's commands for the robots of a fleet, ``lodestar/cmds/{fleet}`` (addition to DESIGN 5).

    Attributes
    ----------
    t : float
        Controller's clock [s].
    seq : int
        Per-fleet sequence number.
    ids : tuple of str
        Robot ids.
    cmds : ndarray of shape (N, 4), dtype float64
        Rows ``[vx, vy, v, w]`` (m/s, m/s, m/s, rad/s), as `Command`.
    pose_t : ndarray of shape (N,), dtype float64
        ``t`` of the pose each row answers (NaN on the wire is not allowed: a
        robot without pose is not in the batch).
    states : tuple of str
        Controller state per robot.
    """

    t: float
    seq: int
    ids: tuple[str, ...]
    cmds: np.ndarray
    pose_t: np.ndarray
    states: tuple[str, ...] = field(default=())

    KIND: ClassVar[str] = "cmds"
    _REQUIRED: ClassVar[frozenset[str]] = frozenset({"t", "seq", "ids", "cmds", "pose_t", "states"})

    def encode(self, *, binary: bool = False) -> bytes:
        return encode_batched_commands(self.t, self.seq, self.ids, np.asarray(self.cmds).tolist(),
                                       np.asarray(self.pose_t).tolist(), list(self.states), binary=binary)

    @classmethod
    def decode(cls, payload: bytes) -> BatchedCommands:
        k = cls.KIND
        if len(payload) > MAX_BATCH_BYTES:
            raise ProtocolError(f"{k}: message of {len(payload)} bytes is larger than the limit of "
                                f"{MAX_BATCH_BYTES} bytes")
        if bytes(payload[:4]) == _BIN_CMDS_MAGIC:
            return cls._decode_binary(bytes(payload))
        d = _loads(k, payload, MAX_BATCH_BYTES)
        _check_fields(k, d, cls._REQUIRED, frozenset())
        ids = _check_ids(k, d["ids"])
        n = len(ids)
        cmds = _rows(k, "cmds", d["cmds"], n, 4)
        pt = _list(k, "pose_t", d["pose_t"])
        if len(pt) != n:
            raise ProtocolError(f"{k}: 'pose_t' has {len(pt)} values for {n} ids")
        pose_t = np.array([_num(k, "pose_t", v) for v in pt], dtype=np.float64)
        st = _list(k, "states", d["states"])
        if len(st) != n:
            raise ProtocolError(f"{k}: 'states' has {len(st)} values for {n} ids")
        states = tuple(_choice(k, "states", s, STATES) for s in st)
        return cls(_num(k, "t", d["t"]), _int(k, "seq", d["seq"]), ids, cmds, pose_t, states)

    @classmethod
    def _decode_binary(cls, b: bytes) -> BatchedCommands:
        k = cls.KIND + " (binary)"
        try:
            t, seq, n, m = struct.unpack_from("<dqII", b, 4)
            off = 4 + 24
            ids_raw = b[off:off + m]
            if len(ids_raw) != m:
                raise ProtocolError(f"{k}: truncated ids")
            ids = ids_raw.decode().split("\n") if m else []
            body = b[off + m:]
        except (struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{k}: malformed: {exc}") from None
        if len(ids) != n or len(body) != 41 * n:
            raise ProtocolError(f"{k}: header says {n} robots, body has {len(ids)} ids and {len(body)} bytes")
        ids_t = _check_ids(k, ids)
        cmds = np.frombuffer(body, dtype="<f8", count=4 * n).reshape(n, 4).astype(np.float64)
        pose_t = np.frombuffer(body, dtype="<f8", count=n, offset=32 * n).astype(np.float64)
        codes = np.frombuffer(body, dtype=np.uint8, count=n, offset=40 * n)
        if not (math.isfinite(t) and np.isfinite(cmds).all() and np.isfinite(pose_t).all()):
            raise ProtocolError(f"{k}: a number is not finite")
        if n and codes.max() >= len(STATES):
            raise ProtocolError(f"{k}: bad state code {int(codes.max())}")
        return cls(t, seq, ids_t, cmds, pose_t, tuple(STATES[c] for c in codes.tolist()))


_BIN_CMDS_MAGIC = b"LSC1"
_STATE_CODE = {s: n for n, s in enumerate(STATES)}
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def encode_batched_commands(t: float, seq: int, ids: list[str] | tuple[str, ...], cmds: list[list[float]],
                            pose_t: list[float], states: list[str], *, binary: bool = False) -> bytes:
    """The bytes of a `BatchedCommands` from plain lists (the node's hot path).

    Parameters
    ----------
    cmds : list of [vx, vy, v, w]
        One row per id (m/s, m/s, m/s, rad/s).
    pose_t : list of float
        ``t`` of the pose each row answers.
    states : list of str
        One of `STATES` per id.
    binary : bool
        Compact binary form (magic ``LSC1``, little-endian ``<dqII`` header of t,
        seq, N, byte length of the newline-joined UTF-8 ids, the ids, then
        N x 4 float64 commands, N float64 pose times and N uint8 state codes
        indexing `STATES`); default JSON.

    Raises
    ------
    ProtocolError
        If a number is not finite.
    """
    if binary:
        raw = "\n".join(ids).encode()
        c = np.asarray(cmds, dtype="<f8").reshape(-1, 4)
        pt = np.asarray(pose_t, dtype="<f8").reshape(-1)
        if not (np.isfinite(c).all() and np.isfinite(pt).all() and math.isfinite(t)):
            raise ProtocolError("cmds: cannot encode a number that is not finite")
        codes = np.fromiter((_STATE_CODE[s] for s in states), np.uint8, len(states))
        return (_BIN_CMDS_MAGIC + struct.pack("<dqII", t, seq, len(ids), len(raw)) + raw + c.tobytes()
                + pt.tobytes() + codes.tobytes())
    try:
        return _ENCODER.encode({"t": t, "seq": seq, "ids": list(ids), "cmds": cmds, "pose_t": pose_t,
                                "states": states}).encode()
    except ValueError as exc:
        raise ProtocolError(f"cmds: cannot encode: {exc}") from None
