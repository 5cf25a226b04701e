"""Byte-exact CDR of the four ROS 2 messages (`clients.ros2`), against layouts derived by hand.

XCDR1 little endian (what ROS 2 puts on DDS and zenoh-bridge-ros2dds forwards): a
4-byte encapsulation header ``00 01 00 00``, then the fields in order, each
primitive aligned to its size counted from the end of the header; a string is a
uint32 length including the NUL, the bytes, the NUL; a sequence is a uint32 count
then the elements. The expected bytes below are written field by field with
`struct`, the padding spelled out, so they do not come from the encoder under test.
"""

from __future__ import annotations

import math
import struct

import pytest

from clients import ros2

HEADER = b"\x00\x01\x00\x00"


def _str(s: str) -> bytes:
    b = s.encode() + b"\x00"
    return struct.pack("<I", len(b)) + b


def _pad(n: int) -> bytes:
    return b"\x00" * n


def test_twist_layout():
    # linear x y z, angular x y z: six float64 from body offset 0
    expected = HEADER + struct.pack("<6d", 0.75, -0.25, 0.0, 0.0, 0.0, 0.5)
    assert ros2.encode_twist(0.75, -0.25, 0.5) == expected
    assert len(expected) == 52
    assert ros2.decode_twist(expected) == (0.75, -0.25, 0.5)


def test_pose_stamped_layout():
    yaw = math.pi / 2
    body = (struct.pack("<iI", 12, 500_000_000)            # stamp sec @0, nanosec @4
            + _str("map")                                  # len @8 = 4, "map\0" @12..16
            # pose at @16, already 8-aligned: position x y z, orientation x y z w
            + struct.pack("<7d", 2.0, 3.5, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    expected = HEADER + body
    assert len(expected) == 4 + 16 + 56
    assert ros2.encode_pose_stamped(12.5, 2.0, 3.5, yaw, frame_id="map") == expected
    t, x, y, got_yaw, frame = ros2.decode_pose_stamped(expected)
    assert (t, x, y, frame) == (12.5, 2.0, 3.5, "map") and got_yaw == pytest.approx(yaw)


def test_odometry_layout_and_world_velocity():
    yaw = math.pi / 2
    body = (struct.pack("<iI", 3, 250_000_000)            # header.stamp @0..8
            + _str("odom")                                 # len 5 @8, "odom\0" @12..17
            + _pad(3)                                      # child_frame_id's length aligns to 20
            + _str("base_link")                            # len 10 @20, bytes @24..34
            + _pad(6)                                      # pose aligns to 8: 40
            + struct.pack("<7d", 1.0, 2.0, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))  # @40..96
            + struct.pack("<36d", *[0.0] * 36)             # pose covariance @96..384
            + struct.pack("<6d", 0.4, 0.0, 0.0, 0.0, 0.0, 0.1)  # twist linear, angular @384..432
            + struct.pack("<36d", *[0.0] * 36))            # twist covariance @432..720
    expected = HEADER + body
    assert len(expected) == 724
    assert ros2.encode_odometry(3.25, 1.0, 2.0, yaw, 0.4, 0.0, 0.1) == expected
    o = ros2.decode_odometry(expected)
    assert (o.t, o.x, o.y, o.frame_id, o.child_frame_id) == (3.25, 1.0, 2.0, "odom", "base_link")
    # 0.4 m/s forward in the base frame, heading +y: the world velocity points along +y
    assert o.yaw == pytest.approx(yaw)
    assert o.vx == pytest.approx(0.0, abs=1e-12) and o.vy == pytest.approx(0.4)


def test_path_layout():
    def pose_stamped(x, y, yaw):
        return (struct.pack("<iI", 1, 0) + _str("map")      # 16 bytes, ends 8-aligned
                + struct.pack("<7d", x, y, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    body = (struct.pack("<iI", 1, 0) + _str("map")          # header @0..16
            + struct.pack("<I", 2)                          # poses count @16
            # element 0 starts @20 (4-aligned): its header @20..36, its pose aligns to 40
            + pose_stamped(0.0, 0.0, 0.0)[:16] + _pad(4) + pose_stamped(0.0, 0.0, 0.0)[16:]
            # element 1 @96: header @96..112, pose @112 (8-aligned) .. 168
            + pose_stamped(1.0, 0.0, 0.0))
    expected = HEADER + body
    assert len(expected) == 172
    assert ros2.encode_path(1.0, [(0.0, 0.0), (1.0, 0.0)]) == expected
    assert ros2.decode_path(expected) == [(0.0, 0.0), (1.0, 0.0)]


@pytest.mark.parametrize("payload", [b"", b"\x00\x01", b"{\"x\": 1}", HEADER + b"\x01\x02", b"\x07" * 60])
def test_bad_payloads_raise_ros2error_naming_the_type(payload):
    for decode, name in ((ros2.decode_odometry, "Odometry"), (ros2.decode_twist, "Twist"),
                         (ros2.decode_pose_stamped, "PoseStamped"), (ros2.decode_path, "Path")):
        with pytest.raises(ros2.Ros2Error, match=name):
            decode(payload)


def test_non_finite_fields_are_refused():
    bad = HEADER + struct.pack("<6d", math.nan, 0, 0, 0, 0, 0)
    with pytest.raises(ros2.Ros2Error, match="not finite"):
        ros2.decode_twist(bad)


def test_keys_follow_the_bridge_layout():
    assert ros2.odom_key("r1") == "r1/odom" and ros2.cmd_vel_key("r1") == "r1/cmd_vel"
    assert ros2.goal_pose_key("r1") == "r1/goal_pose" and ros2.plan_key("r1") == "r1/plan"
    assert ros2.robot_from_ros2_key("r1/odom", "odom") == "r1"
    with pytest.raises(ValueError):
        ros2.robot_from_ros2_key("r1/cmd_vel", "odom")
    with pytest.raises(ValueError):
        ros2.robot_from_ros2_key("bad id!/odom", "odom")
