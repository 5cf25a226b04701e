"""Lodestar's wire protocol over Zenoh: key expressions, messages, strict codecs.

This module is the contract a robot-side user installs without FastAPI
(docs/architecture.md section 5); the controller node, simulated robots, fleets and benchmarks all
speak it by importing it. Python, numpy and msgspec; no Zenoh import. The reference
for users, with the JSON Schema of every message: docs/protocol.md.

Keys (disjoint prefixes, one kind per prefix)::

    lodestar/pose/{robot}          robot -> controller       Pose
    lodestar/poses/{fleet}         fleet -> controller       BatchedPoses
    lodestar/poses/{fleet}/[{group}/]{worker}   fleet -> that worker   BatchedPoses of the robots it owns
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

Messages are JSON objects (compact, UTF-8), declared as ``msgspec`` Structs
whose field types are both their checks and their JSON Schema. ``decode`` is
strict: bad JSON, a missing or unknown field, a wrong type, a bool where a
number belongs, NaN or infinite numbers, a bad id, a value out of its bounds,
and a payload larger than the kind's limit (`MAX_MESSAGE_BYTES` for one robot's
message, `MAX_BATCH_BYTES` for batched poses/commands, tracks and paths) each
raise `ProtocolError` naming the field and the problem, with a short stable
``reason`` code (`REASONS`: bad_json, missing_field, unknown_field, wrong_type,
not_finite, out_of_range, too_large, bad_id, ...). Each message has one
encoder (the fast ``encode_*`` functions build the message and share it).

Times ``t`` are seconds (float) on the *sender's* clock. Receivers never compare
them with their own clock: the controller judges a pose's age on its own
receive clock (monotonic), and ``Command.pose_t`` echoes the ``t`` of the pose a
command answers, so a robot measures pose-to-command latency on its own clock.

Additions to the original design card's section 5 (optional fields, all backward
compatible; docs/architecture.md lists the departures):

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
  A fleet that watches the controllers' liveliness sends each worker only the
  rows of the robots it owns, on ``lodestar/poses/{fleet}/[{group}/]{worker}``
  (`owner_poses_key`; same message; each worker answers its share on
  ``lodestar/cmds/{fleet}``); ``lodestar/poses/**`` (`POSES_ALL_SUB`) hears every
  batch, `fleet_from_poses_key` reads the fleet from either key.
- ``BatchedCommands``: ``{"t", "seq", "ids", "cmds": [[vx, vy, v, w], ...],
  "pose_t": [...], "states": [...], "hold_s"?: [...], "brake"?: [...]}``: the last two
  are each row's validity horizon as a ``Command``'s (null: none for that row; left
  out, and binary ``LSC1``, when no row has one; binary ``LSC2`` with them).
- Both batches have a compact binary form behind a flag (``encode(binary=True)``;
  magic ``LSP1`` / ``LSC1``, numpy rows); a controller answers binary poses
  with binary commands. JSON stays the default and every decoder takes both.
- States add "planning" (goal known, plan pending: zero commands), "idle"
  (the controller's robot without a path) and "waiting" (holding for another
  robot to clear a passage; ``Status.waiting_for`` names it) to the design card's five.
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

The package's modules: `keys` (prefixes, ids, key builders), `errors` (`ProtocolError`), `limits` (size
limits, states, kinematics), `messages` (the per-robot messages), `batches` (batched poses and commands).
Import from ``clients.protocol``; every public name is re-exported here.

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
clients.protocol.ProtocolError: pose: NaN is not allowed (JSON is malformed: invalid character (byte 14))
>>> try:
...     Pose.decode(b'{"t": 1, "x": true, "y": 0, "yaw": 0, "vx": 0, "vy": 0}')
... except ProtocolError as exc:
...     print(exc, "|", exc.reason, "|", exc.field)
pose: x: expected a number, got bool | wrong_type | x
"""

from __future__ import annotations

from clients.protocol.batches import (
    BatchedCommands,
    BatchedCommandsJSON,
    BatchedPoses,
    BatchedPosesJSON,
    encode_batched_commands,
)
from clients.protocol.errors import REASONS, ProtocolError
from clients.protocol.keys import (
    ALIVE_CONTROLLER_PREFIX,
    ALIVE_CONTROLLER_SUB,
    ALIVE_PREFIX,
    ALIVE_ROBOT_PREFIX,
    ALIVE_ROBOT_SUB,
    CMD_PREFIX,
    CMD_SUB,
    CMDS_PREFIX,
    CMDS_SUB,
    GOAL_PREFIX,
    GOAL_SUB,
    ID_PATTERN,
    MAX_ID_LENGTH,
    PATH_PREFIX,
    PATH_SUB,
    PLAN_PREFIX,
    PLAN_SUB,
    POSE_PREFIX,
    POSE_SUB,
    POSES_ALL_SUB,
    POSES_PREFIX,
    POSES_SUB,
    PREFIX,
    STATUS_PREFIX,
    STATUS_SUB,
    TRACKS_PREFIX,
    TRACKS_SUB,
    alive_controller_key,
    alive_robot_key,
    check_id,
    cmd_key,
    cmds_key,
    fleet_from_poses_key,
    goal_key,
    owner_poses_key,
    owner_poses_sub,
    path_key,
    plan_key,
    pose_key,
    poses_key,
    robot_from_key,
    status_key,
    tracks_key,
)
from clients.protocol.limits import KINEMATICS, MAX_BATCH_BYTES, MAX_MESSAGE_BYTES, REPLIES, STATES
from clients.protocol.messages import (
    Command,
    Goal,
    PathMsg,
    Pose,
    Status,
    TimedPlan,
    Track,
    Tracks,
    encode_command,
    encode_pose,
)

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
    "ID_PATTERN",
    "KINEMATICS",
    "MAX_BATCH_BYTES",
    "MAX_ID_LENGTH",
    "MAX_MESSAGE_BYTES",
    "PATH_PREFIX",
    "PATH_SUB",
    "PLAN_PREFIX",
    "PLAN_SUB",
    "POSES_PREFIX",
    "POSES_ALL_SUB",
    "POSES_SUB",
    "POSE_PREFIX",
    "POSE_SUB",
    "PREFIX",
    "REASONS",
    "REPLIES",
    "STATES",
    "STATUS_PREFIX",
    "STATUS_SUB",
    "TRACKS_PREFIX",
    "TRACKS_SUB",
    "BatchedCommands",
    "BatchedCommandsJSON",
    "BatchedPoses",
    "BatchedPosesJSON",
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
    "owner_poses_key",
    "owner_poses_sub",
    "fleet_from_poses_key",
    "robot_from_key",
    "status_key",
    "tracks_key",
]
