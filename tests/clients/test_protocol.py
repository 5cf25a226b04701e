"""The wire protocol: keys, round trips, and every way a payload is refused."""

from __future__ import annotations

import json
import math
import struct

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
    TimedPlan,
    Track,
    Tracks,
)
from planning.vocabulary import Kinematics, RobotState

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

MESSAGES = [
    Pose(1.0, 2.0, 3.0, 0.5, 0.1, -0.1),
    Command(1.0, 0.1, 0.2, 0.0, 0.0, 7),
    Command(1.0, 0.0, 0.0, 0.3, -0.2, 8, pose_t=0.95, state=RobotState.STALE, worker="w-1"),
    Goal(1.0, 2.0),
    Goal(1.0, 2.0, map_id="a" * 64, radius=0.3, max_speed=0.8, kinematics=Kinematics.DIFF_DRIVE,
         goal_id="g-1", planner="anyangle"),
    Tracks(2.0, (Track("o1", 1.0, 2.0, -0.5, 0.0, 0.2), Track("o2", 3.0, 2.0, 0.0, 0.0, 0.5))),
    Tracks(2.0, ()),
    PathMsg(1.0, "m1", ((0.0, 0.0), (1.5, 2.5)), math.hypot(1.5, 2.5)),
    TimedPlan(1.0, "m1", ((0.0, 0.0, 1.0), (1.5, 2.5, 3.0), (1.5, 2.5, 4.0))),
    Status(1.0, RobotState.FAILED, code="NO_VALID_PATH", detail="walled in", goal_id="g", distance=3.0),
    Status(1.0, RobotState.WAITING, waiting_for="r2"),
    Status(1.0, RobotState.NAVIGATING),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trips_of_every_message(msg):
    assert type(msg).decode(msg.encode()) == msg


def test_enums_come_back_as_the_vocabulary():
    c = Command.decode(Command(1.0, 0.0, 0.0, 0.0, 0.0, 1, state="waiting").encode())
    assert c.state is RobotState.WAITING and c.state == "waiting"
    g = Goal.decode(j({"x": 1, "y": 2, "kinematics": "diff-drive"}))
    assert g.kinematics is Kinematics.DIFF_DRIVE
    assert wire.STATES[7] is RobotState.WAITING and set(wire.STATES) == set(RobotState)
    assert tuple(Kinematics) == wire.KINEMATICS


def test_encoding_is_compact_json_with_optional_fields_left_out():
    assert Goal(1.0, 2.0).encode() == b'{"x":1.0,"y":2.0}'
    assert json.loads(Command(1.0, 0.0, 0.0, 0.0, 0.0, 1).encode()) == {
        "t": 1.0, "vx": 0.0, "vy": 0.0, "v": 0.0, "w": 0.0, "seq": 1}
    assert json.loads(Status(1.0, "waiting", waiting_for="r2").encode()) == {
        "t": 1.0, "state": "waiting", "waiting_for": "r2"}


def test_fast_encoders_give_the_same_bytes():
    fast = wire.encode_pose(1.5, 2, 3, 0.5, np.float64(0.1), -0.2)
    assert fast == Pose(1.5, 2.0, 3.0, 0.5, 0.1, -0.2).encode()
    c = Command(1.5, 0.1, -0.2, 0.0, 0.0, 7, pose_t=1.25, state="navigating", worker="w1")
    assert wire.encode_command(1.5, 0.1, -0.2, 0.0, 0.0, 7, 1.25, "navigating", "w1") == c.encode()
    # a pose time that is not finite is left out, not sent
    assert Command.decode(wire.encode_command(1.5, 0, 0, 0, 0, 7, math.nan)).pose_t is None
    rows = [[0.1, 0.2, 0.0, 0.0], [0.0, 0.0, 0.3, 0.4]]
    for binary in (False, True):
        m = BatchedCommands(1.0, 4, ("a", "b"), np.array(rows), np.array([0.5, 0.6]), ("navigating", "stale"))
        assert wire.encode_batched_commands(1.0, 4, ["a", "b"], rows, [0.5, 0.6], ["navigating", "stale"],
                                            binary=binary) == m.encode(binary=binary)


@pytest.mark.parametrize("encode", [
    lambda: wire.encode_command(math.nan, 0, 0, 0, 0, 1),
    lambda: wire.encode_pose(0, math.inf, 0, 0, 0, 0),
    lambda: Pose(0.0, math.nan, 0.0, 0.0, 0.0, 0.0).encode(),
    lambda: Command(0.0, 0.0, 0.0, 0.0, 0.0, 1, pose_t=math.inf).encode(),
    lambda: Tracks(0.0, (Track("a", 0.0, math.nan, 0.0, 0.0, 1.0),)).encode(),
    lambda: PathMsg(0.0, "m", ((0.0, math.inf),), 1.0).encode(),
    lambda: TimedPlan(0.0, "m", ((0.0, 0.0, math.nan),)).encode(),
    lambda: Status(math.nan, "idle").encode(),
    lambda: BatchedPoses(0.0, ("a",), np.array([[0, 0, 0, math.nan, 0]])).encode(),
    lambda: BatchedPoses(0.0, ("a",), np.array([[0, 0, 0, math.nan, 0]])).encode(binary=True),
    lambda: wire.encode_batched_commands(0.0, 1, ["null"], [[0, 0, math.inf, 0]], [0.0], ["idle"]),
    lambda: wire.encode_batched_commands(0.0, 1, ["a"], [[0, 0, 0, 0]], [math.nan], ["idle"], binary=True),
])
def test_no_encoder_writes_a_number_that_is_not_finite(encode):
    with pytest.raises(ProtocolError, match="cannot encode a number that is not finite") as e:
        encode()
    assert e.value.reason == "not_finite"


def test_a_batch_of_ids_named_null_still_encodes():
    b = wire.encode_batched_commands(0.0, 1, ["null", "nulls"], [[0.0] * 4] * 2, [0.0, 1.0], ["idle", "idle"])
    assert BatchedCommands.decode(b).ids == ("null", "nulls")


def test_building_a_goal_checks_it_as_decoding_does():
    for kwargs, reason in [({"x": math.nan}, "not_finite"), ({"radius": -1.0}, "out_of_range"),
                           ({"max_speed": 0.0}, "out_of_range"), ({"kinematics": "tank"}, "bad_value"),
                           ({"map_id": "a/b"}, "bad_id"), ({"planner": "a b"}, "bad_id")]:
        with pytest.raises(ProtocolError) as e:
            Goal(**{"x": 1.0, "y": 2.0, **kwargs})
        assert e.value.reason == reason, kwargs


def test_integers_are_accepted_as_numbers():
    p = Pose.decode(j({**POSE, "x": 3}))
    assert p.x == 3.0 and type(p.x) is float


@pytest.mark.parametrize("binary", [False, True])
def test_batched_poses_round_trip(binary):
    rows = np.arange(15, dtype=float).reshape(3, 5) / 7
    m = BatchedPoses(3.25, ("a", "b", "c"), rows, "batched")
    back = BatchedPoses.decode(m.encode(binary=binary))
    assert back.ids == m.ids and back.t == m.t and back.reply == "batched" and back.binary == binary
    np.testing.assert_array_equal(back.poses, rows)
    assert back.poses.dtype == np.float64 and back.poses.shape == (3, 5)
    assert BatchedPoses.decode(BatchedPoses(1.0, (), np.zeros((0, 5))).encode(binary=binary)).ids == ()


@pytest.mark.parametrize("binary", [False, True])
def test_batched_commands_round_trip(binary):
    m = BatchedCommands(1.0, 4, ("a", "b"), np.array([[0.1, 0.2, 0, 0], [0, 0, 0.3, 0.4]]),
                        np.array([0.5, 0.6]), ("navigating", "waiting"))
    back = BatchedCommands.decode(m.encode(binary=binary))
    assert back.ids == m.ids and back.seq == 4 and back.states == m.states
    assert back.states[1] is RobotState.WAITING
    np.testing.assert_array_equal(back.cmds, m.cmds)
    np.testing.assert_array_equal(back.pose_t, m.pose_t)


# --------------------------------------------------------------------------- refusals: message, reason, field

NOT_JSON_CASES = [
    (b"{", "bad JSON", "bad_json", None),
    (b"\xff", "bad JSON", "bad_json", None),
    (b"", "bad JSON", "bad_json", None),
    (j(POSE) + b" x", "bad JSON", "bad_json", None),
    (b"[1, 2]", "expected a JSON object, got an array", "bad_json", None),
    (b'"pose"', "expected a JSON object, got a string", "bad_json", None),
]


@pytest.mark.parametrize(("payload", "match", "reason", "field"), NOT_JSON_CASES + [
    (j({k: v for k, v in POSE.items() if k != "yaw"}), "pose: missing field 'yaw'", "missing_field", "yaw"),
    (j({**POSE, "z": 0}), "pose: unknown field 'z'", "unknown_field", "z"),
    (b'{"`": 1}', "pose: unknown field '`'", "unknown_field", "`"),
    (j({**POSE, "n" * 5000: 0}), "pose: unknown field 'n{64}'$", "unknown_field", "n" * 64),
    (j({**POSE, "x": "1"}), "pose: x: expected a number, got a string", "wrong_type", "x"),
    (j({**POSE, "x": True}), "pose: x: expected a number, got bool", "wrong_type", "x"),
    (j({**POSE, "vy": False}), "pose: vy: expected a number, got bool", "wrong_type", "vy"),
    (j({**POSE, "x": None}), "pose: x: expected a number, got null", "wrong_type", "x"),
    (j({**POSE, "x": [1]}), "pose: x: expected a number, got an array", "wrong_type", "x"),
    (j({**POSE, "x": {}}), "pose: x: expected a number, got an object", "wrong_type", "x"),
    (b'{"t": NaN, "x": 0, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "pose: NaN is not allowed", "not_finite",
     None),
    (b'{"t": 0, "x": Infinity, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "Infinity is not allowed", "not_finite",
     None),
    (b'{"t": 0, "x": -Infinity, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "Infinity is not allowed", "not_finite",
     None),
    (b'{"t": 0, "x": 1e999, "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "pose: x: not finite", "not_finite", "x"),
    (b'{"t": 0, "x": 1' + b"0" * 400 + b', "y": 0, "yaw": 0, "vx": 0, "vy": 0}', "pose: x: not finite",
     "not_finite", "x"),
    (b" " * (wire.MAX_MESSAGE_BYTES + 1), "larger than the limit of 65536 bytes", "too_large", None),
])
def test_pose_refusals_name_the_problem(payload, match, reason, field):
    for decode in (Pose.decode, Pose.decode_fields):
        with pytest.raises(ProtocolError, match=match) as e:
            decode(payload)
        assert (e.value.reason, e.value.field) == (reason, field)


def test_protocol_error_is_a_value_error_with_a_documented_reason():
    assert issubclass(ProtocolError, ValueError)
    e = ProtocolError("x")
    assert e.reason == "invalid" and e.field is None and "invalid" in wire.REASONS
    import pickle
    back = pickle.loads(pickle.dumps(ProtocolError("pose: x: bad", "wrong_type", "x")))
    assert (str(back), back.reason, back.field) == ("pose: x: bad", "wrong_type", "x")


@pytest.mark.parametrize(("obj", "match", "reason", "field"), [
    ({"x": 1}, "goal: missing field 'y'", "missing_field", "y"),
    ({"x": 1, "y": 2, "map_id": 3}, "goal: map_id: expected a string or null, got an integer", "wrong_type",
     "map_id"),
    ({"x": 1, "y": 2, "map_id": "a/b"}, r"goal: map_id: expected 1..128 characters of \[A-Za-z0-9_.:-\]",
     "bad_id", "map_id"),
    ({"x": 1, "y": 2, "map_id": "a" * 129}, "map_id", "bad_id", "map_id"),
    ({"x": 1, "y": 2, "radius": -1}, r"goal: radius: expected a number >= 0.0", "out_of_range", "radius"),
    ({"x": 1, "y": 2, "radius": 101}, r"goal: radius: expected a number <= 100.0", "out_of_range", "radius"),
    ({"x": 1, "y": 2, "max_speed": 0}, r"goal: max_speed: expected a number > 0.0", "out_of_range",
     "max_speed"),
    ({"x": 1, "y": 2, "kinematics": "tank"}, "goal: kinematics: got 'tank', expected one of holonomic, "
     "diff-drive", "bad_value", "kinematics"),
    ({"x": 1, "y": 2, "planner": "a b"}, "goal: planner: expected 1..64 characters", "bad_id", "planner"),
    ({"x": 1, "y": 2, "goal_id": "g" * 129}, "goal: goal_id: expected a string of <= 128 characters",
     "out_of_range", "goal_id"),
    ({"x": 1, "y": 2, "colour": "red"}, "goal: unknown field 'colour'", "unknown_field", "colour"),
    ({"x": True, "y": 2}, "goal: x: expected a number, got bool", "wrong_type", "x"),
])
def test_goal_refusals(obj, match, reason, field):
    with pytest.raises(ProtocolError, match=match) as e:
        Goal.decode(j(obj))
    assert (e.value.reason, e.value.field) == (reason, field)


def test_optional_fields_may_be_null():
    assert Goal.decode(j({"x": 1, "y": 2, "radius": None, "planner": None})) == Goal(1.0, 2.0)
    cmd = {"t": 1, "vx": 0, "vy": 0, "v": 0, "w": 0, "seq": 1, "pose_t": None}
    assert Command.decode(j(cmd)).pose_t is None


@pytest.mark.parametrize(("obj", "match", "reason", "field"), [
    ({"t": 1, "tracks": {}}, "tracks: tracks: expected an array, got an object", "wrong_type", "tracks"),
    ({"t": 1, "tracks": [1]}, r"tracks: tracks\[0\]: expected an object, got an integer", "wrong_type",
     "tracks[0]"),
    ({"t": 1, "tracks": [{"id": "a", "x": 0, "y": 0, "vx": 0, "vy": 0}]},
     r"tracks\[0\]: missing field 'radius'", "missing_field", "tracks[0].radius"),
    ({"t": 1, "tracks": [TRACK, {**TRACK, "id": "b", "radius": -1}]},
     r"tracks\[1\].radius: expected a number >= 0.0", "out_of_range", "tracks[1].radius"),
    ({"t": 1, "tracks": [TRACK, TRACK]}, "tracks: duplicate track id 'a'", "duplicate", "tracks"),
    ({"t": 1, "tracks": [TRACK, {**TRACK, "id": "1"}, {**TRACK, "id": 1}]}, "duplicate track id '1'",
     "duplicate", "tracks"),
    ({"t": 1, "tracks": [{**TRACK, "id": True}]},
     r"tracks\[0\].id: expected an integer or a string, got bool", "wrong_type", "tracks[0].id"),
    ({"t": 1, "tracks": [{**TRACK, "id": "x" * 65}]}, r"tracks\[0\].id: expected", "out_of_range",
     "tracks[0].id"),
    ({"t": 1, "tracks": [{**TRACK, "vx": None}]}, r"tracks\[0\].vx: expected a number, got null",
     "wrong_type", "tracks[0].vx"),
    ({"t": 1, "tracks": [{**TRACK, "colour": 1}]}, r"tracks\[0\]: unknown field 'colour'", "unknown_field",
     "tracks[0].colour"),
    ({"t": 1}, "tracks: missing field 'tracks'", "missing_field", "tracks"),
])
def test_tracks_refusals(obj, match, reason, field):
    with pytest.raises(ProtocolError, match=match) as e:
        Tracks.decode(j(obj))
    assert (e.value.reason, e.value.field) == (reason, field)


def test_track_ids_may_be_integers():
    tr = Tracks.decode(j({"t": 1, "tracks": [{**TRACK, "id": 3}, {**TRACK, "id": "b"}]})).tracks
    assert [t.id for t in tr] == ["3", "b"]


@pytest.mark.parametrize(("payload", "match", "reason"), [
    (j({"t": 1, "ids": ["a"], "poses": [[0, 0, 0, 0]]}), r"poses: poses\[0\]: expected an array of 5 numbers",
     "bad_shape"),
    (j({"t": 1, "ids": ["a", "b"], "poses": [[0, 0, 0, 0, 0]]}), "poses: poses: 1 rows for 2 ids",
     "bad_shape"),
    (j({"t": 1, "ids": ["a", "a"], "poses": [[0] * 5] * 2}), "poses: ids: duplicate robot id 'a'",
     "duplicate"),
    (j({"t": 1, "ids": ["a b"], "poses": [[0] * 5]}), r"poses: ids\[0\]: expected 1..64 characters",
     "bad_id"),
    (j({"t": 1, "ids": [7], "poses": [[0] * 5]}), r"poses: ids\[0\]: expected a string, got an integer",
     "wrong_type"),
    (j({"t": 1, "ids": ["a"], "poses": [[0, 0, 0, False, 0]]}),
     r"poses\[0\]\[3\]: expected a number, got bool", "wrong_type"),
    (j({"t": 1, "ids": ["a"], "poses": [[0] * 5], "reply": "sometimes"}),
     "poses: reply: got 'sometimes', expected one of per_robot, batched", "bad_value"),
    (b'{"t": 1, "ids": ["a"], "poses": [[0, 0, 0, 0, 1e999]]}', r"poses\[0\]\[4\]: not finite", "not_finite"),
    (b'{"t": 1, "ids": ["a"], "poses": [[0, 0, 0, 0, NaN]]}', "NaN is not allowed", "not_finite"),
    (b"LSP1" + b"\x00" * 3, "malformed", "bad_binary"),
    (BatchedPoses(1.0, ("a",), np.zeros((1, 5))).encode(binary=True)[:-8], "header says", "bad_binary"),
    (BatchedPoses(1.0, ("a", "a"), np.zeros((2, 5))).encode(binary=True), "duplicate robot id", "duplicate"),
    (BatchedPoses(1.0, ("a b",), np.zeros((1, 5))).encode(binary=True), "bad robot id 'a b'", "bad_id"),
    (b"LSP1" + struct.pack("<dIB", math.inf, 1, 0) + struct.pack("<I", 1) + b"a" + b"\x00" * 40, "not finite",
     "not_finite"),
])
def test_batched_poses_refusals(payload, match, reason):
    with pytest.raises(ProtocolError, match=match) as e:
        BatchedPoses.decode(payload)
    assert e.value.reason == reason


@pytest.mark.parametrize(("payload", "match", "reason"), [
    (j({"t": 1, "seq": 1, "ids": ["a"], "cmds": [[0] * 4], "pose_t": [0, 1], "states": ["idle"]}),
     "cmds: pose_t: 2 rows for 1 ids", "bad_shape"),
    (j({"t": 1, "seq": 1, "ids": ["a"], "cmds": [[0] * 4], "pose_t": [0], "states": ["dancing"]}),
     r"cmds: states\[0\]: got 'dancing', expected one of navigating", "bad_value"),
    (j({"t": 1, "seq": 2**63, "ids": [], "cmds": [], "pose_t": [], "states": []}),
     "cmds: seq: expected an integer <=", "out_of_range"),
    (BatchedCommands(1.0, 1, ("a",), np.zeros((1, 4)), np.zeros(1), ("idle",)).encode(binary=True)[:-1]
     + b"\x09", "bad state code 9", "bad_value"),
])
def test_batched_commands_refusals(payload, match, reason):
    with pytest.raises(ProtocolError, match=match) as e:
        BatchedCommands.decode(payload)
    assert e.value.reason == reason


def test_huge_batches_are_refused_before_parsing():
    for decode in (BatchedPoses.decode, BatchedCommands.decode, Tracks.decode, PathMsg.decode,
                   TimedPlan.decode):
        with pytest.raises(ProtocolError, match="larger than the limit") as e:
            decode(b"[" * (wire.MAX_BATCH_BYTES + 1))
        assert e.value.reason == "too_large"


def test_command_status_path_and_plan_refusals():
    cases = [
        (Command.decode, {"t": 1, "vx": 0, "vy": 0, "v": 0, "w": 0, "seq": 1.5},
         "cmd: seq: expected an integer, got a number", "wrong_type"),
        (Command.decode, {"t": 1, "vx": 0, "vy": 0, "v": 0, "w": 0, "seq": 1, "worker": "a/b"},
         "cmd: worker: expected 1..64", "bad_id"),
        (Status.decode, {"t": 1, "state": "dancing"}, "status: state: got 'dancing', expected one of",
         "bad_value"),
        (Status.decode, {"t": 1, "state": "waiting", "waiting_for": "x" * 65},
         "status: waiting_for: expected", "bad_id"),
        (Status.decode, {"t": 1, "state": "failed", "detail": "d" * 1025},
         "status: detail: expected a string of <= 1024 characters", "out_of_range"),
        (PathMsg.decode, {"t": 1, "map_id": "m", "length": 0}, "path: missing field 'waypoints'",
         "missing_field"),
        (PathMsg.decode, {"t": 1, "map_id": "m", "waypoints": [[0, 0, 0]], "length": 0},
         r"path: waypoints\[0\]: expected an array of 2 numbers", "bad_shape"),
        (TimedPlan.decode, {"t": 1, "map_id": "m", "points": [[0, 0]]},
         r"plan: points\[0\]: expected an array of 3 numbers", "bad_shape"),
        (TimedPlan.decode, {"t": 1, "map_id": "m", "points": [[0, 0, True]]},
         r"plan: points\[0\]\[2\]: expected a number, got bool", "wrong_type"),
    ]
    for decode, obj, match, reason in cases:
        with pytest.raises(ProtocolError, match=match) as e:
            decode(j(obj))
        assert e.value.reason == reason, (obj, e.value)


def test_key_errors_have_reasons():
    with pytest.raises(ProtocolError) as e:
        wire.pose_key("a b")
    assert e.value.reason == "bad_id"
    with pytest.raises(ProtocolError) as e:
        wire.robot_from_key("lodestar/cmd/r1", wire.POSE_PREFIX)
    assert e.value.reason == "bad_value"


# --------------------------------------------------------------------------- property: nothing else escapes

_decoders = [Pose.decode, Command.decode, Goal.decode, Tracks.decode, PathMsg.decode, TimedPlan.decode,
             Status.decode, BatchedPoses.decode, BatchedCommands.decode]


_json = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=6),
                     max_leaves=12)
