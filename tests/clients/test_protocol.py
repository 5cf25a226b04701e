"""The wire protocol: keys, round trips, and every way a payload is refused."""

from __future__ import annotations

import contextlib
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clients import protocol as wire
from clients.protocol import (
    BatchedCommands,
    BatchedPoses,
    Command,
    Goal,
    PathMsg,
    Pose,
    ProtocolError,
    Status,
    Track,
    Tracks,
)

TRACK = {"id": "a", "x": 0, "y": 0, "vx": 0, "vy": 0, "radius": 1}
POSE = {"t": 1.5, "x": 1.0, "y": 2.0, "yaw": 0.5, "vx": 0.1, "vy": -0.2}


def j(obj) -> bytes:
    return json.dumps(obj).encode()


# --------------------------------------------------------------------------- keys


def test_key_builders_follow_design_section_5():
    assert wire.pose_key("r1") == "lodestar/pose/r1"
    assert wire.cmd_key("r1") == "lodestar/cmd/r1"
    assert wire.goal_key("r1") == "lodestar/goal/r1"
    assert wire.tracks_key("lidar-1") == "lodestar/tracks/lidar-1"
    assert wire.path_key("r1") == "lodestar/path/r1"
    assert wire.status_key("r1") == "lodestar/status/r1"
    assert wire.poses_key("fleet_A") == "lodestar/poses/fleet_A"
    assert wire.cmds_key("fleet_A") == "lodestar/cmds/fleet_A"
    assert wire.alive_controller_key("n1") == "lodestar/alive/controller/n1"
    assert wire.alive_robot_key("r1") == "lodestar/alive/robot/r1"
    assert wire.POSE_SUB == "lodestar/pose/*" and wire.GOAL_SUB == "lodestar/goal/*"


@pytest.mark.parametrize("bad", ["", "a/b", "a b", "r.1", "x" * 65, "é", "*", "**"])
def test_bad_robot_ids_are_refused_in_builders_and_keys(bad):
    with pytest.raises(ProtocolError, match="robot id"):
        wire.pose_key(bad)
    with pytest.raises(ProtocolError):
        wire.robot_from_key("lodestar/pose/" + bad, wire.POSE_PREFIX)


def test_robot_from_key():
    assert wire.robot_from_key("lodestar/cmd/" + "a" * 64, wire.CMD_PREFIX) == "a" * 64
    with pytest.raises(ProtocolError, match="not under"):
        wire.robot_from_key("lodestar/cmd/r1", wire.POSE_PREFIX)


# --------------------------------------------------------------------------- round trips


def test_round_trips_of_every_message():
    msgs = [
        Pose(1.0, 2.0, 3.0, 0.5, 0.1, -0.1),
        Command(1.0, 0.1, 0.2, 0.0, 0.0, 7),
        Command(1.0, 0.0, 0.0, 0.3, -0.2, 8, pose_t=0.95, state="stale"),
        Goal(1.0, 2.0),
        Goal(1.0, 2.0, map_id="a" * 64, radius=0.3, max_speed=0.8, kinematics="diff-drive", goal_id="g-1"),
        Tracks(2.0, (Track("o1", 1.0, 2.0, -0.5, 0.0, 0.2), Track("o2", 3.0, 2.0, 0.0, 0.0, 0.5))),
        Tracks(2.0),
        PathMsg(1.0, "m1", ((0.0, 0.0), (1.5, 2.5)), math.hypot(1.5, 2.5)),
        Status(1.0, "failed", code="NO_VALID_PATH", detail="walled in", goal_id="g", distance=3.0),
        Status(1.0, "navigating"),
    ]
    for m in msgs:
        assert type(m).decode(m.encode()) == m


def test_encoding_is_compact_json_with_optional_fields_left_out():
    assert Goal(1.0, 2.0).encode() == b'{"x":1.0,"y":2.0}'
    assert json.loads(Command(1.0, 0.0, 0.0, 0.0, 0.0, 1).encode()) == {
        "t": 1.0, "vx": 0.0, "vy": 0.0, "v": 0.0, "w": 0.0, "seq": 1}


