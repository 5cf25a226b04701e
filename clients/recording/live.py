"""Recording a live run from the Zenoh topics (``--record`` on serve, demo, fleet; ``--foxglove``).

Subscribers only enqueue (key, payload, receive time): a Zenoh callback never
waits on decoding or on the file. One thread decodes with `clients.protocol`,
logs each message on its channel (`channels.CHANNELS`) at its receive time
(wall clock, ns), and every ``1 / scene_hz`` s logs the robots' scene (discs at
each robot's last pose, the radius from its goal or the default). A full queue
drops and counts; a message that does not decode is dropped and counted too.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from clients import protocol as wire
from clients.recording.channels import (
    command_message,
    goal_message,
    grid_message,
    path_message,
    pose_message,
    robots_scene,
    spec,
    status_message,
    topic_for_key,
    tracks_scene,
)
from clients.recording.sink import Recorder

__all__ = ["ZenohRecorder", "live_recording", "node_recording"]

log = logging.getLogger("lodestar.recording")

_SUBS = (wire.POSE_SUB, wire.POSES_ALL_SUB, wire.CMD_SUB, wire.CMDS_SUB, wire.GOAL_SUB, wire.TRACKS_SUB,
         wire.PATH_SUB, wire.PLAN_SUB, wire.STATUS_SUB)


class ZenohRecorder:
    """Feeds a `Recorder` from Lodestar's Zenoh topics on ``session``.

    Parameters
    ----------
    session : zenoh.Session
        Any session that hears the fleet (client of the router, or the node's own).
    recorder : Recorder
        Where the channels go (MCAP file and/or live server).
    grid : OccupancyGrid, optional
        The map, logged on ``/lodestar/map`` at the start.
    grid_lookup : callable, optional
        ``map_id -> OccupancyGrid or None``: the map of a path's ``map_id`` is logged when a path on a
        new map is first seen (serve: its store).
    default_radius : float
        Robot radius [m] for the scene until a goal tells it.
    scene_hz : float
        Rate of the robots' scene [Hz].
    """

    def __init__(self, session: Any, recorder: Recorder, *, grid: Any = None,
                 grid_lookup: Callable[[str], Any] | None = None, default_radius: float = 0.2,
                 scene_hz: float = 10.0, queue_size: int = 200_000) -> None:
        self.session, self.rec = session, recorder
        self._grid, self._lookup = grid, grid_lookup
        self._maps_seen: set[str] = set()
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._subs: list[Any] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._radius0 = float(default_radius)
        self._period = 1.0 / float(scene_hz)
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._radius: dict[str, float] = {}
        self._state: dict[str, str] = {}
        self.dropped = 0
        self.bad = 0

    def start(self) -> ZenohRecorder:
        if self._grid is not None:
            g = self._grid
            self.rec.log("map", spec("map").topic_for(),
                         grid_message(g.occupied, g.resolution, g.origin, time.time(), g.unknown),
                         time.time_ns())
        for key in _SUBS:
            self._subs.append(self.session.declare_subscriber(key, self._enqueue))
        self._thread = threading.Thread(target=self._loop, name="lodestar-recorder", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Stop listening, log what is queued (bounded by ``timeout``), stop the thread. Idempotent."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception as exc:  # the session may be closed already
                log.debug("undeclare failed: %s", exc)
        self._subs.clear()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self.dropped or self.bad:
            log.warning("recording: %d messages dropped (queue full), %d undecodable", self.dropped, self.bad)

    def _enqueue(self, sample: Any) -> None:
        try:
            self._q.put_nowait((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _loop(self) -> None:
        next_scene = time.monotonic()
        while True:
            try:
                key, payload, ns = self._q.get(timeout=0.05)
            except queue.Empty:
                if self._stop.is_set():
                    break
                key = None
            if key is not None:
                try:
                    self._handle(key, payload, ns)
                except (wire.ProtocolError, ValueError) as exc:
                    self.bad += 1
                    log.debug("recording: dropped %s: %s", key, exc)
            now = time.monotonic()
            if now >= next_scene:
                next_scene = now + self._period
                self._scene(time.time_ns())

    def _scene(self, ns: int) -> None:
        if not self._poses:
            return
        ids = sorted(self._poses)
        xy = np.asarray([self._poses[r][:2] for r in ids], float)
        yaw = np.asarray([self._poses[r][2] for r in ids], float)
        radius = np.asarray([self._radius.get(r, self._radius0) for r in ids], float)
        self.rec.log("robots", spec("robots").topic_for(),
                     robots_scene(ns / 1e9, ids, xy, yaw, radius, [self._state.get(r) for r in ids]), ns)

    def _pose(self, rid: str, t: float, x: float, y: float, yaw: float, ns: int) -> None:
        self._poses[rid] = (x, y, yaw)
        self.rec.log("pose", spec("pose").topic_for(rid), pose_message(t, x, y, yaw), ns)

    def _handle(self, key: str, payload: bytes, ns: int) -> None:
        kind = key.split("/", 2)[1] if key.count("/") >= 2 else ""
        if kind == "poses":
            b = wire.BatchedPoses.decode(payload)
            for rid, row in zip(b.ids, b.poses, strict=True):
                self._pose(rid, b.t, float(row[0]), float(row[1]), float(row[2]), ns)
            return
        if kind == "cmds":
            b = wire.BatchedCommands.decode(payload)
            for k, rid in enumerate(b.ids):
                c = b.cmds[k]
                st = b.states[k] if k < len(b.states) else None
                self.rec.log("cmd", spec("cmd").topic_for(rid),
                             command_message(b.t, c[0], c[1], c[2], c[3], b.seq, st), ns)
            return
        found = topic_for_key(key)
        if found is None:
            return
        c, topic = found
        rid = key.rsplit("/", 1)[1]
        if c.kind == "pose":
            p = wire.Pose.decode(payload)
            self._pose(rid, p.t, p.x, p.y, p.yaw, ns)
        elif c.kind == "cmd":
            m = wire.Command.decode(payload)
            msg = command_message(m.t, m.vx, m.vy, m.v, m.w, m.seq, m.state, m.worker)
            self.rec.log("cmd", topic, msg, ns)
        elif c.kind == "status":
            s = wire.Status.decode(payload)
            self._state[rid] = str(s.state)
            self.rec.log("status", topic, status_message(s), ns)
        elif c.kind == "goal":
            g = wire.Goal.decode(payload)
            if g.radius is not None:
                self._radius[rid] = g.radius
            self.rec.log("goal", topic, goal_message(ns / 1e9, g.x, g.y), ns)
        elif c.kind == "path":
            p = wire.PathMsg.decode(payload)
            self._map_of(p.map_id)
            self.rec.log("path", topic, path_message(p.t, p.waypoints), ns)
        elif c.kind == "plan":
            p = wire.TimedPlan.decode(payload)
            self.rec.log("plan", topic, path_message(p.t, [q[:2] for q in p.points]), ns)
        elif c.kind == "tracks":
            tr = wire.Tracks.decode(payload)
            self.rec.log("tracks", topic, tracks_scene(tr.t, tr.tracks), ns)

    def _map_of(self, map_id: str) -> None:
        if self._lookup is None or map_id in self._maps_seen:
            return
        self._maps_seen.add(map_id)
        try:
            g = self._lookup(map_id)
        except Exception as exc:  # a map deleted meanwhile: the recording goes on without it
            log.info("recording: map %s not available: %s", map_id, exc)
            return
        if g is not None:
            self.rec.log("map", spec("map").topic_for(),
                         grid_message(g.occupied, g.resolution, g.origin, time.time(), g.unknown),
                         time.time_ns())


@contextlib.contextmanager
def live_recording(session: Any, *, record: str | None = None, foxglove: int | None = None,
                   grid: Any = None, grid_lookup: Callable[[str], Any] | None = None,
                   default_radius: float = 0.2, say: Callable[[str], None] | None = None,
                   ) -> Iterator[ZenohRecorder | None]:
    """``--record FILE.mcap`` and/or ``--foxglove [PORT]`` for a live run on ``session``.

    Yields the running `ZenohRecorder` (None when neither is asked); on exit the file is finished.
    ``say`` gets one line per opened sink (default: stderr).
    """
    if record is None and foxglove is None:
        yield None
        return
    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    rec = Recorder(record, foxglove_port=foxglove)
    zr = None
    try:
        zr = ZenohRecorder(session, rec, grid=grid, grid_lookup=grid_lookup,
                           default_radius=default_radius).start()
        if rec.port is not None:
            say(f"lodestar: Foxglove live server on ws://127.0.0.1:{rec.port} (Foxglove: Open connection, "
                "Foxglove WebSocket)")
        if record is not None:
            say(f"lodestar: recording to {record}")
        yield zr
    finally:
        if zr is not None:
            zr.close()
        rec.close()
        if record is not None:
            say(f"lodestar: wrote {record} ({sum(rec.counts.values())} messages on {len(rec.counts)} "
                "channels)")


def node_recording(node: Any, store: Any, settings: Any) -> contextlib.AbstractContextManager:
    """`live_recording` of a running controller node's session, as ``settings.record`` / ``.foxglove``
    ask (nothing when neither is set); maps come from ``store`` by the ``map_id`` of each path."""
    return live_recording(node.session, record=getattr(settings, "record", None),
                          foxglove=getattr(settings, "foxglove", None),
                          grid_lookup=None if store is None else store.get,
                          default_radius=float(getattr(settings, "robot_radius", 0.2)))
