"""ROS 2 messages on the wire: CDR codecs (via ``rosbags``) and zenoh-bridge-ros2dds keys.

A robot behind `zenoh-bridge-ros2dds <https://github.com/eclipse-zenoh/zenoh-plugin-ros2dds>`_
shows its ROS 2 topic ``/{robot}/odom`` on the Zenoh key ``{robot}/odom``
(the topic name without its leading slash; a bridge ``namespace`` setting
would add a prefix), with the DDS payload as it is: CDR with its 4-byte
encapsulation header. The controller node's ROS 2 adapter (``--ros2``,
`service.node_ros2`) speaks these keys::

    {robot}/odom        nav_msgs/msg/Odometry          in   pose (odom frame = Lodestar's world frame)
    {robot}/goal_pose   geometry_msgs/msg/PoseStamped  in   goal (Nav2 / RViz "2D Goal Pose")
    {robot}/cmd_vel     geometry_msgs/msg/Twist        out  velocity command in the robot's base frame
    {robot}/plan        nav_msgs/msg/Path              out  pruned global path (frame ``map``)

rmw_zenoh (ROS 2's Zenoh RMW) uses a different data key,
``{domain_id}/{robot}/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_{type hash}``,
plus liveliness tokens and an attachment per message; a robot running rmw_zenoh
needs zenoh-bridge-ros2dds (or a key remapping router) in between.

Pure Python (rosbags' type store), no Zenoh import. Frames: positions [m] and
yaw [rad] in the world frame; ``Twist`` is in the robot's base frame (x forward).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

__all__ = [
    "KEYS", "TYPES", "Odom", "Ros2Error", "cmd_vel_key", "decode_odometry", "decode_pose_stamped",
    "encode_odometry", "encode_path", "encode_pose_stamped", "encode_twist", "decode_path", "decode_twist",
    "goal_pose_key", "odom_key", "plan_key", "robot_from_ros2_key", "yaw_of_quaternion",
]

#: Topic suffix -> ROS 2 type, in and out of the controller.
TYPES = {"odom": "nav_msgs/msg/Odometry", "goal_pose": "geometry_msgs/msg/PoseStamped",
         "cmd_vel": "geometry_msgs/msg/Twist", "plan": "nav_msgs/msg/Path"}
#: Zenoh key patterns the adapter subscribes to (a robot id is one key chunk).
KEYS = {"odom": "*/odom", "goal_pose": "*/goal_pose"}


class Ros2Error(ValueError):
    """A payload that is not the CDR of the expected ROS 2 type (named in the message)."""


def odom_key(robot: str) -> str:
    return f"{robot}/odom"


def goal_pose_key(robot: str) -> str:
    return f"{robot}/goal_pose"


def cmd_vel_key(robot: str) -> str:
    return f"{robot}/cmd_vel"


def plan_key(robot: str) -> str:
    return f"{robot}/plan"


def robot_from_ros2_key(key: str, suffix: str) -> str:
    """The robot id of ``{robot}/{suffix}`` (`clients.protocol.ProtocolError` for a bad id)."""
    from clients.protocol import check_id

    head, _, tail = str(key).rpartition("/")
    if tail != suffix or not head:
        raise Ros2Error(f"key {str(key)[:80]!r} is not {{robot}}/{suffix}")
    return check_id(head)


@cache
def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    # These four messages and their parts are identical from Humble to Kilted.
    return get_typestore(Stores.ROS2_HUMBLE)


def _t(name: str) -> Any:
    return _store().types[name]


def _stamp(t_s: float) -> Any:
    ns = max(0, int(round(float(t_s) * 1e9)))
    return _t("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(t_s: float, frame_id: str) -> Any:
    return _t("std_msgs/msg/Header")(stamp=_stamp(t_s), frame_id=frame_id)


def _quat(yaw: float) -> Any:
    return _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def _pose(x: float, y: float, yaw: float) -> Any:
    return _t("geometry_msgs/msg/Pose")(position=_t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0),
                                        orientation=_quat(yaw))


def _vec(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return _t("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] (rotation about z) of a quaternion (ROS's x, y, z, w order)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _decode(payload: bytes | bytearray | memoryview, typename: str, limit: int = 1 << 20) -> Any:
    data = bytes(payload)
    if len(data) > limit:
        raise Ros2Error(f"{typename}: {len(data)} bytes is over the limit of {limit}")
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise Ros2Error(f"{typename}: not CDR (encapsulation header {data[:4].hex() or 'missing'})")
    try:
        return _store().deserialize_cdr(data, typename)
    except Exception as exc:  # rosbags raises struct.error, IndexError, SerdeError ... on bad bytes
        raise Ros2Error(f"{typename}: malformed CDR ({len(data)} bytes): {type(exc).__name__}") from None


def _finite(typename: str, **vals: float) -> None:
    for k, v in vals.items():
        if not math.isfinite(v):
            raise Ros2Error(f"{typename}: {k} is not finite")


# --------------------------------------------------------------------------- Twist (cmd_vel, out)


def encode_twist(vx: float, vy: float, wz: float) -> bytes:
    """CDR of a geometry_msgs/msg/Twist: linear (vx, vy, 0) [m/s] in the base frame, angular (0, 0, wz)
    [rad/s]."""
    tw = _t("geometry_msgs/msg/Twist")(linear=_vec(vx, vy), angular=_vec(0.0, 0.0, wz))
    return bytes(_store().serialize_cdr(tw, TYPES["cmd_vel"]))


def decode_twist(payload: bytes) -> tuple[float, float, float]:
    """``(linear.x, linear.y, angular.z)`` of a Twist's CDR [m/s, m/s, rad/s]."""
    m = _decode(payload, TYPES["cmd_vel"])
    out = (float(m.linear.x), float(m.linear.y), float(m.angular.z))
    _finite(TYPES["cmd_vel"], vx=out[0], vy=out[1], wz=out[2])
    return out