def test_fast_encoders_give_the_same_bytes():
    fast = wire.encode_pose(1.5, 2, 3, 0.5, np.float64(0.1), -0.2)
    assert fast == Pose(1.5, 2.0, 3.0, 0.5, 0.1, -0.2).encode()
    c = Command(1.5, 0.1, -0.2, 0.0, 0.0, 7, pose_t=1.25, state="navigating")
    assert wire.encode_command(1.5, 0.1, -0.2, 0.0, 0.0, 7, 1.25, "navigating") == c.encode()
    with pytest.raises(ProtocolError, match="not finite"):
        wire.encode_command(math.nan, 0, 0, 0, 0, 1)
    with pytest.raises(ProtocolError, match="not finite"):
        wire.encode_pose(0, math.inf, 0, 0, 0, 0)
    with pytest.raises(ProtocolError, match="cannot encode"):
        Pose(0.0, math.nan, 0.0, 0.0, 0.0, 0.0).encode()


def test_integers_are_accepted_as_numbers():
    assert Pose.decode(j({**POSE, "x": 3})).x == 3.0


@pytest.mark.parametrize("binary", [False, True])
def test_batched_poses_round_trip(binary):
    rows = np.arange(15, dtype=float).reshape(3, 5) / 7
    m = BatchedPoses(3.25, ("a", "b", "c"), rows, "batched")
    back = BatchedPoses.decode(m.encode(binary=binary))
    assert back.ids == m.ids and back.t == m.t and back.reply == "batched"
    np.testing.assert_array_equal(back.poses, rows)
    assert BatchedPoses.decode(BatchedPoses(1.0, (), np.zeros((0, 5))).encode()).ids == ()


