"""Recording a simulated run (``scenario run --record``) from the simulator's log, in simulated time."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from clients.recording.channels import (
    command_message,
    grid_message,
    path_message,
    pose_message,
    robots_scene,
    spec,
    tracks_scene,
)
from clients.recording.sink import Recorder

__all__ = ["record_result"]


class _Track:
    __slots__ = ("id", "radius", "vx", "vy", "x", "y")

    def __init__(self, id: str, x: float, y: float, vx: float, vy: float, radius: float) -> None:
        self.id, self.x, self.y, self.vx, self.vy, self.radius = id, x, y, vx, vy, radius


def _headings(pos: np.ndarray, start_yaw: np.ndarray) -> np.ndarray:
    """(T, N) heading [rad] along the motion; held while a robot stands still."""
    T, n = pos.shape[:2]
    yaw = np.empty((T, n))
    cur = start_yaw.astype(float).copy()
    for k in range(T):
        if k + 1 < T:
            d = pos[k + 1] - pos[k]
            moving = np.isfinite(d).all(axis=1) & (np.hypot(d[:, 0], d[:, 1]) > 1e-6)
            cur = np.where(moving, np.arctan2(d[:, 1], d[:, 0]), cur)
        yaw[k] = cur
    return yaw


def record_result(rec: Recorder, scenario: Any, result: Any, *, scene_hz: float = 10.0) -> None:
    """Log one `planning.simulate.ScenarioResult` of ``scenario`` on the channels of `channels.CHANNELS`.

    Log times are simulated time [ns] from 0. Every sample: each robot's pose; every
    ``1 / scene_hz`` s: the robots' and obstacles' scenes; each control step: the world-frame
    command (the velocity the simulator applied, with the controller's state); each state change:
    a status; at t = 0 the map and each robot's waypoint path (the last path the controller held);
    at the end: the run's metrics on ``/lodestar/result``.
    """
    from planning.controller import STATES

    lg = result.log
    g = scenario.grid
    rec.log("map", spec("map").topic_for(),
            grid_message(g.occupied, g.resolution, g.origin, 0.0, g.unknown), 0)
    for q, rid in enumerate(lg.robot_ids):
        if len(lg.paths[q]):
            rec.log("path", spec("path").topic_for(rid), path_message(0.0, lg.paths[q]), 0)
    T, n = lg.pos.shape[:2]
    start_yaw = np.zeros(n)
    for q in range(n):
        wp = lg.paths[q]
        if len(wp) >= 2:
            start_yaw[q] = math.atan2(wp[1, 1] - wp[0, 1], wp[1, 0] - wp[0, 0])
    yaw = _headings(lg.pos, start_yaw)
    dt = float(lg.t[1] - lg.t[0]) if T > 1 else 1.0
    every = max(1, int(round(1.0 / (scene_hz * dt))))
    last_state = [None] * n
    pose_topics = [spec("pose").topic_for(r) for r in lg.robot_ids]
    cmd_topics = [spec("cmd").topic_for(r) for r in lg.robot_ids]
    status_topics = [spec("status").topic_for(r) for r in lg.robot_ids]
    track_topic = spec("tracks").topic_for("scenario")
    prev_tracks: np.ndarray | None = None
    for k in range(T):
        t = float(lg.t[k])
        ns = int(round(t * 1e9))
        states = [STATES[c] for c in lg.state[k]]
        for q in range(n):
            x, y = lg.pos[k, q]
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            rec.log("pose", pose_topics[q], pose_message(t, x, y, yaw[k, q]), ns)
            c = lg.cmd[k, q]
            if math.isfinite(c[0]):
                rec.log("cmd", cmd_topics[q], command_message(t, c[0], c[1], math.hypot(c[0], c[1]), 0.0,
                                                              state=states[q]), ns)
            if states[q] != last_state[q]:
                last_state[q] = states[q]
                rec.log("status", status_topics[q], {"t": t, "state": states[q], "code": None, "detail": None,
                                                     "goal_id": None, "distance": float(np.hypot(
                                                         *(lg.goal[q] - lg.pos[k, q]))),
                                                     "waiting_for": None}, ns)
        if k % every == 0 or k == T - 1:
            rec.log("robots", spec("robots").topic_for(),
                    robots_scene(t, lg.robot_ids, lg.pos[k], yaw[k], lg.robot_radius, states), ns)
            if lg.track_ids:
                cur = lg.track_pos[k]
                vel = (cur - prev_tracks) / (every * dt) if prev_tracks is not None else np.zeros_like(cur)
                prev_tracks = cur
                tracks = [_Track(oid, float(cur[j, 0]), float(cur[j, 1]),
                                 float(vel[j, 0]) if math.isfinite(vel[j, 0]) else 0.0,
                                 float(vel[j, 1]) if math.isfinite(vel[j, 1]) else 0.0,
                                 float(lg.track_radius[j]))
                          for j, oid in enumerate(lg.track_ids) if math.isfinite(cur[j, 0])]
                rec.log("tracks", track_topic, tracks_scene(t, tracks), ns)
    end_ns = int(round(float(lg.t[-1]) * 1e9)) if T else 0
    rec.log("result", spec("result").topic_for(), result.to_json(), end_ns)
