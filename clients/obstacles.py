"""The obstacle publisher: a scenario file's moving obstacles as tracks, in real time.

`ObstaclePublisher` plays the obstacles of a scenario (docs/architecture.md section 7) with
`planning.scenario.ObstacleScript` (the simulator's own obstacle motion:
constant velocity or waypoints at a speed, triggers, spawns relative to a
robot) and publishes them as `clients.protocol.Tracks` on
``lodestar/tracks/{source}`` at a fixed rate. Triggers and spawn points use
the robots' latest poses heard on ``lodestar/pose/*`` and ``lodestar/poses/*``.
Script time 0 is the moment `ObstaclePublisher.run` is told to start (the live
runner's "go"); times on the wire are the wall clock.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from clients import protocol as P  # noqa: N812 (the protocol namespace, as in service.node)
from planning.scenario import ObstacleScript, Scenario

__all__ = ["ObstaclePublisher", "run_obstacles_process"]

log = logging.getLogger(__name__)


class ObstaclePublisher:
    """Publish a scenario's scripted obstacles as tracks.

    Parameters
    ----------
    session : zenoh.Session or None
        Open session (the caller closes it); None: compute and record only.
    scenario : Scenario
        Only its ``obstacles`` are used.
    source : str, optional
        Track source id in ``lodestar/tracks/{source}``.
    rate_hz : float, optional
        Publication rate [Hz] (default: 1 / scenario.dt).
    record : bool, optional
        Keep each tick's obstacle positions in `times` / `positions`.
    """

    def __init__(self, session: Any, scenario: Scenario, *, source: str = "scenario",
                 rate_hz: float | None = None, record: bool = True) -> None:
        self.session = session
        self.script = ObstacleScript(scenario)
        self.ids = [o.id for o in scenario.obstacles]
        self._index = {oid: k for k, oid in enumerate(self.ids)}
        self.source = P.check_id(source, "track source id")
        self.rate_hz = float(rate_hz if rate_hz is not None else 1.0 / scenario.dt)
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.record = record
        self.robot_positions: dict[str, tuple[float, float]] = {}
        self.times: list[float] = []             # script time [s] of each recorded tick
        self.walls: list[float] = []             # wall clock [s] of each recorded tick
        self.positions: list[np.ndarray] = []    # (M, 2) per tick, NaN while absent
        self.velocities: list[np.ndarray] = []   # (M, 2) per tick [m/s], as published; NaN while absent
        self.dropped = 0
        self._inbox: dict[str, bytes] = {}
        self._pub: Any = None
        self._subs: list[Any] = []
        self._last_warn = 0.0

    # -- lifetime ---------------------------------------------------------------

    def open(self) -> ObstaclePublisher:
        if self.session is not None and self._pub is None:
            self._pub = self.session.declare_publisher(P.tracks_key(self.source))
            self._subs = [self.session.declare_subscriber(P.POSE_SUB, self._on_sample),
                          self.session.declare_subscriber(P.POSES_ALL_SUB, self._on_sample)]  # per-owner too
        return self

    def close(self) -> None:
        for ent in [*self._subs, *([self._pub] if self._pub is not None else [])]:
            with contextlib.suppress(Exception):
                ent.undeclare()
        self._subs, self._pub = [], None

    def __enter__(self) -> ObstaclePublisher:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- inputs -----------------------------------------------------------------

    def _on_sample(self, sample: Any) -> None:
        self._inbox[str(sample.key_expr)] = sample.payload.to_bytes()

    def _drain(self) -> None:
        for key in list(self._inbox):
            payload = self._inbox.pop(key)
            try:
                if key.startswith(P.POSES_PREFIX + "/"):
                    b = P.BatchedPoses.decode(payload)
                    for rid, row in zip(b.ids, b.poses, strict=True):
                        self.robot_positions[rid] = (float(row[0]), float(row[1]))
                else:
                    rid = P.robot_from_key(key, P.POSE_PREFIX)
                    pose = P.Pose.decode(payload)
                    self.robot_positions[rid] = (pose.x, pose.y)
            except P.ProtocolError as exc:
                self.dropped += 1
                now = time.monotonic()
                if now - self._last_warn >= 1.0:
                    self._last_warn = now
                    log.warning("obstacles: dropped a malformed pose on %s (%d so far): %s", key,
                                self.dropped, exc)

    # -- the tick ---------------------------------------------------------------

    def step(self, t: float, *, wall: float | None = None) -> P.Tracks:
        """Tracks at script time ``t`` [s] (non-decreasing); published when there is a session."""
        self._drain()
        tr = self.script.tracks_at(t, self.robot_positions)
        stamp = time.time() if wall is None else wall
        msg = P.Tracks(stamp, tuple(
            P.Track(str(oid), float(p[0]), float(p[1]), float(v[0]), float(v[1]), float(r))
            for oid, p, v, r in zip(tr.ids, tr.pos, tr.vel, tr.radius, strict=True)))
        if self._pub is not None:
            self._pub.put(msg.encode())
        if self.record:
            rows = np.full((len(self.ids), 2), np.nan)
            vels = np.full((len(self.ids), 2), np.nan)
            for oid, p, v in zip(tr.ids, tr.pos, tr.vel, strict=True):
                rows[self._index[oid]] = p
                vels[self._index[oid]] = v
            self.times.append(float(t))
            self.walls.append(stamp)
            self.positions.append(rows)
            self.velocities.append(vels)
        return msg

    def run(self, *, t_go_wall: float, duration: float, stop: Callable[[], bool] | None = None) -> None:
        """Publish on a drift-free schedule from wall time ``t_go_wall`` (script t = 0) for ``duration`` s."""
        period = 1.0 / self.rate_hz
        delay = t_go_wall - time.time()
        if delay > 0:
            time.sleep(delay)
        m0 = time.monotonic() - max(0.0, -delay)   # monotonic instant of script time 0
        w0 = t_go_wall
        k = 0
        while True:
            now = time.monotonic()
            t = now - m0
            if t >= duration or (stop is not None and stop()):
                return
            self.step(t, wall=w0 + t)
            k = max(k + 1, int(t / period) + 1)   # never a burst of late ticks
            time.sleep(max(0.0, m0 + k * period - time.monotonic()))


def run_obstacles_process(conf_json: dict, scenario_doc: Any, *, t_go: Any, go: Any, stop: Any,
                          duration: float, result_queue: Any, source: str = "scenario",
                          rate_hz: float | None = None, ready: Any = None) -> None:
    """Entry point of a spawned obstacle-publisher process (the live runner).

    ``scenario_doc`` is what `planning.scenario.load_scenario` accepts (a path
    or the parsed JSON). Waits for the ``go`` event, reads the start wall time
    from ``t_go`` (a shared double), plays the obstacles until ``stop`` or
    ``duration``, then puts ``{"ids", "t", "wall", "pos", "start_time"}`` on
    ``result_queue``.
    """
    import zenoh

    from clients.zenoh_config import make_config
    from planning.scenario import load_scenario

    scenario = load_scenario(scenario_doc)
    with zenoh.open(make_config(**conf_json)) as session, ObstaclePublisher(
            session, scenario, source=source, rate_hz=rate_hz) as pub:
        if ready is not None:
            ready.set()
        while not go.wait(0.1):
            if stop.is_set():
                break
        if go.is_set():
            pub.run(t_go_wall=float(t_go.value), duration=duration, stop=stop.is_set)
        result_queue.put({"ids": pub.ids, "t": pub.times, "wall": pub.walls,
                          "pos": [p.tolist() for p in pub.positions],
                          "vel": [v.tolist() for v in pub.velocities], "start_time": pub.script.start_time,
                          "dropped": pub.dropped})
