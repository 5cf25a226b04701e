"""Many robots in one message: `BatchedPoses` and `BatchedCommands`, in JSON or the binary forms LSP1/LSC1."""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from clients.protocol._checks import _check_fields, _choice, _dumps, _int, _list, _loads, _num, _tname
from clients.protocol.errors import ProtocolError
from clients.protocol.keys import _ID_RE
from clients.protocol.limits import _REPLIES, MAX_BATCH_BYTES, STATES

__all__ = ["BatchedCommands", "BatchedPoses", "encode_batched_commands"]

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