@pytest.mark.parametrize("binary", [False, True])
def test_batched_commands_round_trip(binary):
    m = BatchedCommands(1.0, 4, ("a", "b"), np.array([[0.1, 0.2, 0, 0], [0, 0, 0.3, 0.4]]),
                        np.array([0.5, 0.6]), ("navigating", "stale"))
    back = BatchedCommands.decode(m.encode(binary=binary))
    assert back.ids == m.ids and back.seq == 4 and back.states == m.states
    np.testing.assert_array_equal(back.cmds, m.cmds)
    np.testing.assert_array_equal(back.pose_t, m.pose_t)


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(("payload", "match"), [
    (b"{", "bad JSON"),
    (b"\xff", "bad JSON"),
    (b"[1, 2]", "expected a JSON object"),
    (b'"pose"', "expected a JSON object"),
    (j({k: v for k, v in POSE.items() if k != "yaw"}), "missing field 'yaw'"),
    (j({**POSE, "z": 0}), "unknown field 'z'"),
    (j({**POSE, "x": "1"}), "'x' must be a number, got a string"),
    (j({**POSE, "x": True}), "'x' must be a number, got a bool"),
    (j({**POSE, "x": None}), "'x' must be a number, got null"),
    (j({**POSE, "x": [1]}), "'x' must be a number, got an array"),
    (b'{"t": NaN, "x": 0, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "NaN is not allowed"),
    (b'{"t": 0, "x": Infinity, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "Infinity is not allowed"),
    (b'{"t": 0, "x": 1e999, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "'x' is not finite"),
    (b'{"t": 0, "x": 1' + b"0" * 400 + b', "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "'x' is too large"),
    (b" " * (wire.MAX_MESSAGE_BYTES + 1), "larger than the limit of 65536 bytes"),
])
def test_pose_refusals_name_the_problem(payload, match):
    with pytest.raises(ProtocolError, match=match):
        Pose.decode(payload)


def test_protocol_error_is_a_value_error():
    assert issubclass(ProtocolError, ValueError)


@pytest.mark.parametrize(("obj", "match"), [
    ({"x": 1}, "missing field 'y'"),
    ({"x": 1, "y": 2, "map_id": 3}, "'map_id' must be a string"),
    ({"x": 1, "y": 2, "map_id": "a/b"}, "bad map_id"),
    ({"x": 1, "y": 2, "radius": -1}, "radius"),
    ({"x": 1, "y": 2, "max_speed": 0}, "max_speed"),
    ({"x": 1, "y": 2, "kinematics": "tank"}, "kinematics"),
    ({"x": 1, "y": 2, "colour": "red"}, "unknown field 'colour'"),
])
def test_goal_refusals(obj, match):
    with pytest.raises(ProtocolError, match=match):
        Goal.decode(j(obj))


@pytest.mark.parametrize(("obj", "match"), [
    ({"t": 1, "tracks": {}}, "'tracks' must be an array"),
    ({"t": 1, "tracks": [1]}, r"tracks\[0\] must be an object"),
    ({"t": 1, "tracks": [{"id": "a", "x": 0, "y": 0, "vx": 0, "vy": 0}]}, "missing field 'radius'"),
    ({"t": 1, "tracks": [{**TRACK, "radius": -1}]}, "radius must be >= 0"),
    ({"t": 1, "tracks": [TRACK, TRACK]}, "duplicate track id"),
    ({"t": 1, "tracks": [{**TRACK, "id": True}]}, "'id' must be a string"),
])
def test_tracks_refusals(obj, match):
    with pytest.raises(ProtocolError, match=match):
        Tracks.decode(j(obj))


def test_track_ids_may_be_integers():
    assert Tracks.decode(j({"t": 1, "tracks": [{"id": 3, "x": 0, "y": 0, "vx": 0, "vy": 0, "radius": 1}]})
                         ).tracks[0].id == "3"


@pytest.mark.parametrize(("payload", "match"), [
    (j({"t": 1, "ids": ["a"], "poses": [[0, 0, 0, 0]]}), r"poses\[0\] must be an array of 5 numbers"),
    (j({"t": 1, "ids": ["a", "b"], "poses": [[0, 0, 0, 0, 0]]}), "1 rows for 2 ids"),
    (j({"t": 1, "ids": ["a", "a"], "poses": [[0] * 5] * 2}), "duplicate robot id"),
    (j({"t": 1, "ids": ["a b"], "poses": [[0] * 5]}), "bad robot id"),
    (j({"t": 1, "ids": ["a"], "poses": [[0, 0, 0, False, 0]]}), "got a bool"),
    (j({"t": 1, "ids": ["a"], "poses": [[0] * 5], "reply": "sometimes"}), "'reply' must be one of"),
    (b'{"t": 1, "ids": ["a"], "poses": [[0, 0, 0, 0, 1e999]]}', "not finite"),
    (b"LSP1" + b"\x00" * 3, "malformed"),
    (b"LSP1" + BatchedPoses(1.0, ("a",), np.zeros((1, 5))).encode(binary=True)[4:-8], "header says"),
])
def test_batched_poses_refusals(payload, match):
    with pytest.raises(ProtocolError, match=match):
        BatchedPoses.decode(payload)


def test_huge_batches_are_refused_before_parsing():
    with pytest.raises(ProtocolError, match="larger than the limit"):
        BatchedPoses.decode(b"[" * (wire.MAX_BATCH_BYTES + 1))


def test_command_and_status_refusals():
    with pytest.raises(ProtocolError, match="'seq' must be an integer"):
        Command.decode(j({"t": 1, "vx": 0, "vy": 0, "v": 0, "w": 0, "seq": 1.5}))
    with pytest.raises(ProtocolError, match="'state' must be one of"):
        Status.decode(j({"t": 1, "state": "dancing"}))
    with pytest.raises(ProtocolError, match="missing field 'waypoints'"):
        PathMsg.decode(j({"t": 1, "map_id": "m", "length": 0}))


# --------------------------------------------------------------------------- property: nothing else escapes

_decoders = [Pose.decode, Command.decode, Goal.decode, Tracks.decode, PathMsg.decode, Status.decode,
             BatchedPoses.decode, BatchedCommands.decode]


_json = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=6),
                     max_leaves=12)


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.binary(max_size=200), _json.map(lambda o: json.dumps(o).encode())))
def test_any_payload_decodes_or_raises_protocol_error(payload):
    for decode in _decoders:
        with contextlib.suppress(ProtocolError):
            decode(payload)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=6, max_size=6))
def test_any_finite_pose_round_trips(vals):
    p = Pose(*vals)
    assert Pose.decode(p.encode()) == p
    assert Pose.decode(wire.encode_pose(*vals)) == p


def test_the_package_exports_every_public_name_it_documents():
    public = {name for name in dir(wire) if not name.startswith("_")} - {
        "annotations", "batches", "errors", "keys", "limits", "messages"}
    assert sorted(wire.__all__) == sorted(public)
    assert repr(ProtocolError("x")) == "ProtocolError('x')" and ProtocolError.__module__ == "clients.protocol"
