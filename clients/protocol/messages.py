"""The per-robot messages (and tracks, paths, plans) as frozen, strict ``msgspec`` Structs.

`Pose`, `Command` (and the fast encoders `encode_pose`, `encode_command`, which build the same Struct
and share its encoder), `Goal`, `Track`/`Tracks`, `PathMsg`, `TimedPlan`, `Status`.

Each message is a ``msgspec.Struct`` (``frozen``, ``forbid_unknown_fields``, optional fields left out
when None): its field types are its checks and its JSON Schema (docs/protocol.md). ``decode`` refuses
with a `ProtocolError` that names the field and carries a ``reason``; ``encode`` refuses numbers that
are not finite (JSON has no NaN). World frame, metres, seconds, radians throughout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from math import isfinite
from typing import Annotated, Any, ClassVar

from msgspec import Meta, Struct
from msgspec.structs import astuple, force_setattr

from clients.protocol._codec import ENCODER, finite, not_finite, strict_decoder
from clients.protocol.errors import ProtocolError
from clients.protocol.keys import _ID_RE
from clients.protocol.limits import (
    _MAP_ID_RE,
    KINEMATICS,
    MAX_BATCH_BYTES,
    MAX_MESSAGE_BYTES,
    Code,
    Detail,
    GoalId,
    MapId,
    MapName,
    NonNegative,
    Radius,
    RobotId,
    Seq,
    Speed,
    TrackId,
)
from planning.vocabulary import Kinematics, RobotState

__all__ = ["Command", "Goal", "PathMsg", "Pose", "Status", "TimedPlan", "Track", "Tracks", "encode_command",
           "encode_pose"]

# gc=False: the messages hold only numbers, strings and tuples of them, so they can never be part of a
# reference cycle; untracked, they cost the garbage collector nothing (a 500-track message is 501 objects).
_MSG = {"frozen": True, "forbid_unknown_fields": True, "omit_defaults": True, "gc": False}
_encode = ENCODER.encode


class Pose(Struct, **_MSG):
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

    t: Annotated[float, Meta(description="sender's clock [s]")]
    x: Annotated[float, Meta(description="world frame x [m]")]
    y: Annotated[float, Meta(description="world frame y [m]")]
    yaw: Annotated[float, Meta(description="heading, counter-clockwise from +x [rad]")]
    vx: Annotated[float, Meta(description="world frame velocity x [m/s]")]
    vy: Annotated[float, Meta(description="world frame velocity y [m/s]")]

    KIND: ClassVar[str] = "pose"
    decode: ClassVar[Callable[[bytes], Pose]]
    decode_fields: ClassVar[Callable[[bytes], tuple[float, float, float, float, float, float]]]

    def encode(self) -> bytes:
        """Compact JSON; raises `ProtocolError` (``not_finite``) for a number that is not finite."""
        t, x, y, yaw, vx, vy = self.t, self.x, self.y, self.yaw, self.vx, self.vy
        if not isfinite(t + x + y + yaw + vx + vy) and not finite(t, x, y, yaw, vx, vy):
            raise not_finite(self.KIND)
        return _encode(self)

    def as_row(self) -> list[float]:
        """``[x, y, yaw, vx, vy]``, the row shape of `BatchedPoses` and the controller step."""
        return [self.x, self.y, self.yaw, self.vx, self.vy]


class Command(Struct, **_MSG):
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
        latency measurement on the robot's own clock. Addition to the design card.
    state : RobotState or None
        The robot's controller state at this tick (one of `STATES`). Addition.
    worker : str or None
        Id of the controller worker that sent it (a robot follows only its owner). Addition.
    hold_s : float or None
        Validity horizon [s]: the command is safe to drive unchanged until ``pose_t + hold_s`` on the
        robot's clock (the time in force the safety layer's wall rule bounded it with, counted from the
        pose it answers: a tick plus that pose's age and the delivery, `planning.safety.command_horizon`);
        with no newer command by then the robot brakes along it at ``brake`` or harder
        (`clients.command_filter.command_hold`). None: no horizon (older controllers; the robot's own
        cmd_vel timeout applies). Addition.
    brake : float or None
        Deceleration [m/s^2] the safety layer counted on once ``hold_s`` has passed (sent with
        ``hold_s``). Addition.
    """

    t: Annotated[float, Meta(description="controller's wall clock at the scheduled start of the tick [s]")]
    vx: Annotated[float, Meta(description="holonomic command, world frame x [m/s]")]
    vy: Annotated[float, Meta(description="holonomic command, world frame y [m/s]")]
    v: Annotated[float, Meta(description="diff-drive forward speed [m/s]")]
    w: Annotated[float, Meta(description="diff-drive yaw rate, counter-clockwise [rad/s]")]
    seq: Annotated[Seq, Meta(description="per-robot sequence number, +1 per command")]
    pose_t: Annotated[float | None,
                      Meta(description="t of the pose this command answers (that pose's clock) [s]")] = None
    state: Annotated[RobotState | None, Meta(description="the robot's controller state at this tick")] = None
    worker: Annotated[RobotId | None, Meta(description="id of the controller worker that sent it")] = None
    hold_s: Annotated[NonNegative | None,
                      Meta(description="safe unchanged until pose_t + hold_s on the robot's clock, then "
                           "brake [s]")] = None
    brake: Annotated[NonNegative | None,
                     Meta(description="deceleration counted on once hold_s has passed [m/s^2]")] = None

    KIND: ClassVar[str] = "cmd"
    decode: ClassVar[Callable[[bytes], Command]]

    @property
    def is_zero(self) -> bool:
        """True for a stop command (all velocities zero)."""
        return self.vx == 0.0 and self.vy == 0.0 and self.v == 0.0 and self.w == 0.0

    def encode(self) -> bytes:
        """Compact JSON, None fields left out; raises `ProtocolError` (``not_finite``) for a number that
        is not finite."""
        t, vx, vy, v, w, pt = self.t, self.vx, self.vy, self.v, self.w, self.pose_t
        if pt is None:
            pt = 0.0
        hs = (self.hold_s or 0.0) + (self.brake or 0.0)
        if not isfinite(t + vx + vy + v + w + pt + hs) and not finite(t, vx, vy, v, w, pt, hs):
            raise not_finite(self.KIND)
        return _encode(self)


