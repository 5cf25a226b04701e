"""Admission control of the controller node over real Zenoh sessions (issue 13, items 7 and 8).

Each test reproduces a defect of the node before admission control: a goal
flood stopped the ticks, failed robots were commanded forever, there was no
robot limit, and plans were served first-come. Floods are sized to make the
old behaviour fail by a wide margin (seconds without a tick) while the new one
finishes in a fraction of that.
"""

from __future__ import annotations

import re
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from clients import protocol as wire
from clients.zenoh_config import make_config

sys.path.insert(0, str(Path(__file__).parent))
from _node_env import GOAL, START, endpoint, routed_publisher, start_node, wait_for  # noqa: E402
from _node_robot import TestRobot  # noqa: E402

pytestmark = pytest.mark.timeout(60)
BLOCK = zenoh.CongestionControl.BLOCK


def _put(s: zenoh.Session, key: str, payload: bytes) -> None:
    s.put(key, payload, congestion_control=BLOCK)


def _tick_gaps(node, since: float) -> float:
    starts = [t for t, *_ in list(node.stats.tick_log) if t >= since]
    return float(np.diff(starts).max()) if len(starts) > 1 else float("inf")


def test_goal_flood_keeps_ticking_and_robots_without_poses_are_forgotten():
    """Item 7: 3000 goals on distinct keys, no poses. Before: ~7 s in one tick, the robots kept forever."""
    ep = endpoint()
    node = start_node(ep, goal_budget=50, max_robots=500, no_pose_timeout_s=1.0)
    robot = None
    try:
        robot = TestRobot(ep, "real", START, GOAL).start(40.0)
        assert wait_for(lambda: any(not c.is_zero for _, c in robot.log.commands), 15)
        n = 3000
        with zenoh.open(make_config("client", connect=[ep])) as s:
            routed_publisher(s, wire.goal_key("fa0")).undeclare()
            flood_at = time.monotonic()
            payload = b'{"x": 5, "y": 1}'
            for i in range(n):
                _put(s, wire.goal_key(f"fa{i}"), payload)
            flood_done = time.monotonic()
            # every goal that reached the node is accounted for: evicted, forgotten for want of a pose, or
            # refused at the door (goals beyond the subscriber's ring buffer are dropped by Zenoh, uncounted)
            def accounted() -> int:
                f = node.stats.forgotten
                return (f.get("no_pose", 0) + f.get("evicted", 0)
                        + node.stats.dropped.get(("goal", "backlog_full"), 0))

            def settled() -> bool:
                h = node.health()
                return h["waiting_for_pose"] == 0 and h["goals_pending"] == 0 and accounted() >= 1000

            assert wait_for(settled, 20), (node.stats.forgotten, node.stats.dropped)
            taken = node.stats.received["goal"] - robot.log.goals_sent  # minus the real robot's goals
            assert accounted() == taken + node.stats.dropped.get(("goal", "backlog_full"), 0)
        assert set(node.robot_states()) == {"real"}
        h = node.health()
        assert h["waiting_for_pose"] == 0 and h["goals_pending"] == 0 and h["healthy"]
        # bounded work per tick: the ticks went on through the flood and its drain
        assert _tick_gaps(node, flood_at) < 1.0, _tick_gaps(node, flood_at)
        cmds = [at for at, _ in robot.log.commands if at >= flood_at]
        assert cmds and float(np.diff([flood_at, *cmds]).max()) < 1.0
        assert flood_done - flood_at < 20
        log = robot.join(40)
        assert log.reached()
        assert node.stats.tick_errors == 0
    finally:
        if robot is not None:
            robot.stop()
            robot.join(5)
        node.close()


