"""Inbound side of the controller node: Zenoh samples to the per-tick inbox, decoding and drop accounting.

`IntakeMixin` is mixed into `service.node.ControllerNode` (its state is created in the node's ``__init__``):
each subscriber fills a Zenoh ring buffer (`RING` samples per kind), one intake thread drains them between
ticks into the inbox (the newest sample per key, with the node's monotonic receive time [s]), decoding the
first sample of a key per tick there so the tick rarely decodes; malformed payloads are dropped, counted per
kind and reason and logged at most once a second. See ``service.node``'s module docstring (Threads).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

import zenoh

from clients import protocol as wire
from service.admission import MAX_NEW_KEYS_PER_TICK
from service.node_options import KINDS

__all__ = ["RING", "IntakeMixin", "Item", "trim_heap"]

#: An inbox entry: the payload, its size in bytes when over the limit, or (id, message) when the
#: callback decoded it; and the monotonic receive time [s].
Item = tuple[bytes | int | tuple[str, Any], float]
#: Samples each subscriber's ring buffer holds (Zenoh drops the oldest beyond: a flood costs bounded memory
#: and never blocks the session); the intake thread drains them in batches, polling every 0.5 ms when idle.
RING = {"pose": 1024, "goal": 1024, "poses": 16, "tracks": 16}  # pose: at least 2 x max_robots
_INTAKE_BATCH = 256
_INTAKE_IDLE_S = 0.0005
#: The C heap is trimmed this often [s] (glibc keeps freed memory, e.g. a flood's buffers, otherwise).
_TRIM_EVERY_S = 10.0
#: Most keys whose validated id is cached (cleared beyond: a flood of distinct keys costs a re-check).
_KEY_CACHE = 16_384
#: kind -> (key prefix, decoder)
DECODERS: dict[str, tuple[str, Callable[[bytes], Any]]] = {
    "pose": (wire.POSE_PREFIX, wire.Pose.decode_fields),
    "poses": (wire.POSES_PREFIX, wire.BatchedPoses.decode),
    "tracks": (wire.TRACKS_PREFIX, wire.Tracks.decode),
    "goal": (wire.GOAL_PREFIX, wire.Goal.decode),
}


class IntakeMixin:
    """Callbacks, the intake thread and decoding of `service.node.ControllerNode` (see the module)."""

    def _make_callback(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """The callback of ``kind``: keep the newest sample per key; decode it if it is the tick's first.

        The first sample of a key since the last tick is decoded here (bounded by
        the protocol's size limits), while the tick thread sleeps; a later one
        for the same key before the tick only replaces the bytes, and the tick
        decodes whatever is newest. So a flood of samples costs one parse per key
        and tick at most, never a stalled session, and the normal case (one pose
        per robot and tick) keeps decoding off the tick.
        """
        lock = self._lock
        mono = time.monotonic
        limit = wire.MAX_MESSAGE_BYTES if kind in ("pose", "goal") else wire.MAX_BATCH_BYTES
        prefix, decoder = DECODERS[kind]
        key_id = self._key_id
        robots = self._robots
        goals = self._goals
        # batched poses and tracks: keys new to the node are capped per tick (known ones always pass)
        known = {"poses": self._fleets, "tracks": self._tracks}.get(kind)

        def on_sample(sample: zenoh.Sample) -> None:
            rx = mono()
            key = str(sample.key_expr)
            try:
                ident = key_id(key, prefix)
            except wire.ProtocolError as exc:
                self._drop(kind, "bad_key", str(exc))
                return
            payload = sample.payload
            n = len(payload)
            if kind == "pose" and ident not in robots:  # no goal for it: checked and counted, never stored
                self._check_ignored(key, payload, n)
                return
            data: bytes | int | tuple = n if n > limit else payload.to_bytes()  # a huge one is never copied
            if kind == "goal":
                if type(data) is bytes and key not in goals:
                    with contextlib.suppress(Exception):  # if bad, the tick decodes it again and counts it
                        data = (ident, decoder(data))
                if not goals.offer(key, (data, rx), known=ident in robots):
                    self._drop("goal", "backlog_full", f"{key}: {len(goals)} goals wait for the node already")
                return
            if type(data) is bytes and key not in self._inbox[kind]:
                with contextlib.suppress(Exception):  # if bad, the tick decodes it again and counts the drop
                    data = (ident, decoder(data))
            refused = False
            with lock:
                box = self._inbox[kind]
                if known is not None and key not in box and ident not in known:
                    refused = self._new_keys[kind] >= MAX_NEW_KEYS_PER_TICK
                    self._new_keys[kind] += not refused
                if not refused:
                    box[key] = (data, rx)
            if refused:
                self._drop(kind, "too_many_keys", f"{key}: over {MAX_NEW_KEYS_PER_TICK} new keys in a tick")

        return on_sample

    def _intake_loop(self) -> None:
        """Drain the subscribers' ring buffers into the inbox (one thread: see the module's Threads)."""
        subs = list(self._subs)
        stop = self._stop
        trimmed_at = time.monotonic()
        while not stop.is_set():
            if self._in_tick:  # the tick has the interpreter to itself: samples wait in the rings
                time.sleep(_INTAKE_IDLE_S)
                continue
            got = 0
            for sub, on_sample in subs:
                for _ in range(_INTAKE_BATCH):  # a few hundred per kind in turn: no kind starves another
                    try:
                        sample = sub.try_recv()
                    except Exception:  # undeclared while closing
                        return
                    if sample is None:
                        break
                    got += 1
                    try:
                        on_sample(sample)
                    except Exception as exc:  # never lose the thread
                        self._warn("intake", f"handling a sample failed: {exc!r}")
            if not got:
                now = time.monotonic()
                if now - trimmed_at >= _TRIM_EVERY_S:  # idle, between ticks
                    trimmed_at = now
                    trim_heap()
                time.sleep(_INTAKE_IDLE_S)

    def _check_ignored(self, key: str, payload: Any, n: int) -> None:
        """A pose of a robot the node holds no goal for: count it as received, or dropped if malformed."""
        if n > wire.MAX_MESSAGE_BYTES:
            self._drop("pose", "too_large", f"{key}: {n} bytes")
            return
        try:
            wire.Pose.decode_fields(payload.to_bytes())
        except wire.ProtocolError as exc:
            self._drop("pose", exc.reason, f"{key}: {exc}")
        except Exception as exc:  # a decoder bug must not stop the callback
            self._drop("pose", "invalid", f"{key}: {exc!r}")
        else:
            with self._lock:
                self._ignored += 1

    def _take_inbox(self) -> tuple[dict[str, dict[str, Item]], int]:
        with self._lock:
            taken, ignored = self._inbox, self._ignored
            self._inbox = {k: {} for k in KINDS}
            self._ignored = 0
            for k in self._new_keys:
                self._new_keys[k] = 0
        return taken, ignored

    # ------------------------------------------------------------------ drop accounting

    def _drop(self, kind: str, reason: str, detail: str) -> None:
        """Count and log one dropped message (any thread)."""
        key = (kind, reason)
        with self._drop_lock:
            self.stats.dropped[key] = self.stats.dropped.get(key, 0) + 1
        self._metrics.dropped.labels(kind, reason).inc()
        self._warn(kind, f"dropped {kind} message ({reason}): {detail}")

    def _key_id(self, key: str, prefix: str) -> str:
        """The id in ``key`` (validated once per key, then cached); raises `ProtocolError`."""
        ident = self._key_ids.get(key)
        if ident is None:
            ident = wire.robot_from_key(key, prefix)
            if len(self._key_ids) > _KEY_CACHE:  # bounded: a flood of distinct keys cannot grow it forever
                self._key_ids.clear()
            self._key_ids[key] = ident
        return ident

    def _decoded(self, kind: str, key: str, data: bytes | int | tuple[str, Any]) -> tuple[str, Any] | None:
        """``(id, message)`` of one inbox entry, or None after counting why it was dropped."""
        if type(data) is tuple:  # decoded by the callback
            return data
        prefix, decoder = DECODERS[kind]
        try:
            ident = self._key_id(key, prefix)
        except wire.ProtocolError as exc:
            self._drop(kind, "bad_key", str(exc))
            return None
        if isinstance(data, int):
            self._drop(kind, "too_large", f"{key}: {data} bytes")
            return None
        try:
            return ident, decoder(data)
        except wire.ProtocolError as exc:
            self._drop(kind, exc.reason, f"{key}: {exc}")
        except Exception as exc:  # a decoder bug must not stop the tick
            self._drop(kind, "invalid", f"{key}: {exc!r}")
        return None


def trim_heap() -> None:
    """Give the C heap's free memory back to the OS (glibc ``malloc_trim``; a no-op elsewhere)."""
    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        try:
            import ctypes

            _MALLOC_TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM: Any = None

