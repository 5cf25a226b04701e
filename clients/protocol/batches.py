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
from clients.protocol.keys import _ID_RE
from clients.protocol.limits import MAX_BATCH_BYTES, STATES, Reply, RobotId, Seq
from planning.vocabulary import RobotState

__all__ = ["BatchedCommands", "BatchedCommandsJSON", "BatchedPoses", "BatchedPosesJSON",
           "encode_batched_commands"]

_BIN_MAGIC = b"LSP1"
_BIN_CMDS_MAGIC = b"LSC1"
_STATE_CODE = {s: n for n, s in enumerate(STATES)}
# msgspec writes a non-finite float as null; no field of a batch is ever null, and ids and state names
# never hold ',', '[' or ':', so an unquoted null after one of those is a NaN or an infinity.
_NULL = re.compile(rb"[,\[:]null")


class BatchedPosesJSON(Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True, gc=False):
    """The JSON form of `BatchedPoses` (``lodestar/poses/{fleet}``)."""

    t: Annotated[float, Meta(description="sender's clock for all poses [s]")]
    ids: Annotated[list[RobotId], Meta(description="robot ids, unique")]
    poses: Annotated[list[tuple[float, float, float, float, float]],
                     Meta(description="[x, y, yaw, vx, vy] per id: world frame, m, rad, m/s")]
    reply: Annotated[Reply, Meta(description="per_robot: a Command per robot; batched: one BatchedCommands "
                                             "per tick")] = "per_robot"


class BatchedCommandsJSON(Struct, frozen=True, forbid_unknown_fields=True, gc=False):
    """The JSON form of `BatchedCommands` (``lodestar/cmds/{fleet}``)."""

    t: Annotated[float, Meta(description="controller's clock [s]")]
    seq: Annotated[Seq, Meta(description="per-fleet sequence number")]
    ids: Annotated[list[RobotId], Meta(description="robot ids, unique")]
    cmds: Annotated[list[tuple[float, float, float, float]],
                    Meta(description="[vx, vy, v, w] per id: m/s, m/s, m/s, rad/s")]
    pose_t: Annotated[list[float], Meta(description="t of the pose each row answers [s]")]
    states: Annotated[list[RobotState], Meta(description="controller state per id")]




def _unique(kind: str, ids: list[str]) -> tuple[str, ...]:
    if len(set(ids)) != len(ids):
        seen: set[str] = set()
        dup = next(i for i in ids if i in seen or seen.add(i))
        raise ProtocolError(f"{kind}: ids: duplicate robot id {dup!r}", "duplicate", "ids")
    return tuple(ids)


def _binary_ids(kind: str, ids: list[str]) -> tuple[str, ...]:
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
            ids = ids_raw.decode().split("\n") if m else []
            body = b[21 + m:]
        except (struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{k}: malformed: {exc}", "bad_binary") from None
        if len(ids) != n or len(body) != 40 * n:
            raise ProtocolError(f"{k}: header says {n} robots, body has {len(ids)} ids and {len(body)} bytes",
                                "bad_binary")
        ids_t = _binary_ids(k, ids)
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
    """

    t: float
    seq: int
    ids: tuple[str, ...]
    cmds: np.ndarray
    pose_t: np.ndarray
    states: tuple[str, ...] = field(default=())

    KIND: ClassVar[str] = "cmds"

    def encode(self, *, binary: bool = False) -> bytes:
        return encode_batched_commands(self.t, self.seq, self.ids, np.asarray(self.cmds).tolist(),
                                       np.asarray(self.pose_t).tolist(), list(self.states), binary=binary)

    @classmethod
    def decode(cls, payload: bytes) -> BatchedCommands:
        """The batch in ``payload`` (JSON or binary); raises `ProtocolError` (with ``reason``)."""
        k = cls.KIND
        if len(payload) > MAX_BATCH_BYTES:
            raise too_large(k, len(payload), MAX_BATCH_BYTES)
        if bytes(payload[:4]) == _BIN_CMDS_MAGIC:
            return cls._decode_binary(bytes(payload))
        return _cmds_json(payload)

    @classmethod
    def _decode_binary(cls, b: bytes) -> BatchedCommands:
        k = cls.KIND + " (binary)"
        try:
            t, seq, n, m = struct.unpack_from("<dqII", b, 4)
            off = 4 + 24
            ids_raw = b[off:off + m]
            if len(ids_raw) != m:
                raise ProtocolError(f"{k}: truncated ids", "bad_binary")
            ids = ids_raw.decode().split("\n") if m else []
            body = b[off + m:]
        except (struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{k}: malformed: {exc}", "bad_binary") from None
        if len(ids) != n or len(body) != 41 * n:
            raise ProtocolError(f"{k}: header says {n} robots, body has {len(ids)} ids and {len(body)} bytes",
                                "bad_binary")
        ids_t = _binary_ids(k, ids)
        cmds = np.frombuffer(body, dtype="<f8", count=4 * n).reshape(n, 4).astype(np.float64)
        pose_t = np.frombuffer(body, dtype="<f8", count=n, offset=32 * n).astype(np.float64)
        codes = np.frombuffer(body, dtype=np.uint8, count=n, offset=40 * n)
        if not (math.isfinite(t) and np.isfinite(cmds).all() and np.isfinite(pose_t).all()):
            raise ProtocolError(f"{k}: a number is not finite", "not_finite")
        if n and codes.max() >= len(STATES):
            raise ProtocolError(f"{k}: states: bad state code {int(codes.max())}", "bad_value", "states")
        return cls(t, seq, ids_t, cmds, pose_t, tuple(STATES[c] for c in codes.tolist()))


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
    return BatchedCommands(m.t, m.seq, ids, _matrix(m.cmds, n, 4), np.array(m.pose_t, dtype=np.float64),
                           tuple(m.states))


# the JSON forms decode as every message does (clients.protocol._codec.strict_decoder), then become arrays
_poses_json = strict_decoder(BatchedPosesJSON, "poses", MAX_BATCH_BYTES, _poses_from_json).__func__
_cmds_json = strict_decoder(BatchedCommandsJSON, "cmds", MAX_BATCH_BYTES, _cmds_from_json).__func__


def encode_batched_commands(t: float, seq: int, ids: list[str] | tuple[str, ...], cmds: list[list[float]],
                            pose_t: list[float], states: list[str], *, binary: bool = False) -> bytes:
    """The bytes of a `BatchedCommands` from plain lists (the node's hot path).

    Parameters
    ----------
    t : float
        Controller's clock [s].
    seq : int
        Per-fleet sequence number.
    ids : sequence of str
        Robot ids.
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
        indexing `STATES`); default JSON (`BatchedCommandsJSON`).

    Raises
    ------
    ProtocolError
        If a number is not finite (reason ``not_finite``).
    """
    if binary:
        raw = "\n".join(ids).encode()
        c = np.asarray(cmds, dtype="<f8").reshape(-1, 4)
        pt = np.asarray(pose_t, dtype="<f8").reshape(-1)
        if not (np.isfinite(c).all() and np.isfinite(pt).all() and math.isfinite(t)):
            raise not_finite("cmds")
        codes = np.fromiter((_STATE_CODE[s] for s in states), np.uint8, len(states))
        return (_BIN_CMDS_MAGIC + struct.pack("<dqII", t, seq, len(ids), len(raw)) + raw + c.tobytes()
                + pt.tobytes() + codes.tobytes())
    out = ENCODER.encode(BatchedCommandsJSON(t, seq, list(ids), cmds, pose_t, states))
    if _NULL.search(out) is not None or not math.isfinite(t):
        raise not_finite("cmds")
    return out
