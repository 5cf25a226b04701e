"""Many robots in one message: `BatchedPoses` and `BatchedCommands`, in JSON or the binary forms LSP1/LSC1.

The JSON forms are the msgspec Structs `BatchedPosesJSON` and `BatchedCommandsJSON` (their field types
are their checks and their JSON Schema); the public classes hold the rows as numpy arrays and choose the
form. Every decoder takes both forms, told apart by the 4-byte magic.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from itertools import chain
from typing import Annotated, ClassVar

import numpy as np
from msgspec import Meta, Struct

from clients.protocol._codec import ENCODER, not_finite, strict_decoder, too_large
from clients.protocol.errors import ProtocolError
from clients.protocol.keys import _ID_RE, ID_PATTERN
from clients.protocol.limits import MAX_BATCH_BYTES, STATES, NonNegative, Reply, RobotId, Seq
from planning.vocabulary import RobotState

__all__ = ["BatchedCommands", "BatchedCommandsJSON", "BatchedPoses", "BatchedPosesJSON",
           "encode_batched_commands"]

_BIN_MAGIC = b"LSP1"
_BIN_CMDS_MAGIC = b"LSC1"
_BIN_CMDS_HORIZON_MAGIC = b"LSC2"  # LSC1 and the rows' validity horizon (hold_s, brake)
_STATE_CODE = {s: n for n, s in enumerate(STATES)}
# msgspec writes a non-finite float as null; no field of a batch is ever null, and ids and state names
# never hold ',', '[' or ':', so an unquoted null after one of those is a NaN or an infinity.
_NULL = re.compile(rb"[,\[:]null")
#: Newline-joined robot ids (the binary forms' id block), each as `clients.protocol.keys` ``ID_PATTERN``.
_ID_CLASS = ID_PATTERN.strip("^$")
_IDS_RE = re.compile(rf"(?:{_ID_CLASS}\n)*{_ID_CLASS}")


class BatchedPosesJSON(Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True, gc=False):
    """The JSON form of `BatchedPoses` (``lodestar/poses/{fleet}``)."""

    t: Annotated[float, Meta(description="sender's clock for all poses [s]")]
    ids: Annotated[list[RobotId], Meta(description="robot ids, unique")]
    poses: Annotated[list[tuple[float, float, float, float, float]],
                     Meta(description="[x, y, yaw, vx, vy] per id: world frame, m, rad, m/s")]
    reply: Annotated[Reply, Meta(description="per_robot: a Command per robot; batched: one BatchedCommands "
                                             "per tick")] = "per_robot"


class BatchedCommandsJSON(Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True, gc=False):
    """The JSON form of `BatchedCommands` (``lodestar/cmds/{fleet}``)."""

    t: Annotated[float, Meta(description="controller's clock [s]")]
    seq: Annotated[Seq, Meta(description="per-fleet sequence number")]
    ids: Annotated[list[RobotId], Meta(description="robot ids, unique")]
    cmds: Annotated[list[tuple[float, float, float, float]],
                    Meta(description="[vx, vy, v, w] per id: m/s, m/s, m/s, rad/s")]
    pose_t: Annotated[list[float], Meta(description="t of the pose each row answers [s]")]
    states: Annotated[list[RobotState], Meta(description="controller state per id")]
    hold_s: Annotated[list[NonNegative | None] | None,
                      Meta(description="per id: safe unchanged until pose_t + hold_s on the robot's clock, "
                           "then brake [s]; null: no horizon for that row")] = None
    brake: Annotated[list[NonNegative | None] | None,
                     Meta(description="per id: deceleration counted on once hold_s has passed [m/s^2]; "
                          "null with a null hold_s")] = None

def _unique(kind: str, ids: list[str]) -> tuple[str, ...]:
    if len(set(ids)) != len(ids):
        seen: set[str] = set()
        dup = next(i for i in ids if i in seen or seen.add(i))
        raise ProtocolError(f"{kind}: ids: duplicate robot id {dup!r}", "duplicate", "ids")
    return tuple(ids)


def _binary_ids(kind: str, ids: list[str], joined: str | None = None) -> tuple[str, ...]:
    """``ids`` checked (each 1..64 of [A-Za-z0-9_-], unique); ``joined``: the same ids joined by newlines, as
    on the wire, checked by one regex pass (4-5x a match per id: 1000 ids in ~0.1 ms instead of 0.46)."""
    if joined is None or _IDS_RE.fullmatch(joined) is None:
        for rid in ids:
            if _ID_RE.fullmatch(rid) is None:
                raise ProtocolError(f"{kind}: ids: bad robot id {rid[:80]!r}: expected 1..64 characters of "
                                    "[A-Za-z0-9_-]", "bad_id", "ids")
    return _unique(kind, ids)


def _matrix(rows: list[tuple[float, ...]], n: int, width: int) -> np.ndarray:
    """``rows`` (n tuples of ``width`` floats) as an (n, width) float64 array (fromiter: ~2x np.array)."""
    return np.fromiter(chain.from_iterable(rows), np.float64, n * width).reshape(n, width)


def _same_length(kind: str, name: str, got: int, n: int) -> None:
    if got != n:
        raise ProtocolError(f"{kind}: {name}: {got} rows for {n} ids", "bad_shape", name)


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
    both forms; JSON (`BatchedPosesJSON`) stays the default.
    """

    t: float
    ids: tuple[str, ...]
    poses: np.ndarray
    reply: str = "per_robot"
    binary: bool = False

    KIND: ClassVar[str] = "poses"

    def encode(self, *, binary: bool = False) -> bytes:
        arr = np.ascontiguousarray(self.poses, dtype="<f8")
        if not (math.isfinite(self.t) and np.isfinite(arr).all()):
            raise not_finite(self.KIND)
        if binary:
            ids = "\n".join(self.ids).encode()
            return (_BIN_MAGIC + struct.pack("<dIB", self.t, len(self.ids), self.reply == "batched")
                    + struct.pack("<I", len(ids)) + ids + arr.tobytes())
        return ENCODER.encode(BatchedPosesJSON(float(self.t), list(self.ids), arr.reshape(-1, 5).tolist(),
                                               self.reply))

    @classmethod
    def decode(cls, payload: bytes) -> BatchedPoses:
        """The batch in ``payload`` (JSON or binary); raises `ProtocolError` (with ``reason``)."""
        k = cls.KIND
        if len(payload) > MAX_BATCH_BYTES:
            raise too_large(k, len(payload), MAX_BATCH_BYTES)
        if bytes(payload[:4]) == _BIN_MAGIC:
            return cls._decode_binary(bytes(payload))
        return _poses_json(payload)

    @classmethod
    def _decode_binary(cls, b: bytes) -> BatchedPoses:
        k = cls.KIND + " (binary)"
        try:
            t, n, flag = struct.unpack_from("<dIB", b, 4)
            (m,) = struct.unpack_from("<I", b, 17)
            ids_raw = b[21:21 + m]
            if len(ids_raw) != m:
                raise ProtocolError(f"{k}: truncated ids", "bad_binary")
            joined = ids_raw.decode()
            ids = joined.split("\n") if m else []
            body = b[21 + m:]
        except (struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{k}: malformed: {exc}", "bad_binary") from None
        if len(ids) != n or len(body) != 40 * n:
            raise ProtocolError(f"{k}: header says {n} robots, body has {len(ids)} ids and {len(body)} bytes",
                                "bad_binary")
        ids_t = _binary_ids(k, ids, joined)
        arr = np.frombuffer(body, dtype="<f8").reshape(n, 5).astype(np.float64)
        if not (math.isfinite(t) and np.isfinite(arr).all()):
            raise ProtocolError(f"{k}: a number is not finite", "not_finite")
        return cls(t, ids_t, arr, "batched" if flag else "per_robot", True)


@dataclass(frozen=True)
class BatchedCommands:
    """One tick's commands for the robots of a fleet, ``lodestar/cmds/{fleet}`` (an addition).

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
    states : tuple of RobotState
        Controller state per robot.
    hold_s : ndarray of shape (N,), dtype float64, or None
        Each row's validity horizon [s], as `clients.protocol.Command` ``hold_s``: the
        command is safe unchanged until ``pose_t + hold_s`` on the robot's clock, then
        the robot brakes along it at ``brake`` or harder
        (`clients.command_filter.command_hold`). NaN: no horizon for that row (a
        zero command of a robot still planning, a plugin controller's map); None: no
        row has one (older controllers, ``--no-safety``). Addition.
    brake : ndarray of shape (N,), dtype float64, or None
        Deceleration [m/s^2] the safety layer counted on once ``hold_s`` has passed;
        NaN exactly where ``hold_s`` is. Addition.
    """

    t: float
    seq: int
    ids: tuple[str, ...]
    cmds: np.ndarray
    pose_t: np.ndarray
    states: tuple[str, ...] = field(default=())
    hold_s: np.ndarray | None = None
    brake: np.ndarray | None = None

    KIND: ClassVar[str] = "cmds"

    def encode(self, *, binary: bool = False) -> bytes:
        horizon = None if self.hold_s is None else (np.asarray(self.hold_s).tolist(),
                                                     np.asarray(self.brake).tolist())
        return encode_batched_commands(self.t, self.seq, self.ids, np.asarray(self.cmds).tolist(),
                                       np.asarray(self.pose_t).tolist(), list(self.states), binary=binary,
                                       hold_s=None if horizon is None else horizon[0],
                                       brake=None if horizon is None else horizon[1])

    @classmethod
    def decode(cls, payload: bytes) -> BatchedCommands:
        """The batch in ``payload`` (JSON or binary); raises `ProtocolError` (with ``reason``)."""
        k = cls.KIND
        if len(payload) > MAX_BATCH_BYTES:
            raise too_large(k, len(payload), MAX_BATCH_BYTES)
        magic = bytes(payload[:4])
        if magic in (_BIN_CMDS_MAGIC, _BIN_CMDS_HORIZON_MAGIC):
            return cls._decode_binary(bytes(payload), magic == _BIN_CMDS_HORIZON_MAGIC)
        return _cmds_json(payload)

    @classmethod
    def _decode_binary(cls, b: bytes, horizon: bool = False) -> BatchedCommands:
        k = cls.KIND + " (binary)"
        width = 57 if horizon else 41  # bytes a row: 4 + 1 (+ 2) float64 and a state code
        try:
            t, seq, n, m = struct.unpack_from("<dqII", b, 4)
            off = 4 + 24
            ids_raw = b[off:off + m]
            if len(ids_raw) != m:
                raise ProtocolError(f"{k}: truncated ids", "bad_binary")
            joined = ids_raw.decode()
            ids = joined.split("\n") if m else []
            body = b[off + m:]
        except (struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{k}: malformed: {exc}", "bad_binary") from None
        if len(ids) != n or len(body) != width * n:
            raise ProtocolError(f"{k}: header says {n} robots, body has {len(ids)} ids and {len(body)} bytes",
                                "bad_binary")
        ids_t = _binary_ids(k, ids, joined)
        cmds = np.frombuffer(body, dtype="<f8", count=4 * n).reshape(n, 4).astype(np.float64)
        pose_t = np.frombuffer(body, dtype="<f8", count=n, offset=32 * n).astype(np.float64)
        codes = np.frombuffer(body, dtype=np.uint8, count=n, offset=40 * n)
        if not (math.isfinite(t) and np.isfinite(cmds).all() and np.isfinite(pose_t).all()):
            raise ProtocolError(f"{k}: a number is not finite", "not_finite")
        if n and codes.max() >= len(STATES):
            raise ProtocolError(f"{k}: states: bad state code {int(codes.max())}", "bad_value", "states")
        hold = brake = None
        if horizon:
            hold = np.frombuffer(body, dtype="<f8", count=n, offset=41 * n).astype(np.float64)
            brake = np.frombuffer(body, dtype="<f8", count=n, offset=49 * n).astype(np.float64)
            _check_horizon(k, hold, brake)
        return cls(t, seq, ids_t, cmds, pose_t, tuple(STATES[c] for c in codes.tolist()), hold, brake)


def _poses_from_json(m: BatchedPosesJSON) -> BatchedPoses:
    ids = _unique("poses", m.ids)
    _same_length("poses", "poses", len(m.poses), len(ids))
    return BatchedPoses(m.t, ids, _matrix(m.poses, len(ids), 5), m.reply)


def _cmds_from_json(m: BatchedCommandsJSON) -> BatchedCommands:
    ids = _unique("cmds", m.ids)
    n = len(ids)
    _same_length("cmds", "cmds", len(m.cmds), n)
    _same_length("cmds", "pose_t", len(m.pose_t), n)
    _same_length("cmds", "states", len(m.states), n)
    hold = brake = None
    if m.hold_s is not None or m.brake is not None:
        if m.hold_s is None or m.brake is None:
            raise ProtocolError("cmds: hold_s and brake come together", "bad_value",
                                "brake" if m.brake is None else "hold_s")
        _same_length("cmds", "hold_s", len(m.hold_s), n)
        _same_length("cmds", "brake", len(m.brake), n)
        nan = math.nan
        hold = np.array([nan if h is None else h for h in m.hold_s], dtype=np.float64)
        brake = np.array([nan if b is None else b for b in m.brake], dtype=np.float64)
        _check_horizon("cmds", hold, brake)
    return BatchedCommands(m.t, m.seq, ids, _matrix(m.cmds, n, 4), np.array(m.pose_t, dtype=np.float64),
                           tuple(m.states), hold, brake)


def _check_horizon(kind: str, hold: np.ndarray, brake: np.ndarray) -> None:
    """Refuse a horizon that is not ``NaN`` (none) in both columns or finite and >= 0 in both."""
    if len(hold) and hold.min() >= 0.0 and brake.min() >= 0.0 and hold.max() < math.inf > brake.max():
        return  # every row has one (the common batch; a NaN makes min and max NaN, which compares False)
    none = np.isnan(hold)
    if not np.array_equal(none, np.isnan(brake)):
        raise ProtocolError(f"{kind}: hold_s and brake: a row has one without the other", "bad_value",
                            "brake")
    if not (np.isfinite(hold[~none]).all() and np.isfinite(brake[~none]).all()):
        raise ProtocolError(f"{kind}: hold_s or brake: a number is not finite", "not_finite")
    if (hold[~none] < 0.0).any() or (brake[~none] < 0.0).any():
        raise ProtocolError(f"{kind}: hold_s and brake: expected numbers >= 0.0", "bad_value", "hold_s")


# the JSON forms decode as every message does (clients.protocol._codec.strict_decoder), then become arrays
_poses_json = strict_decoder(BatchedPosesJSON, "poses", MAX_BATCH_BYTES, _poses_from_json).__func__
_cmds_json = strict_decoder(BatchedCommandsJSON, "cmds", MAX_BATCH_BYTES, _cmds_from_json).__func__


def encode_batched_commands(t: float, seq: int, ids: list[str] | tuple[str, ...],
                            cmds: list[list[float]] | np.ndarray, pose_t: list[float], states: list[str], *,
                            binary: bool = False, hold_s: list[float] | np.ndarray | None = None,
                            brake: list[float] | np.ndarray | None = None) -> bytes:
    """The bytes of a `BatchedCommands` from plain lists or arrays (the node's hot path).

    Parameters
    ----------
    t : float
        Controller's clock [s].
    seq : int
        Per-fleet sequence number.
    ids : sequence of str
        Robot ids.
    cmds : list of [vx, vy, v, w], or ndarray of shape (N, 4)
        One row per id (m/s, m/s, m/s, rad/s).
    pose_t : list of float
        ``t`` of the pose each row answers.
    states : list of str
        One of `STATES` per id.
    binary : bool
        Compact binary form (magic ``LSC1``, little-endian ``<dqII`` header of t,
        seq, N, byte length of the newline-joined UTF-8 ids, the ids, then
        N x 4 float64 commands, N float64 pose times and N uint8 state codes
        indexing `STATES`; with a horizon magic ``LSC2`` and then N float64
        ``hold_s`` and N float64 ``brake``, NaN for a row without); default JSON
        (`BatchedCommandsJSON`, ``null`` for a row without).
    hold_s, brake : list of float, optional
        Each row's validity horizon [s] and the braking counted on after it
        [m/s^2] (`BatchedCommands`), NaN in both for a row without one. Without
        them (or with NaN in every row) the batch is written as before the
        addition (no field, ``LSC1``), which older decoders read.

    Raises
    ------
    ProtocolError
        If a number is not finite (reason ``not_finite``), or a horizon is
        negative or comes without its braking (``bad_value``).
    """
    hb = None
    if hold_s is not None:
        if brake is None:
            raise ProtocolError("cmds: hold_s and brake come together", "bad_value", "brake")
        hb = np.asarray(hold_s, dtype="<f8").reshape(-1), np.asarray(brake, dtype="<f8").reshape(-1)
        _same_length("cmds", "hold_s", len(hb[0]), len(ids))
        _same_length("cmds", "brake", len(hb[1]), len(ids))
        _check_horizon("cmds", *hb)
        if len(hb[0]) == 0 or np.isnan(hb[0][0]) and np.isnan(hb[0]).all():
            hb = None
    if binary:
        raw = "\n".join(ids).encode()
        c = np.asarray(cmds, dtype="<f8").reshape(-1, 4)
        pt = np.asarray(pose_t, dtype="<f8").reshape(-1)
        if not (np.isfinite(c).all() and np.isfinite(pt).all() and math.isfinite(t)):
            raise not_finite("cmds")
        codes = bytes(map(_STATE_CODE.__getitem__, states))  # ~1.5x np.fromiter of a generator
        head = _BIN_CMDS_MAGIC if hb is None else _BIN_CMDS_HORIZON_MAGIC
        out = (head + struct.pack("<dqII", t, seq, len(ids), len(raw)) + raw + c.tobytes() + pt.tobytes()
               + codes)
        return out if hb is None else out + hb[0].tobytes() + hb[1].tobytes()
    if isinstance(cmds, np.ndarray):
        cmds = cmds.tolist()
    if hb is None:
        out = ENCODER.encode(BatchedCommandsJSON(t, seq, list(ids), cmds, pose_t, states))
        end = len(out)
    else:  # null is a row without a horizon there (checked above), so the scan for non-finite stops before
        h, b = ([None if v != v else v for v in col.tolist()] for col in hb)
        out = ENCODER.encode(BatchedCommandsJSON(t, seq, list(ids), cmds, pose_t, states, h, b))
        end = out.rfind(b',"hold_s":')
    if _NULL.search(out, 0, end) is not None or not math.isfinite(t):
        raise not_finite("cmds")
    return out
