"""Decode and encode speed of the wire protocol against a plain msgspec Struct (`lodestar bench wire`).

For each case it times, in the same run and interleaved:

- ``ours``: the public call (`Pose.decode`, `Pose.decode_fields`, `Tracks.decode`, `BatchedPoses.decode`,
  `Command.decode`, `encode_pose`, `encode_command`);
- ``peer``: a plain ``msgspec.Struct`` written here with the same checks (the same field types and
  bounds, unknown fields refused, the byte limit, for tracks the int-id conversion and the duplicate
  check, for batches the id pattern, the row count and the numpy array), called directly;
- ``raw``: the peer's bare ``Decoder.decode`` / ``Encoder.encode`` (types only: no byte limit, no
  after-checks), the floor;
- ``old``: the json-based decoder Lodestar had before (stdlib ``json`` plus hand-written checks,
  kept below for this comparison only).

``ratio`` is ours / peer (the goal: at most 1.5 for a pose and for 500 tracks); ``old_x`` is old / ours
(how many times faster than before). Times are microseconds of thread CPU time per call
(``time.thread_time``: what one core spends, not the time the process waits for a core on a shared
machine), the best of ``--rounds`` rounds of about ``--round-ms`` each, the garbage collector on as
in a running node, the columns' rounds interleaved.

    lodestar bench wire [--round-ms MS] [--rounds R] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import json
import math
import time
import timeit
from collections.abc import Callable
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
from msgspec import Meta, Struct

from bench._report import add_json_argument, emit, format_table
from clients import protocol as wire
from planning.vocabulary import RobotState

GOAL_RATIO = 1.5
_ID = Annotated[str, Meta(pattern=wire.ID_PATTERN)]


# ----------------------------------------------------------------- the peer: plain Structs, same checks

class PeerPose(Struct, forbid_unknown_fields=True):
    t: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float


class PeerTrack(Struct, forbid_unknown_fields=True):
    id: Annotated[str, Meta(max_length=64)] | int
    x: float
    y: float
    vx: float
    vy: float
    radius: Annotated[float, Meta(ge=0.0)]


class PeerTracks(Struct, forbid_unknown_fields=True):
    t: float
    tracks: list[PeerTrack]


class PeerPoses(Struct, forbid_unknown_fields=True):
    t: float
    ids: list[_ID]
    poses: list[tuple[float, float, float, float, float]]
    reply: Literal["per_robot", "batched"] = "per_robot"


class PeerCommand(Struct, forbid_unknown_fields=True, omit_defaults=True):
    t: float
    vx: float
    vy: float
    v: float
    w: float
    seq: Annotated[int, Meta(ge=-(2**63), le=2**63 - 1)]
    pose_t: float | None = None
    state: RobotState | None = None
    worker: _ID | None = None


_pose_dec = msgspec.json.Decoder(PeerPose)
_tracks_dec = msgspec.json.Decoder(PeerTracks)
_poses_dec = msgspec.json.Decoder(PeerPoses)
_cmd_dec = msgspec.json.Decoder(PeerCommand)
_enc = msgspec.json.Encoder()


def peer_pose(b: bytes) -> PeerPose:
    if len(b) > wire.MAX_MESSAGE_BYTES:
        raise ValueError("too large")
    return _pose_dec.decode(b)


def peer_tracks(b: bytes) -> PeerTracks:
    if len(b) > wire.MAX_BATCH_BYTES:
        raise ValueError("too large")
    m = _tracks_dec.decode(b)
    for tr in m.tracks:
        if type(tr.id) is int:
            tr.id = str(tr.id)
    if len({tr.id for tr in m.tracks}) != len(m.tracks):
        raise ValueError("duplicate track id")
    return m


def peer_poses(b: bytes) -> tuple[float, tuple[str, ...], np.ndarray]:
    if len(b) > wire.MAX_BATCH_BYTES:
        raise ValueError("too large")
    m = _poses_dec.decode(b)
    if len(set(m.ids)) != len(m.ids) or len(m.poses) != len(m.ids):
        raise ValueError("bad ids")
    return m.t, tuple(m.ids), np.array(m.poses, dtype=np.float64).reshape(len(m.ids), 5)


def peer_cmd(b: bytes) -> PeerCommand:
    if len(b) > wire.MAX_MESSAGE_BYTES:
        raise ValueError("too large")
    return _cmd_dec.decode(b)


def peer_encode_pose(t: float, x: float, y: float, yaw: float, vx: float, vy: float) -> bytes:
    if not math.isfinite(t + x + y + yaw + vx + vy):
        raise ValueError("not finite")
    return _enc.encode(PeerPose(t, x, y, yaw, vx, vy))


def peer_encode_command(t: float, vx: float, vy: float, v: float, w: float, seq: int, pose_t: float,
                        state: str, worker: str) -> bytes:
    if not math.isfinite(t + vx + vy + v + w + pose_t):
        raise ValueError("not finite")
    return _enc.encode(PeerCommand(t, vx, vy, v, w, seq, pose_t, state, worker))


# ----------------------------------------------------------------- the old decoders (stdlib json + checks)

def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed")


_OLD = json.JSONDecoder(parse_constant=_reject_constant)
_POSE_KEYS = frozenset({"t", "x", "y", "yaw", "vx", "vy"})
_TRACK_KEYS = frozenset({"id", "x", "y", "vx", "vy", "radius"})


def _old_loads(b: bytes, limit: int) -> dict[str, Any]:
    if len(b) > limit:
        raise ValueError("too large")
    obj = _OLD.decode(b.decode("utf-8"))
    if type(obj) is not dict:
        raise ValueError("expected an object")
    return obj


def _old_num(v: Any) -> float:
    t = type(v)
    if t is float:
        if v - v != 0.0:
            raise ValueError("not finite")
        return v
    if t is int:
        return float(v)
    raise ValueError("must be a number")


def old_pose(b: bytes) -> tuple[float, ...]:
    d = _old_loads(b, wire.MAX_MESSAGE_BYTES)
    if d.keys() == _POSE_KEYS:  # the old hot path: six plain finite floats
        t, x, y, yaw, vx, vy = d["t"], d["x"], d["y"], d["yaw"], d["vx"], d["vy"]
        if (type(t) is float and type(x) is float and type(y) is float and type(yaw) is float
                and type(vx) is float and type(vy) is float and math.isfinite(t + x + y + yaw + vx + vy)):
            return t, x, y, yaw, vx, vy
    if d.keys() != _POSE_KEYS:
        raise ValueError("fields")
    return tuple(_old_num(d[k]) for k in ("t", "x", "y", "yaw", "vx", "vy"))


def old_tracks(b: bytes) -> tuple[float, list[tuple]]:
    d = _old_loads(b, wire.MAX_BATCH_BYTES)
    if d.keys() != {"t", "tracks"} or type(d["tracks"]) is not list:
        raise ValueError("fields")
    out, seen = [], set()
    for item in d["tracks"]:
        if type(item) is not dict or item.keys() != _TRACK_KEYS:
            raise ValueError("track fields")
        tid = item["id"]
        if type(tid) is int:
            tid = str(tid)
        if type(tid) is not str or len(tid) > 64 or tid in seen:
            raise ValueError("track id")
        seen.add(tid)
        radius = _old_num(item["radius"])
        if radius < 0:
            raise ValueError("radius")
        out.append((tid, _old_num(item["x"]), _old_num(item["y"]), _old_num(item["vx"]), _old_num(item["vy"]),
                    radius))
    return _old_num(d["t"]), out


# ----------------------------------------------------------------- cases

def payloads(rng: np.random.Generator) -> dict[str, bytes]:
    """The measured messages (seeded: every run decodes the same bytes)."""
    v = rng.uniform(-50, 50, 6)
    pose = wire.encode_pose(1765870000.123456, *v[1:])
    tracks = wire.Tracks(1765870000.5, tuple(
        wire.Track(f"obj-{k}", *map(float, rng.uniform(-50, 50, 2)), *map(float, rng.uniform(-1, 1, 2)),
                   float(rng.uniform(0.2, 0.6))) for k in range(500))).encode()
    poses = wire.BatchedPoses(1765870000.25, tuple(f"r{k}" for k in range(1000)),
                              rng.uniform(-50, 50, (1000, 5))).encode()
    cmd = wire.encode_command(1765870000.1, *map(float, rng.uniform(-1, 1, 4)), 12345, 1765870000.05,
                              "navigating", "w0")
    return {"pose": pose, "tracks500": tracks, "poses1000": poses, "cmd": cmd}


def cases(p: dict[str, bytes]) -> list[tuple[str, int, dict[str, Callable[[], Any]]]]:
    """``(name, payload bytes, {column: call})`` for every measured case."""
    pose, tracks, poses, cmd = p["pose"], p["tracks500"], p["poses1000"], p["cmd"]
    pv = wire.Pose.decode(pose)
    args = (pv.t, pv.x, pv.y, pv.yaw, pv.vx, pv.vy)
    c = wire.Command.decode(cmd)
    cargs = (c.t, c.vx, c.vy, c.v, c.w, c.seq, c.pose_t, c.state, c.worker)
    return [
        ("pose decode", len(pose), {"ours": lambda: wire.Pose.decode(pose), "peer": lambda: peer_pose(pose),
                                    "raw": lambda: _pose_dec.decode(pose), "old": lambda: old_pose(pose)}),
        ("pose decode_fields", len(pose), {"ours": lambda: wire.Pose.decode_fields(pose),
                                           "peer": lambda: peer_pose(pose),
                                           "raw": lambda: _pose_dec.decode(pose),
                                           "old": lambda: old_pose(pose)}),
        ("500 tracks decode", len(tracks), {"ours": lambda: wire.Tracks.decode(tracks),
                                            "peer": lambda: peer_tracks(tracks),
                                            "raw": lambda: _tracks_dec.decode(tracks),
                                            "old": lambda: old_tracks(tracks)}),
        ("1000 batched poses decode", len(poses), {"ours": lambda: wire.BatchedPoses.decode(poses),
                                                   "peer": lambda: peer_poses(poses),
                                                   "raw": lambda: _poses_dec.decode(poses)}),
        ("command decode", len(cmd), {"ours": lambda: wire.Command.decode(cmd), "peer": lambda: peer_cmd(cmd),
                                      "raw": lambda: _cmd_dec.decode(cmd)}),
        ("encode_pose", len(pose), {"ours": lambda: wire.encode_pose(*args),
                                    "peer": lambda: peer_encode_pose(*args),
                                    "raw": lambda: _enc.encode(PeerPose(*args))}),
        ("encode_command", len(cmd), {"ours": lambda: wire.encode_command(*cargs),
                                      "peer": lambda: peer_encode_command(*cargs),
                                      "raw": lambda: _enc.encode(PeerCommand(*cargs))}),
    ]


def check_same_values(p: dict[str, bytes]) -> None:
    """Ours, the peer and the old decoder read the same numbers (timing wrong answers is worthless)."""
    assert wire.Pose.decode_fields(p["pose"]) == tuple(msgspec.structs.astuple(peer_pose(p["pose"]))) \
        == old_pose(p["pose"])
    ours = [(t.id, t.x, t.y, t.vx, t.vy, t.radius) for t in wire.Tracks.decode(p["tracks500"]).tracks]
    assert ours == [msgspec.structs.astuple(t) for t in peer_tracks(p["tracks500"]).tracks] \
        == old_tracks(p["tracks500"])[1]
    batch = p["poses1000"]
    np.testing.assert_array_equal(wire.BatchedPoses.decode(batch).poses, peer_poses(batch)[2])


def measure(call: Callable[[], Any], number: int) -> float:
    """One round of ``number`` calls with the garbage collector on, as in a running node [us of thread CPU
    time per call: time the process is descheduled on a shared machine does not count]."""
    timer = timeit.Timer(call, setup="import gc; gc.enable()", timer=time.thread_time)
    return timer.timeit(number) / number * 1e6


def calls_per_round(call: Callable[[], Any], round_s: float) -> int:
    """How many calls make a round of about ``round_s`` seconds (at least 5)."""
    once = min(timeit.Timer(call).repeat(repeat=3, number=3)) / 3
    return max(5, int(round_s / max(once, 1e-9)))


def run(round_ms: float = 5.0, rounds: int = 25, seed: int = 0) -> list[dict[str, Any]]:
    """Every case's best round per column (rounds interleaved: ours and its peers share the machine)."""
    p = payloads(np.random.default_rng(seed))
    check_same_values(p)
    rows = []
    for name, size, calls in cases(p):
        n = calls_per_round(calls["peer"], round_ms / 1e3)
        best: dict[str, float] = {k: math.inf for k in calls}
        for _ in range(rounds):
            for k, call in calls.items():
                best[k] = min(best[k], measure(call, n))
        ratio = best["ours"] / best["peer"]
        row = {"case": name, "bytes": size, "calls": n, "ours_us": best["ours"], "peer_us": best["peer"],
               "raw_us": best["raw"], "old_us": best.get("old"), "ratio": ratio,
               "old_x": best["old"] / best["ours"] if "old" in best else None}
        if name in ("pose decode", "500 tracks decode"):
            row["goal"] = GOAL_RATIO
            row["met"] = ratio <= GOAL_RATIO
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lodestar bench wire", description=__doc__.split("\n\n")[0])
    ap.add_argument("--round-ms", type=float, default=5.0, help="length of one round [ms] (default 5)")
    ap.add_argument("--rounds", type=int, default=25, help="rounds per column; the best counts (default 25)")
    add_json_argument(ap)
    args = ap.parse_args(argv)
    if not (args.round_ms > 0 and args.rounds >= 1):
        ap.error("--round-ms must be > 0 and --rounds >= 1")
    rows = run(args.round_ms, args.rounds)
    cols = ["case", "bytes", "calls", "ours_us", "peer_us", "raw_us", "old_us", "ratio", "old_x", "goal",
            "met"]
    title = ("wire codec: thread CPU microseconds per call (best round); ratio = ours / peer (a plain "
             "msgspec Struct with the same checks); old_x = old json decoder / ours")
    emit({"benchmark": "wire", "round_ms": args.round_ms, "rounds": args.rounds, "goal_ratio": GOAL_RATIO,
          "rows": rows}, format_table(rows, cols, title=title), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
