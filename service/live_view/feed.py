"""The live view's Zenoh intake: subscribers on ring buffers, drained and decoded once per frame.

Each subscriber hands its samples to a Zenoh ring buffer (`RING` samples per
kind; beyond, Zenoh drops the oldest), so Zenoh's threads never run Python and a
slow view never stalls a session. `LiveFeed.drain`, called by the view's frame
thread, empties the rings, keeps the newest payload per key and decodes each
with `clients.protocol` (a flood costs one decode per key and frame). A
malformed payload is dropped, counted per kind and reason
(``lodestar_liveview_dropped_messages_total``) and logged at most once a second
per kind; the feed goes on.

The low-rate kinds (paths, timed plans, statuses, goals, tracks) are
subscribed from `LiveFeed.open` on, so a viewer that connects late still sees
every robot's current path; the high-rate kinds (poses, batched poses,
commands) only while someone watches (`LiveFeed.watch`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

from prometheus_client import Counter

from clients import protocol as wire
from service.live_view.state import FleetView
from service.metrics import REGISTRY
from service.node_metrics import RateLimitedLog

__all__ = ["HIGH_RATE", "LOW_RATE", "RING", "LiveFeed"]

log = logging.getLogger(__name__)

#: kind -> (subscription key, key prefix, decoder)
_KINDS: dict[str, tuple[str, str, Callable[[bytes], Any]]] = {
    "path": (wire.PATH_SUB, wire.PATH_PREFIX, wire.PathMsg.decode),
    "plan": (wire.PLAN_SUB, wire.PLAN_PREFIX, wire.TimedPlan.decode),
    "status": (wire.STATUS_SUB, wire.STATUS_PREFIX, wire.Status.decode),
    "goal": (wire.GOAL_SUB, wire.GOAL_PREFIX, wire.Goal.decode),
    "tracks": (wire.TRACKS_SUB, wire.TRACKS_PREFIX, wire.Tracks.decode),
    "pose": (wire.POSE_SUB, wire.POSE_PREFIX, wire.Pose.decode_fields),
    "poses": (wire.POSES_ALL_SUB, wire.POSES_PREFIX, wire.BatchedPoses.decode),  # per-owner batches too
    "cmd": (wire.CMD_SUB, wire.CMD_PREFIX, wire.Command.decode),
}
LOW_RATE = ("path", "plan", "status", "goal", "tracks")
HIGH_RATE = ("pose", "poses", "cmd")
#: Ring buffer sizes [samples]: a frame at 20 Hz drains 2500 poses of 1000 robots at 50 Hz.
RING = {"path": 4096, "plan": 4096, "status": 4096, "goal": 4096, "tracks": 64, "pose": 8192, "poses": 64,
        "cmd": 8192}
#: Samples taken from one ring per drain at most (the rest wait for the next frame).
MAX_PER_DRAIN = 20_000

DROPPED = Counter("lodestar_liveview_dropped_messages_total",
                  "Messages the live view dropped, by kind and reason", ["kind", "reason"], registry=REGISTRY)


class LiveFeed:
    """Zenoh subscriptions of the live view, feeding a `FleetView`.

    Parameters
    ----------
    session : zenoh.Session
        An open session (the feed declares and undeclares subscribers on it; the
        caller closes it).
    view : FleetView
        Receives the decoded messages.

    Notes
    -----
    Not thread-safe: one thread (the view's frame thread) calls every method.
    """

    def __init__(self, session: Any, view: FleetView) -> None:
        self.session = session
        self.view = view
        self.dropped: dict[tuple[str, str], int] = {}
        self.received: dict[str, int] = dict.fromkeys(_KINDS, 0)
        self._subs: dict[str, Any] = {}
        self._warn = RateLimitedLog(1.0)
        for kind in LOW_RATE:
            self._declare(kind)

    @property
    def watching(self) -> bool:
        """The high-rate kinds are subscribed."""
        return all(k in self._subs for k in HIGH_RATE)

    def watch(self, on: bool) -> None:
        """Subscribe (``on``) or unsubscribe the high-rate kinds: poses, batched poses, commands."""
        for kind in HIGH_RATE:
            if on and kind not in self._subs:
                self._declare(kind)
            elif not on and kind in self._subs:
                self._subs.pop(kind).undeclare()

    def _declare(self, kind: str) -> None:
        import zenoh

        ring = zenoh.handlers.RingChannel(RING[kind])
        self._subs[kind] = self.session.declare_subscriber(_KINDS[kind][0], ring)

    def close(self) -> None:
        """Undeclare every subscriber (the session stays open)."""
        for sub in self._subs.values():
            try:
                sub.undeclare()
            except Exception as exc:  # closing must never raise into a shutdown path
                log.debug("undeclaring a live-view subscriber failed: %s", exc)
        self._subs.clear()

    def drain(self, rx: float) -> int:
        """Take every waiting sample, keep the newest per key, decode and apply them; the count taken.

        ``rx`` is the receive time [s, monotonic] given to the view.
        """
        total = 0
        for kind, sub in list(self._subs.items()):
            newest: dict[str, bytes] = {}
            for _ in range(MAX_PER_DRAIN):
                sample = sub.try_recv()
                if sample is None:
                    break
                newest[str(sample.key_expr)] = sample.payload.to_bytes()
                total += 1
            if newest:
                self.received[kind] += len(newest)
                self._apply(kind, newest, rx)
        return total

    def _apply(self, kind: str, newest: dict[str, bytes], rx: float) -> None:
        _, prefix, decode = _KINDS[kind]
        v = self.view
        for key, payload in newest.items():
            try:
                ident = (wire.fleet_from_poses_key(key) if kind == "poses"
                         else wire.robot_from_key(key, prefix))
            except wire.ProtocolError as exc:
                self._drop(kind, "bad_key", f"{key}: {exc}")
                continue
            try:
                msg = decode(payload)
            except wire.ProtocolError as exc:
                self._drop(kind, exc.reason, f"{key}: {exc}")
                continue
            except Exception as exc:  # a decoder bug must not stop the feed
                self._drop(kind, "invalid", f"{key}: {exc!r}")
                continue
            if kind == "pose":
                v.pose(ident, *msg[1:], rx)
            elif kind == "poses":
                v.poses(msg, rx)
            elif kind == "tracks":
                v.tracks_from(ident, msg, rx)
            else:
                getattr(v, {"cmd": "command"}.get(kind, kind))(ident, msg, rx)

    def _drop(self, kind: str, reason: str, detail: str) -> None:
        self.dropped[(kind, reason)] = self.dropped.get((kind, reason), 0) + 1
        DROPPED.labels(kind, reason).inc()
        self._warn(f"live-{kind}", f"live view dropped a {kind} message ({reason}): {detail[:300]}")


def subscription_keys(kinds: Sequence[str]) -> list[str]:
    """The Zenoh key expressions of ``kinds`` (for documentation and tests)."""
    return [_KINDS[k][0] for k in kinds]