def encode_pose(t: float, x: float, y: float, yaw: float, vx: float, vy: float) -> bytes:
    """``Pose(...).encode()`` from plain numbers (ints, numpy scalars; for fleets of many robots).

    Raises
    ------
    ProtocolError
        If a number is not finite (reason ``not_finite``).
    """
    return Pose(float(t), float(x), float(y), float(yaw), float(vx), float(vy)).encode()


def encode_command(t: float, vx: float, vy: float, v: float, w: float, seq: int,
                   pose_t: float | None = None, state: str | None = None,
                   worker: str | None = None, hold_s: float | None = None,
                   brake: float | None = None) -> bytes:
    """``Command(...).encode()`` from plain values (the node's hot path); a ``pose_t`` that is not
    finite is left out, and so is the horizon (``hold_s``, ``brake``) without a ``pose_t`` or when
    either is not finite (it counts from the pose).

    Raises
    ------
    ProtocolError
        If a velocity or ``t`` is not finite (reason ``not_finite``).
    """
    if pose_t is not None:
        pose_t = float(pose_t)
        if not isfinite(pose_t):
            pose_t = None
    if hold_s is not None:
        hold_s, brake = float(hold_s), float(brake) if brake is not None else math.nan
        if pose_t is None or not isfinite(hold_s + brake) or hold_s < 0.0 or brake < 0.0:
            hold_s = brake = None
    else:
        brake = None
    return Command(float(t), float(vx), float(vy), float(v), float(w), int(seq), pose_t, state,
                   worker, hold_s, brake).encode()