def test_a_failed_robot_is_forgotten_once_its_poses_stop():
    """Item 8: a goal into a wall after one pose. Before: 20 zero commands a second, forever."""
    ep = endpoint()
    node = start_node(ep, forget_after_s=1.0)
    heard: list[tuple[float, str]] = []
    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            subs = [s.declare_subscriber(k, lambda smp: heard.append((time.monotonic(), str(smp.key_expr))))
                    for k in (wire.cmd_key("f1"), wire.status_key("f1"))]
            goal = routed_publisher(s, wire.goal_key("f1"))
            goal.put(wire.Goal(3.1, 1.0, goal_id="wall").encode())  # inside the wall: GOAL_OCCUPIED
            assert wait_for(lambda: "f1" in node.robot_states(), 5)
            pose = routed_publisher(s, wire.pose_key("f1"))
            pose.put(wire.Pose(time.time(), 1.0, 1.0, 0.0, 0.0, 0.0).encode())
            assert wait_for(lambda: node.robot_states().get("f1") == "failed", 10)
            assert wait_for(lambda: "f1" not in node.robot_states(), 10)
            gone = time.monotonic()
            n_cmds = sum(k == wire.cmd_key("f1") for _, k in heard)
            assert n_cmds > 0  # it was commanded (zeros) while it was held
            time.sleep(0.3)  # no event to wait on: the absence of commands is the point
            late = [at for at, k in heard if k == wire.cmd_key("f1") and at > gone + 0.1]
            assert late == []
            for sub in subs:
                sub.undeclare()
        assert node.stats.forgotten.get("silent") == 1
        assert node.stats.plans.get("GOAL_OCCUPIED") == 1
    finally:
        node.close()


def test_robot_limit_refuses_with_a_status_and_admits_after_room_frees():
    ep = endpoint()
    node = start_node(ep, max_robots=2, forget_after_s=1.0)
    statuses: list[wire.Status] = []
    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            sub = s.declare_subscriber(wire.status_key("c"), lambda smp: statuses.append(
                wire.Status.decode(smp.payload.to_bytes())))
            routed_publisher(s, wire.goal_key("a")).undeclare()
            pose_pub = routed_publisher(s, wire.pose_key("a"))
            stop = threading.Event()
            senders = {"a": True, "b": True, "c": True}

            def poses() -> None:  # every robot that is still "on" sends a pose every 50 ms
                while not stop.is_set():
                    for rid, on in list(senders.items()):
                        if on:
                            _put(s, wire.pose_key(rid), wire.Pose(time.time(), 1.0, 1.0, 0, 0, 0).encode())
                    stop.wait(0.05)

            th = threading.Thread(target=poses, daemon=True)
            for rid in ("a", "b"):
                _put(s, wire.goal_key(rid), wire.Goal(*GOAL).encode())
            th.start()
            assert wait_for(lambda: node.health()["robots"] == 2, 10)
            _put(s, wire.goal_key("c"), wire.Goal(*GOAL, goal_id="third").encode())
            assert wait_for(lambda: statuses, 10)
            assert statuses[0].state == "failed" and statuses[0].code == "ROBOT_LIMIT"
            assert statuses[0].goal_id == "third" and "max_robots" in statuses[0].detail
            assert node.stats.dropped[("goal", "robot_limit")] >= 1
            assert "c" not in node.robot_states() and node.health()["robots"] == 2
            senders["a"] = False  # a goes silent: forgotten after forget_after_s, room for c
            assert wait_for(lambda: "a" not in node.robot_states(), 10)
            _put(s, wire.goal_key("c"), wire.Goal(*GOAL, goal_id="again").encode())
            assert wait_for(lambda: node.robot_states().get("c") in ("navigating", "stale", "reached"), 10)
            assert set(node.robot_states()) == {"b", "c"}
            stop.set()
            th.join(5)
            pose_pub.undeclare()
            sub.undeclare()
    finally:
        node.close()


