"""The controller node's ROS 2 adapter (``--ros2``, ``LODESTAR_ROS2``): ROS 2 messages over Zenoh.

It translates, inside the node's own Zenoh session, between zenoh-bridge-ros2dds's
keys (`clients.ros2`) and Lodestar's protocol, so the node itself stays one
code path::

    {robot}/odom       Odometry     -> lodestar/pose/{robot}  Pose (world velocity from the base-frame twist)
    {robot}/goal_pose  PoseStamped  -> lodestar/goal/{robot}  Goal (the node's default radius, speed, ...)
    lodestar/cmd/{robot}   Command  -> {robot}/cmd_vel        Twist in the robot's base frame
    lodestar/path/{robot}  PathMsg  -> {robot}/plan           Path (frame ``map``)

Only robots heard on ``{robot}/odom`` get ``cmd_vel`` and ``plan``. Zenoh
callbacks only enqueue (a bounded queue; overflow is dropped and counted); one
thread decodes and republishes. Bad payloads are dropped, counted per kind and
logged (rate-limited), and the loop goes on.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from typing import Any

from clients import protocol as wire
from clients import ros2
from planning.vocabulary import Kinematics

__all__ = ["Ros2Adapter"]

log = logging.getLogger("lodestar.node.ros2")


class Ros2Adapter:
    """ROS 2 <-> Lodestar translation on ``session`` (see the module docstring).

    Parameters
    ----------
    session : zenoh.Session
        The node's session (puts reach the node's own subscribers).
    kinematics : str
        The node's default kinematics: how a command becomes a Twist ("diff-drive": ``v``, ``w``;
        "holonomic": the world-frame ``vx, vy`` rotated into the base frame by the last odometry yaw).
    queue_size : int
        Messages held for the translation thread; more are dropped and counted.
    """

    def __init__(self, session: Any, *, kinematics: str = "holonomic", queue_size: int = 10000) -> None:
        self._session = session
        self._diff = kinematics == Kinematics.DIFF_DRIVE
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._yaw: dict[str, float] = {}
        self._goal_seq: dict[str, int] = {}
        self._subs: list[Any] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.dropped: dict[str, int] = {}
        self.forwarded: dict[str, int] = {}
        self._last_log = 0.0

    def start(self) -> Ros2Adapter:
        s = self._session
        for kind, key in (("odom", ros2.KEYS["odom"]), ("goal_pose", ros2.KEYS["goal_pose"]),
                          ("cmd", wire.CMD_SUB), ("path", wire.PATH_SUB)):
            self._subs.append(s.declare_subscriber(key, self._enqueue(kind)))
        self._thread = threading.Thread(target=self._loop, name="lodestar-node-ros2", daemon=True)
        self._thread.start()
        log.info("ROS 2 adapter on: %s in, %s/%s out", ", ".join(ros2.KEYS.values()), "*/cmd_vel", "*/plan")
        return self

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception as exc:  # the session may be closing already
                log.debug("undeclare failed: %s", exc)
        self._subs.clear()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def _enqueue(self, kind: str) -> Any:
        q = self._q

        def cb(sample: Any) -> None:
            try:
                q.put_nowait((kind, str(sample.key_expr), sample.payload.to_bytes()))
            except queue.Full:
                self._drop(kind, "queue full")
        return cb

    def _drop(self, kind: str, why: str) -> None:
        self.dropped[kind] = self.dropped.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last_log > 5.0:
            self._last_log = now
            log.warning("ROS 2 adapter dropped a %s message: %s (dropped so far: %s)", kind, why,
                        self.dropped)

    def _loop(self) -> None:
        handlers = {"odom": self._odom, "goal_pose": self._goal, "cmd": self._cmd, "path": self._path}
        while not self._stop.is_set():
            try:
                kind, key, payload = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                handlers[kind](key, payload)
                self.forwarded[kind] = self.forwarded.get(kind, 0) + 1
            except (ros2.Ros2Error, wire.ProtocolError) as exc:
                self._drop(kind, str(exc))
            except Exception as exc:  # a put on a closing session; never end the loop
                self._drop(kind, f"{type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ in

    def _odom(self, key: str, payload: bytes) -> None:
        rid = ros2.robot_from_ros2_key(key, "odom")
        o = ros2.decode_odometry(payload)
        self._yaw[rid] = o.yaw
        self._session.put(wire.pose_key(rid), wire.encode_pose(o.t, o.x, o.y, o.yaw, o.vx, o.vy))

    def _goal(self, key: str, payload: bytes) -> None:
        rid = ros2.robot_from_ros2_key(key, "goal_pose")
        t, x, y, _yaw, _frame = ros2.decode_pose_stamped(payload)
        n = self._goal_seq[rid] = self._goal_seq.get(rid, 0) + 1
        goal = wire.Goal(x, y, goal_id=f"ros2-{n}")
        self._session.put(wire.goal_key(rid), goal.encode())

    # ------------------------------------------------------------------ out

    def _cmd(self, key: str, payload: bytes) -> None:
        rid = wire.robot_from_key(key, wire.CMD_PREFIX)
        yaw = self._yaw.get(rid)
        if yaw is None:
            return   # not a ROS 2 robot
        c = wire.Command.decode(payload)
        if self._diff:
            tw = ros2.encode_twist(c.v, 0.0, c.w)
        else:
            cy, sy = math.cos(yaw), math.sin(yaw)
            tw = ros2.encode_twist(cy * c.vx + sy * c.vy, -sy * c.vx + cy * c.vy, c.w)
        self._session.put(ros2.cmd_vel_key(rid), tw)

    def _path(self, key: str, payload: bytes) -> None:
        rid = wire.robot_from_key(key, wire.PATH_PREFIX)
        if rid not in self._yaw:
            return
        p = wire.PathMsg.decode(payload)
        self._session.put(ros2.plan_key(rid), ros2.encode_path(p.t, p.waypoints))