_pose_like = st.fixed_dictionaries({k: st.one_of(st.floats(), st.integers(), st.booleans(), st.none(),
                                                 st.text(max_size=3)) for k in POSE},
                                   optional={"z": st.integers()})


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.binary(max_size=200), _json.map(lambda o: json.dumps(o).encode()),
                 _pose_like.map(lambda o: json.dumps(o).encode())))
def test_any_payload_decodes_or_raises_protocol_error_with_a_documented_reason(payload):
    for decode in _decoders:
        try:
            decode(payload)
        except ProtocolError as exc:
            assert exc.reason in wire.REASONS and exc.reason != "invalid", (exc, payload)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=6, max_size=6))
def test_any_finite_pose_round_trips(vals):
    p = Pose(*vals)
    assert Pose.decode(p.encode()) == p
    assert Pose.decode(wire.encode_pose(*vals)) == p
    assert json.loads(p.encode()) == dict(zip(POSE, vals, strict=True))  # any JSON reader reads the same


@settings(max_examples=100, deadline=None)
@given(_pose_like)
def test_a_pose_is_accepted_exactly_when_the_old_rule_accepts_it(obj):
    """The old hand-written rule: six known fields, each an int or a finite float (never a bool)."""
    ok = obj.keys() == POSE.keys() and all(
        type(v) in (int, float) and math.isfinite(v) and abs(v) < 2 ** 1023 * 2 for v in obj.values())
    payload = json.dumps(obj).encode()
    if ok:
        assert Pose.decode(payload).as_row() == [float(obj[k]) for k in ("x", "y", "yaw", "vx", "vy")]
    else:
        with pytest.raises(ProtocolError):
            Pose.decode(payload)


def test_the_package_exports_every_public_name_it_documents():
    public = {name for name in dir(wire) if not name.startswith("_")} - {
        "annotations", "batches", "errors", "keys", "limits", "messages", "schema"}
    assert sorted(wire.__all__) == sorted(public)
    assert repr(ProtocolError("x")) == "ProtocolError('x')" and ProtocolError.__module__ == "clients.protocol"
