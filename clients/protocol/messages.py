"""The per-robot messages (and tracks, paths, plans) as frozen dataclasses with strict codecs.

`Pose`, `Command` (and the fast encoders `encode_pose`, `encode_command`), `Goal`, `Track`/`Tracks`,
`PathMsg`, `TimedPlan`, `Status`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from clients.protocol._checks import (
    _check_fields,
    _choice,
    _dumps,
    _finite,
    _int,
    _list,
    _loads,
    _num,
    _str,
    _tname,
    _xy,
)
from clients.protocol.errors import ProtocolError
from clients.protocol.keys import _ID_RE, MAX_ID_LENGTH, check_id
from clients.protocol.limits import _MAP_ID_RE, KINEMATICS, MAX_BATCH_BYTES, MAX_MESSAGE_BYTES, STATES

__all__ = ["Command", "Goal", "PathMsg", "Pose", "Status", "TimedPlan", "Track", "Tracks", "encode_command",
           "encode_pose"]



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