def test_a_driving_robot_is_planned_before_a_flood_of_new_robots():
    """Plans are one per robot and served robots go first: before, a new goal queued behind every fake."""
    ep = endpoint()
    node = start_node(ep, goal_budget=500)
    order: list[tuple[float, str]] = []
    grid_of = node.grid

    def slow_grid(map_id: str):  # planner thread: fake robots' plans take 20 ms each
        order.append((time.monotonic(), map_id))
        if map_id == "slow":
            time.sleep(0.02)
        return grid_of(map_id)

    node.grid = slow_grid
    robot = None
    n = 150
    try:
        robot = TestRobot(ep, "real", START, GOAL).start(40.0, until_reached=False)
        assert wait_for(lambda: robot.log.paths, 15)
        with zenoh.open(make_config("client", connect=[ep])) as s:
            routed_publisher(s, wire.goal_key("fk0")).undeclare()
            routed_publisher(s, wire.pose_key("fk0")).undeclare()
            for i in range(n):
                _put(s, wire.goal_key(f"fk{i}"), wire.Goal(5.0, 3.5, map_id="slow").encode())
            assert wait_for(lambda: node.health()["waiting_for_pose"] == n, 10)
            def poses() -> bool:  # a tick starts serving at most 50 new robots: send until all are served
                for i in range(n):
                    _put(s, wire.pose_key(f"fk{i}"), wire.Pose(time.time(), 1.0, 3.5, 0, 0, 0).encode())
                return node.health()["robots"] == n + 1
            assert wait_for(poses, 10, step=0.05)
            assert wait_for(lambda: node.health()["plans_pending"] >= n // 2, 10)
            regoal_at = time.monotonic()
            _put(s, wire.goal_key("real"), wire.Goal(1.0, 3.5, radius=0.2, max_speed=1.0).encode())
            assert wait_for(lambda: len(robot.log.paths) >= 2, 10)
            still_queued = node.health()["plans_pending"]
        assert still_queued >= 10  # the real robot did not wait for the flood's plans
        # the real robot's plan started after at most the fake plan in progress (and one taken meanwhile)
        real = next(k for k, (at, mid) in enumerate(order) if at > regoal_at and mid == "small")
        fakes_before = sum(1 for at, mid in order[:real] if at > regoal_at and mid == "slow")
        assert fakes_before <= 2, fakes_before
        assert tuple(robot.log.paths[-1].waypoints[-1]) == (1.0, 3.5)
    finally:
        if robot is not None:
            robot.stop()
            robot.join(5)
        node.close()


def test_malformed_poses_of_unknown_robots_are_counted_not_stored():
    ep = endpoint()
    node = start_node(ep)
    try:
        with zenoh.open(make_config("client", connect=[ep])) as s:
            pub = routed_publisher(s, wire.pose_key("nobody"))
            pub.put(b"{not json")
            pub.put(wire.Pose(time.time(), 1.0, 1.0, 0, 0, 0).encode())
            assert wait_for(lambda: node.stats.dropped.get(("pose", "bad_json")) == 1, 5)
            assert wait_for(lambda: node.stats.received["pose"] >= 1, 5)
            pub.undeclare()
        assert node.robot_states() == {}
    finally:
        node.close()


def test_admission_settings_reach_the_node_and_bad_values_are_one_line(tmp_path):
    import subprocess

    from service.node import NodeOptions
    from service.settings import Settings

    o = NodeOptions.from_settings(Settings(data_dir=tmp_path, max_robots=7, goal_budget=3,
                                           no_pose_timeout_s=2.0, forget_after_s=30.0, watchdog_s=0.5))
    got = (o.max_robots, o.goal_budget, o.no_pose_timeout_s, o.forget_after_s, o.watchdog_s)
    assert got == (7, 3, 2.0, 30.0, 0.5)
    res = subprocess.run([sys.executable, "-m", "service.cli", "controller", "--max-robots", "0", "--listen",
                          "tcp/127.0.0.1:1", "--data-dir", str(tmp_path)], capture_output=True, text=True,
                         timeout=50)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    # one line naming the setting (the Settings flags say "--max-robots", the options "max_robots")
    assert len(lines) == 1 and re.search(r"max[_-]robots must be (an integer )?>= 1", lines[0]), res.stderr
