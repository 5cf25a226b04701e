"""Key expressions of the protocol: prefixes, subscription patterns, identifiers and key builders.

Identifiers (robot, fleet, source, node id) are 1 to 64 characters of
``[A-Za-z0-9_-]``; anything else in a key is a `ProtocolError`.
"""

from __future__ import annotations

import re

from clients.protocol.errors import ProtocolError

__all__ = [
    "ALIVE_CONTROLLER_PREFIX", "ALIVE_CONTROLLER_SUB", "ALIVE_PREFIX", "ALIVE_ROBOT_PREFIX",
    "ALIVE_ROBOT_SUB",
    "CMDS_PREFIX", "CMDS_SUB", "CMD_PREFIX", "CMD_SUB", "GOAL_PREFIX", "GOAL_SUB", "ID_PATTERN",
    "MAX_ID_LENGTH",
    "PATH_PREFIX", "PATH_SUB", "PLAN_PREFIX", "PLAN_SUB", "POSES_ALL_SUB", "POSES_PREFIX", "POSES_SUB",
    "POSE_PREFIX",
    "POSE_SUB", "PREFIX", "STATUS_PREFIX", "STATUS_SUB", "TRACKS_PREFIX", "TRACKS_SUB",
    "TRAFFIC_LEAD_PREFIX", "TRAFFIC_TURNS_PREFIX",
    "alive_controller_key", "alive_robot_key", "check_id", "cmd_key", "cmds_key", "fleet_from_poses_key",
    "goal_key", "owner_poses_key", "owner_poses_sub", "path_key", "plan_key", "pose_key", "poses_key",
    "robot_from_key", "status_key", "tracks_key", "traffic_lead_key", "traffic_turns_key",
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
#: Fleet traffic shared by the controller workers of a group (``service.traffic_share``): routes and
#: positions to the worker leading the group's turns, and its path changes back to each robot's owner.
TRAFFIC_LEAD_PREFIX = "lodestar/traffic/lead"
TRAFFIC_TURNS_PREFIX = "lodestar/traffic/turns"

#: Subscription patterns (one chunk wildcard: ids never contain '/').
POSE_SUB = POSE_PREFIX + "/*"
POSES_SUB = POSES_PREFIX + "/*"
#: Every batch of poses, the per-owner ones (``lodestar/poses/{fleet}/[{group}/]{worker}``) too: for observers
#: (views, recorders, obstacle feeds); a controller worker hears `POSES_SUB` and its own `owner_poses_sub`.
POSES_ALL_SUB = POSES_PREFIX + "/**"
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

#: An identifier, as a regular expression (anchored; the JSON Schema ``pattern`` of id fields).
ID_PATTERN = "^[A-Za-z0-9_-]{1,64}$"
_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")

# --------------------------------------------------------------------------- keys


def check_id(value: str, what: str = "robot id") -> str:
    """Return ``value`` if it is a valid identifier, else raise `ProtocolError`."""
    if not isinstance(value, str) or _ID_RE.fullmatch(value) is None:
        shown = value[:80] if isinstance(value, str) else type(value).__name__
        raise ProtocolError(f"bad {what} {shown!r}: expected 1..{MAX_ID_LENGTH} characters of [A-Za-z0-9_-]",
                            "bad_id")
    return value


def pose_key(robot: str) -> str:
    """``lodestar/pose/{robot}``."""
    return f"{POSE_PREFIX}/{check_id(robot)}"


def poses_key(fleet: str) -> str:
    """``lodestar/poses/{fleet}``."""
    return f"{POSES_PREFIX}/{check_id(fleet, 'fleet id')}"


def owner_poses_key(fleet: str, worker: str, group: str = "") -> str:
    """``lodestar/poses/{fleet}/[{group}/]{worker}``: the rows of ``fleet``'s robots that ``worker`` owns.

    A batched fleet that watches the controllers' liveliness sends each live worker of its group only the
    robots it owns (`clients.ownership.owner`), on this key, which that worker alone subscribes to
    (`owner_poses_sub`); docs/sharding.md, "Batched fleets".
    """
    return _worker_key(f"{POSES_PREFIX}/{check_id(fleet, 'fleet id')}", worker, group)


def owner_poses_sub(worker: str, group: str = "") -> str:
    """``lodestar/poses/*/[{group}/]{worker}``: every fleet's per-owner batch for ``worker`` of ``group``."""
    return _worker_key(POSES_PREFIX + "/*", worker, group)


def fleet_from_poses_key(key: str) -> str:
    """The fleet of a batch key, ``lodestar/poses/{fleet}`` or ``lodestar/poses/{fleet}/[{group}/]{worker}``.

    Raises
    ------
    ProtocolError
        If ``key`` is not under ``lodestar/poses/``, has more than three segments after it, or any of
        them is malformed.
    """
    key = str(key)
    head = POSES_PREFIX + "/"
    if not key.startswith(head):
        raise ProtocolError(f"key {key[:100]!r} is not under {head!r}", "bad_value")
    parts = key[len(head):].split("/")
    if len(parts) > 3:
        raise ProtocolError(f"key {key[:100]!r}: expected {head}{{fleet}}[/[{{group}}/]{{worker}}]",
                            "bad_value")
    for part in parts[1:]:
        check_id(part, "worker or group id in key " + repr(key[:100]))
    return check_id(parts[0], "id in key " + repr(key[:100]))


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


def _worker_key(prefix: str, worker: str, group: str) -> str:
    head = f"{prefix}/{check_id(group, 'workers group')}" if group else prefix
    return f"{head}/{check_id(worker, 'node id')}"


def traffic_lead_key(leader: str, group: str = "") -> str:
    """``lodestar/traffic/lead/[{group}/]{leader}``: what the workers of ``group`` tell its traffic leader."""
    return _worker_key(TRAFFIC_LEAD_PREFIX, leader, group)


def traffic_turns_key(worker: str, group: str = "") -> str:
    """``lodestar/traffic/turns/[{group}/]{worker}``: the traffic leader's path changes for ``worker``'s
    robots."""
    return _worker_key(TRAFFIC_TURNS_PREFIX, worker, group)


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
        raise ProtocolError(f"key {key[:100]!r} is not under {head!r}", "bad_value")
    return check_id(key[len(head):], "id in key " + repr(key[:100]))