class Goal(Struct, **_MSG):
    """A navigation goal, ``lodestar/goal/{robot}``.

    Attributes
    ----------
    x, y : float
        World frame goal position [m].
    map_id : str or None
        Map of the store to plan on (1..128 of [A-Za-z0-9_.:-]); None: the controller's default map.
    radius : float or None
        Robot radius [m], in [0, 100]; None: the controller's default. Addition to the design card.
    max_speed : float or None
        Robot speed limit [m/s], in (0, 100]; None: the controller's default. Addition.
    kinematics : Kinematics or None
        "holonomic" or "diff-drive"; None: the controller's default. Addition.
    goal_id : str or None
        Free label chosen by the sender (up to 128 characters), echoed in `Status`. Addition.
    planner : str or None
        Name of a registered global planner ("astar", "anyangle", or a plugin's); None: the node's
        default. Addition.

    Constructing a Goal checks the same bounds as decoding one (`ProtocolError`).
    """

    x: Annotated[float, Meta(description="world frame goal x [m]")]
    y: Annotated[float, Meta(description="world frame goal y [m]")]
    map_id: Annotated[MapId | None,
                      Meta(description="map to plan on; null: the controller's default map")] = None
    radius: Annotated[Radius | None,
                      Meta(description="robot radius [m]; null: the controller's default")] = None
    max_speed: Annotated[Speed | None,
                         Meta(description="robot speed limit [m/s]; null: the controller's default")] = None
    kinematics: Annotated[Kinematics | None,
                          Meta(description="motion model; null: the controller's default")] = None
    goal_id: Annotated[GoalId | None,
                       Meta(description="free label chosen by the sender, echoed in Status")] = None
    planner: Annotated[RobotId | None,
                       Meta(description="a registered global planner (astar, anyangle, ...)")] = None

    KIND: ClassVar[str] = "goal"
    decode: ClassVar[Callable[[bytes], Goal]]

    def __post_init__(self) -> None:  # decoding checked these already; a Goal built in code is checked here
        k = self.KIND
        if not finite(self.x, self.y):
            raise ProtocolError(f"{k}: x and y must be finite numbers", "not_finite", "x")
        mid = self.map_id
        if mid is not None and (type(mid) is not str or _MAP_ID_RE.fullmatch(mid) is None):
            raise ProtocolError(f"{k}: map_id: bad map id {str(mid)[:80]!r}: expected 1..128 of "
                                "[A-Za-z0-9_.:-]", "bad_id", "map_id")
        r = self.radius
        if r is not None and not (finite(r) and 0.0 <= r <= 100.0):
            raise ProtocolError(f"{k}: radius: {r!r} must be within [0, 100] m", "out_of_range", "radius")
        ms = self.max_speed
        if ms is not None and not (finite(ms) and 0.0 < ms <= 100.0):
            raise ProtocolError(f"{k}: max_speed: {ms!r} must be within (0, 100] m/s", "out_of_range",
                                "max_speed")
        if self.kinematics is not None and self.kinematics not in KINEMATICS:
            raise ProtocolError(f"{k}: kinematics: must be one of {', '.join(KINEMATICS)}", "bad_value",
                                "kinematics")
        pl = self.planner
        if pl is not None and (type(pl) is not str or _ID_RE.fullmatch(pl) is None):
            raise ProtocolError(f"{k}: planner: bad planner name {str(pl)[:80]!r}: expected 1..64 of "
                                "[A-Za-z0-9_-]", "bad_id", "planner")

    def same_target(self, other: Goal | None) -> bool:
        """True if ``other`` asks for the same place on the same map with the same robot parameters."""
        return other is not None and (self.x, self.y, self.map_id, self.radius, self.max_speed,
                                      self.kinematics, self.planner) == (
            other.x, other.y, other.map_id, other.radius, other.max_speed, other.kinematics, other.planner)

    def encode(self) -> bytes:
        return ENCODER.encode(self)  # __post_init__ made sure every number is finite


class Track(Struct, frozen=True, forbid_unknown_fields=True, gc=False):
    """One tracked moving obstacle: world position [m], velocity [m/s], disc radius [m] (>= 0).

    ``id`` is a string of up to 64 characters; an integer on the wire is accepted and turned into its
    decimal string by `Tracks.decode`.
    """

    id: Annotated[TrackId,
                  Meta(description="obstacle id, unique per source (an integer reads as its decimal string)")]
    x: Annotated[float, Meta(description="world frame x [m]")]
    y: Annotated[float, Meta(description="world frame y [m]")]
    vx: Annotated[float, Meta(description="world frame velocity x [m/s]")]
    vy: Annotated[float, Meta(description="world frame velocity y [m/s]")]
    radius: Annotated[NonNegative, Meta(description="disc radius [m]")]

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "y": self.y, "vx": self.vx, "vy": self.vy, "radius": self.radius}


class Tracks(Struct, frozen=True, forbid_unknown_fields=True, gc=False):
    """Moving obstacles seen by one source, ``lodestar/tracks/{source}``.

    ``t`` is the source's clock [s]; ``tracks`` the obstacles, whose ids are unique per source.
    """

    t: Annotated[float, Meta(description="the source's clock [s]")]
    tracks: Annotated[tuple[Track, ...], Meta(description="the obstacles seen")]

    KIND: ClassVar[str] = "tracks"
    decode: ClassVar[Callable[[bytes], Tracks]]

    def encode(self) -> bytes:
        if not finite(self.t, *(v for tr in self.tracks for v in (tr.x, tr.y, tr.vx, tr.vy, tr.radius))):
            raise not_finite(self.KIND)
        return ENCODER.encode(self)


