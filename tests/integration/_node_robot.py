"""A tiny simulated robot for the controller-node tests (its own Zenoh client session).

It integrates the latest command with `planning.kinematics.integrate`, publishes
its pose on ``lodestar/pose/{id}`` at ``rate_hz``, publishes its goal at start
and again whenever a controller's liveliness token appears (the restart rule of
`clients.protocol`), and records every command and status it hears. Callbacks
only store what arrived; the robot's own loop does the rest. Importable by
spawned processes (`run_robot_process`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from clients import protocol as wire
from clients.zenoh_config import make_config
from planning.kinematics import integrate


@dataclass
class RobotLog:
    """What a test robot saw (times on its monotonic clock [s])."""

    commands: list[tuple[float, wire.Command]] = field(default_factory=list)
    statuses: list[tuple[float, wire.Status]] = field(default_factory=list)
    paths: list[wire.PathMsg] = field(default_factory=list)
    goals_sent: int = 0
    positions: list[tuple[float, float, float]] = field(default_factory=list)

    @property
    def states(self) -> list[str]:
        return [s.state for _, s in self.statuses]

    def reached(self) -> bool:
        return any(s.state == "reached" for _, s in self.statuses)


class TestRobot:
    """A holonomic disc robot talking to a controller at ``endpoint``."""

    __test__ = False  # not a pytest class

    def __init__(self, endpoint: str, rid: str, start: tuple[float, float], goal: tuple[float, float], *,
                 rate_hz: float = 20.0, max_speed: float = 1.0, radius: float = 0.2,
                 map_id: str | None = None, cmd_timeout: float = 0.5, ready: Any = None) -> None:
        self.endpoint, self.id = endpoint, rid
        self.goal = wire.Goal(goal[0], goal[1], map_id=map_id, radius=radius, max_speed=max_speed)
        self.rate_hz, self.cmd_timeout = rate_hz, cmd_timeout
        self.ready = ready  # an Event set once the session and its declarations are up
        self.pos = np.array([start], dtype=float)
        self.vel = np.zeros((1, 2))
        self.log = RobotLog()
        self.publish_poses = True  # a test sets False to go silent
        self._lock = threading.Lock()
        self._inbox: dict[str, list[tuple[float, bytes]]] = {"cmd": [], "status": [], "path": []}
        self._resend = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # callbacks: store and return
    def _store(self, kind: str) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            with self._lock:
                self._inbox[kind].append((time.monotonic(), sample.payload.to_bytes()))
        return cb

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._resend.set()

    def run(self, duration: float, *, until_reached: bool = True) -> RobotLog:
        """Run for at most ``duration`` seconds (wall); returns the log."""
        conf = make_config("client", connect=[self.endpoint])
        with zenoh.open(conf) as s:
            subs = [s.declare_subscriber(wire.cmd_key(self.id), self._store("cmd")),
                    s.declare_subscriber(wire.status_key(self.id), self._store("status")),
                    s.declare_subscriber(wire.path_key(self.id), self._store("path")),
                    s.liveliness().declare_subscriber(wire.ALIVE_CONTROLLER_SUB, self._on_alive,
                                                      history=True)]
            pose_pub = s.declare_publisher(wire.pose_key(self.id))
            # the goal goes once a controller's subscriber matches (a fresh session may not have the
            # route yet and would drop it), blocking rather than dropping on congestion
            goal_pub = s.declare_publisher(wire.goal_key(self.id),
                                           congestion_control=zenoh.CongestionControl.BLOCK)
            if self.ready is not None:
                self.ready.set()
            period = 1.0 / self.rate_hz
            t0 = time.monotonic()
            k = 0
            last_cmd = np.zeros(2)
            last_cmd_at = -math.inf
            while not self._stop.is_set() and time.monotonic() - t0 < duration:
                if self._resend.is_set() and goal_pub.matching_status.matching:
                    self._resend.clear()
                    goal_pub.put(self.goal.encode())
                    self.log.goals_sent += 1
                with self._lock:
                    inbox, self._inbox = self._inbox, {"cmd": [], "status": [], "path": []}
                for at, b in inbox["cmd"]:
                    c = wire.Command.decode(b)
                    self.log.commands.append((at, c))
                    last_cmd, last_cmd_at = np.array([c.vx, c.vy]), at
                for at, b in inbox["status"]:
                    self.log.statuses.append((at, wire.Status.decode(b)))
                for _, b in inbox["path"]:
                    self.log.paths.append(wire.PathMsg.decode(b))
                now = time.monotonic()
                cmd = last_cmd if now - last_cmd_at < self.cmd_timeout else np.zeros(2)
                self.pos, _, self.vel = integrate(self.pos, np.zeros(1), self.vel, cmd[None, :], period,
                                                  max_speed=self.goal.max_speed)
                self.log.positions.append((now, float(self.pos[0, 0]), float(self.pos[0, 1])))
                if self.publish_poses:
                    pose_pub.put(wire.Pose(time.time(), float(self.pos[0, 0]), float(self.pos[0, 1]), 0.0,
                                           float(self.vel[0, 0]), float(self.vel[0, 1])).encode())
                if until_reached and self.log.reached():
                    break
                k += 1
                target = t0 + k * period
                self._stop.wait(max(0.0, target - time.monotonic()))
            for sub in subs:
                sub.undeclare()
        return self.log

    def start(self, duration: float, **kw: Any) -> TestRobot:
        self._thread = threading.Thread(target=self.run, args=(duration,), kwargs=kw, daemon=True)
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> RobotLog:
        assert self._thread is not None
        self._thread.join(timeout)
        return self.log

    def stop(self) -> None:
        self._stop.set()


def run_robot_process(endpoint: str, rid: str, start: tuple[float, float], goal: tuple[float, float],
                      duration: float, out: Any, ready: Any = None) -> None:
    """Entry of a spawned robot process: runs until reached or ``duration``, puts a summary on ``out``.

    ``ready`` (an Event) is set once its session is open, so a test can bound the spawn and the run apart.
    """
    log = TestRobot(endpoint, rid, start, goal, ready=ready).run(duration)
    final = log.positions[-1] if log.positions else (0.0, math.nan, math.nan)
    out.put({"id": rid, "reached": log.reached(), "states": sorted(set(log.states)),
             "commands": len(log.commands), "final": [final[1], final[2]], "paths": len(log.paths)})
