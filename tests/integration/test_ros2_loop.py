"""A robot that speaks only ROS 2 messages (zenoh-bridge-ros2dds keys, CDR) drives with the node's
``--ros2`` adapter over loopback Zenoh and reaches its goal (issue 11)."""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from clients import ros2
from clients.zenoh_config import make_config

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import GOAL, START, endpoint, start_node, wait_for  # noqa: E402

pytestmark = pytest.mark.timeout(90)


class Ros2Robot:
    """A holonomic robot on ``{id}/odom`` / ``{id}/cmd_vel``: integrates the base-frame Twist at 50 Hz,
    publishes Odometry at 20 Hz, hears every key it receives (to prove it only hears ROS 2 ones)."""

    def __init__(self, session: zenoh.Session, rid: str, x: float, y: float) -> None:
        self.s, self.rid = session, rid
        self.x, self.y, self.yaw = x, y, 0.0
        self.cmd = (0.0, 0.0, 0.0)
        self.cmd_count = 0
        self.plan: list[tuple[float, float]] = []
        self.keys: set[str] = set()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.subs = [session.declare_subscriber(ros2.cmd_vel_key(rid), self._on_cmd),
                     session.declare_subscriber(ros2.plan_key(rid), self._on_plan)]
        self.odom = session.declare_publisher(ros2.odom_key(rid))
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        self.keys.add(str(sample.key_expr))
        c = ros2.decode_twist(sample.payload.to_bytes())
        with self.lock:
            self.cmd = c
            self.cmd_count += 1

    def _on_plan(self, sample: zenoh.Sample) -> None:
        self.keys.add(str(sample.key_expr))
        self.plan = ros2.decode_path(sample.payload.to_bytes())

    def _run(self) -> None:
        dt, last_odom = 0.02, 0.0
        t = time.monotonic()
        while not self.stop.is_set():
            with self.lock:
                vf, vl, wz = self.cmd
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            self.x += (c * vf - s * vl) * dt
            self.y += (s * vf + c * vl) * dt
            self.yaw += wz * dt
            if t - last_odom >= 0.05:
                last_odom = t
                self.odom.put(ros2.encode_odometry(time.time(), self.x, self.y, self.yaw, vf, vl, wz))
            t += dt
            self.stop.wait(max(0.0, t - time.monotonic()))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        for sub in self.subs:
            sub.undeclare()
        self.odom.undeclare()


def test_ros2_robot_reaches_its_goal_through_the_adapter():
    ep = endpoint()
    node = start_node(ep, ros2=True)
    try:
        with zenoh.open(make_config("client", connect=[ep])) as session:
            robot = Ros2Robot(session, "ros1", *START)
            try:
                robot.thread.start()
                # the adapter hears the odometry first, then the goal arrives as a PoseStamped
                assert wait_for(lambda: node.ros2.forwarded.get("odom", 0) > 0, 20.0), "no odometry"
                goal_pub = session.declare_publisher(ros2.goal_pose_key("ros1"))
                assert wait_for(lambda: goal_pub.matching_status.matching, 10.0)
                goal_pub.put(ros2.encode_pose_stamped(time.time(), *GOAL))
                assert wait_for(lambda: len(robot.plan) >= 2, 20.0), "no nav_msgs/Path on ros1/plan"
                assert robot.plan[-1] == pytest.approx(GOAL, abs=0.3)
                reached = wait_for(lambda: node.robot_states().get("ros1") == "reached", 45.0)
                assert reached, (node.robot_states(), (robot.x, robot.y))
                assert math.hypot(robot.x - GOAL[0], robot.y - GOAL[1]) < 0.3
                # the path goes round the wall of the small map (x = 3 m, up to y = 2.5 m)
                assert max(p[1] for p in robot.plan) > 2.5
                assert robot.cmd_count > 20
                assert robot.keys == {"ros1/cmd_vel", "ros1/plan"}
                assert node.ros2.forwarded.get("odom", 0) > 20 and node.ros2.forwarded.get("goal_pose") == 1
                goal_pub.undeclare()
            finally:
                robot.close()
    finally:
        node.close()


def test_bad_ros2_payloads_are_dropped_and_counted_and_the_adapter_goes_on():
    ep = endpoint()
    node = start_node(ep, ros2=True)
    try:
        with zenoh.open(make_config("client", connect=[ep])) as session:
            pub = session.declare_publisher(ros2.odom_key("junk"))
            assert wait_for(lambda: pub.matching_status.matching, 10.0)
            pub.put(b"not cdr")
            pub.put(ros2.encode_twist(1.0, 0.0, 0.0))     # the wrong type on odom
            assert wait_for(lambda: node.ros2.dropped.get("odom", 0) == 2, 10.0), node.ros2.dropped
            pub.put(ros2.encode_odometry(time.time(), *START, 0.0, 0.0))
            assert wait_for(lambda: node.ros2.forwarded.get("odom", 0) == 1, 10.0)
            pub.undeclare()
    finally:
        node.close()