class PathMsg(Struct, frozen=True, forbid_unknown_fields=True, gc=False):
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

    t: Annotated[float, Meta(description="controller's clock [s]")]
    map_id: Annotated[MapName, Meta(description="map the path was planned on")]
    waypoints: Annotated[tuple[tuple[float, float], ...],
                         Meta(description="[x, y] world frame [m], start to goal")]
    length: Annotated[float, Meta(description="sum of segment lengths [m]")]

    KIND: ClassVar[str] = "path"
    decode: ClassVar[Callable[[bytes], PathMsg]]

    def encode(self) -> bytes:
        if not finite(self.t, self.length, *(v for p in self.waypoints for v in p)):
            raise not_finite(self.KIND)
        return ENCODER.encode(self)


class TimedPlan(Struct, frozen=True, forbid_unknown_fields=True, gc=False):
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

    t: Annotated[float, Meta(description="controller's clock when the plan was made [s]")]
    map_id: Annotated[MapName, Meta(description="map the plan is on")]
    points: Annotated[tuple[tuple[float, float, float], ...],
                      Meta(description="[x, y, t]: world frame [m], controller-clock time due [s]")]

    KIND: ClassVar[str] = "plan"
    decode: ClassVar[Callable[[bytes], TimedPlan]]

    def encode(self) -> bytes:
        if not finite(self.t, *(v for p in self.points for v in p)):
            raise not_finite(self.KIND)
        return ENCODER.encode(self)


class Status(Struct, **_MSG):
    """A robot's controller state, ``lodestar/status/{robot}``.

    Attributes
    ----------
    t : float
        Controller's clock [s].
    state : RobotState
        One of `STATES`.
    code : str or None
        With ``failed``: the planner's error code (docs/architecture.md section 4, e.g. NO_VALID_PATH),
        up to 64 characters.
    detail : str or None
        Human-readable reason, up to 1024 characters.
    goal_id : str or None
        The goal's ``goal_id``, if it had one.
    distance : float or None
        Straight-line distance to the goal [m].
    waiting_for : str or None
        With ``waiting``: the robot this one holds for. Addition.
    """

    t: Annotated[float, Meta(description="controller's clock [s]")]
    state: Annotated[RobotState, Meta(description="the robot's controller state")]
    code: Annotated[Code | None,
                    Meta(description="with failed: the planner's error code, e.g. NO_VALID_PATH")] = None
    detail: Annotated[Detail | None, Meta(description="human-readable reason")] = None
    goal_id: Annotated[GoalId | None, Meta(description="the goal's goal_id, if it had one")] = None
    distance: Annotated[float | None, Meta(description="straight-line distance to the goal [m]")] = None
    waiting_for: Annotated[RobotId | None,
                           Meta(description="with waiting: the robot this one holds for")] = None

    KIND: ClassVar[str] = "status"
    decode: ClassVar[Callable[[bytes], Status]]

    def encode(self) -> bytes:
        if not finite(self.t, 0.0 if self.distance is None else self.distance):
            raise not_finite(self.KIND)
        return ENCODER.encode(self)


def _checked_tracks(msg: Tracks) -> Tracks:
    """Integer track ids to their decimal strings; refuse a repeated id (what a type cannot say)."""
    tracks = msg.tracks
    ids = [tr.id for tr in tracks]
    if int in set(map(type, ids)):
        for tr in tracks:
            if type(tr.id) is int:
                force_setattr(tr, "id", str(tr.id))
        ids = [tr.id for tr in tracks]
    if len(set(ids)) != len(ids):
        seen: set[str] = set()
        dup = next(i for i in ids if i in seen or seen.add(i))
        raise ProtocolError(f"tracks: duplicate track id {dup!r}", "duplicate", "tracks")
    return msg


# One strict decode per message: byte limit, msgspec decode, reasons (clients.protocol._codec.strict_decoder).
Pose.decode = strict_decoder(Pose, "pose", MAX_MESSAGE_BYTES)
Pose.decode_fields = strict_decoder(Pose, "pose", MAX_MESSAGE_BYTES, astuple, doc=(
    "``(t, x, y, yaw, vx, vy)`` of a pose payload, validated as `Pose.decode` (the node's hot path)."))
Command.decode = strict_decoder(Command, "cmd", MAX_MESSAGE_BYTES)
Goal.decode = strict_decoder(Goal, "goal", MAX_MESSAGE_BYTES)
Tracks.decode = strict_decoder(Tracks, "tracks", MAX_BATCH_BYTES, _checked_tracks)
PathMsg.decode = strict_decoder(PathMsg, "path", MAX_BATCH_BYTES)
TimedPlan.decode = strict_decoder(TimedPlan, "plan", MAX_BATCH_BYTES)
Status.decode = strict_decoder(Status, "status", MAX_MESSAGE_BYTES)