# --------------------------------------------------------------------------- Odometry (odom, in)


@dataclass(frozen=True)
class Odom:
    """A decoded nav_msgs/msg/Odometry: stamp [s], world pose (x, y [m], yaw [rad]), world velocity [m/s]."""

    t: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float
    frame_id: str
    child_frame_id: str


def encode_odometry(t_s: float, x: float, y: float, yaw: float, v_forward: float, v_left: float = 0.0,
                    wz: float = 0.0, *, frame_id: str = "odom", child_frame_id: str = "base_link") -> bytes:
    """CDR of a nav_msgs/msg/Odometry: pose in ``frame_id``, twist in ``child_frame_id`` (the base
    frame: ``v_forward``, ``v_left`` [m/s], ``wz`` [rad/s]); covariances zero."""
    zeros = np.zeros(36)
    odo = _t("nav_msgs/msg/Odometry")(
        header=_header(t_s, frame_id), child_frame_id=child_frame_id,
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(x, y, yaw), covariance=zeros),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(
            twist=_t("geometry_msgs/msg/Twist")(linear=_vec(v_forward, v_left), angular=_vec(0, 0, wz)),
            covariance=zeros.copy()))
    return bytes(_store().serialize_cdr(odo, TYPES["odom"]))


def decode_odometry(payload: bytes) -> Odom:
    """The pose and world-frame velocity of an Odometry's CDR (twist rotated from the base frame by yaw)."""
    m = _decode(payload, TYPES["odom"])
    p, q = m.pose.pose.position, m.pose.pose.orientation
    yaw = yaw_of_quaternion(q.x, q.y, q.z, q.w)
    vf, vl = float(m.twist.twist.linear.x), float(m.twist.twist.linear.y)
    c, s = math.cos(yaw), math.sin(yaw)
    t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
    out = Odom(float(t), float(p.x), float(p.y), float(yaw), c * vf - s * vl, s * vf + c * vl,
               m.header.frame_id, m.child_frame_id)
    _finite(TYPES["odom"], x=out.x, y=out.y, yaw=out.yaw, vx=out.vx, vy=out.vy)
    return out


# --------------------------------------------------------------------------- PoseStamped (goal_pose, in)


def encode_pose_stamped(t_s: float, x: float, y: float, yaw: float = 0.0, *, frame_id: str = "map") -> bytes:
    """CDR of a geometry_msgs/msg/PoseStamped at (x, y) [m], heading ``yaw`` [rad]."""
    ps = _t("geometry_msgs/msg/PoseStamped")(header=_header(t_s, frame_id), pose=_pose(x, y, yaw))
    return bytes(_store().serialize_cdr(ps, TYPES["goal_pose"]))


def decode_pose_stamped(payload: bytes) -> tuple[float, float, float, float, str]:
    """``(t [s], x [m], y [m], yaw [rad], frame_id)`` of a PoseStamped's CDR."""
    m = _decode(payload, TYPES["goal_pose"])
    p, q = m.pose.position, m.pose.orientation
    out = (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, float(p.x), float(p.y),
           yaw_of_quaternion(q.x, q.y, q.z, q.w), m.header.frame_id)
    _finite(TYPES["goal_pose"], x=out[1], y=out[2])
    return out


# --------------------------------------------------------------------------- Path (plan, out)


def encode_path(t_s: float, waypoints: Sequence[Sequence[float]], *, frame_id: str = "map") -> bytes:
    """CDR of a nav_msgs/msg/Path through ``waypoints`` [m]: each pose heads along its next segment."""
    pts = [(float(p[0]), float(p[1])) for p in waypoints]
    poses = []
    for k, (x, y) in enumerate(pts):
        (ax, ay), (bx, by) = (pts[k], pts[k + 1]) if k + 1 < len(pts) else (pts[max(0, k - 1)], pts[k])
        yaw = math.atan2(by - ay, bx - ax) if (ax, ay) != (bx, by) else 0.0
        poses.append(_t("geometry_msgs/msg/PoseStamped")(header=_header(t_s, frame_id),
                                                          pose=_pose(x, y, yaw)))
    path = _t("nav_msgs/msg/Path")(header=_header(t_s, frame_id), poses=poses)
    return bytes(_store().serialize_cdr(path, TYPES["plan"]))


def decode_path(payload: bytes) -> list[tuple[float, float]]:
    """The (x, y) [m] of each pose of a Path's CDR."""
    m = _decode(payload, TYPES["plan"], limit=8 << 20)
    return [(float(p.pose.position.x), float(p.pose.position.y)) for p in m.poses]
