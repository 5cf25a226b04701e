"""Inbound side of the controller node: Zenoh samples to the per-tick inbox, decoding and drop accounting.

`IntakeMixin` is mixed into `service.node.ControllerNode` (its state is created in the node's ``__init__``):
each subscriber fills a Zenoh ring buffer (`RING` samples per kind), one intake thread drains them between
ticks into the inbox (the newest sample per key, with the node's monotonic receive time [s]), decoding the
first sample of a key per tick there so the tick rarely decodes; malformed payloads are dropped, counted per
kind and reason and logged at most once a second. See ``service.node``'s module docstring (Threads).

Single-key poses (``lodestar/pose/{robot}``) come through `PoseSubscriptions`: one wildcard subscriber while
the worker is alone in its group, one subscriber per robot it holds a goal for while other workers are alive,
so a worker of N receives only its own robots' poses (docs/sharding.md, "Poses: per-owner subscriptions").
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from clients import protocol as wire
from service.admission import MAX_NEW_KEYS_PER_TICK
from service.node_options import KINDS
from service.sharding import PEERS_PREFIX, decode_peers

__all__ = ["RING", "IntakeMixin", "Item", "PoseSubscriptions", "arrival", "intake_sleep", "trim_heap"]

#: An inbox entry: the payload, its size in bytes when over the limit, or (id, message) when the
#: callback decoded it; and the monotonic receive time [s].
Item = tuple[bytes | int | tuple[str, Any], float]
#: Samples each subscriber's ring buffer holds (Zenoh drops the oldest beyond: a flood costs bounded memory
#: and never blocks the session); the intake thread drains them in batches at its wakes (`_INTAKE_WAKES_S`),
#: and the tick once more at its start.
RING = {"pose": 1024, "goal": 1024, "poses": 16, "tracks": 16, "peers": 16}  # pose: at least 2 x max_robots
_INTAKE_BATCH = 256
#: When the rings are empty and few samples come (batched fleets, goals, tracks, peers, a few robots on
#: their own keys) the intake thread wakes once a period, this long before the next tick [s]: samples
#: that arrive for a tick are decoded off the tick, and a sample that arrives after the wake is taken by the
#: tick's own drain at its start (`_take_inbox`), so no sample waits for a later tick. A wake costs the
#: thread 40-90 us of CPU on this box whatever it finds (the sleep and the wake-up themselves:
#: ``threading.Event.wait`` 45 us at 1 ms, 88 us at 50 ms, unloaded), so it woke 6 times a period before
#: (after the tick, mid-period, 6, 3 and 1 ms before the tick, just after its start): 0.008-0.011 CPU s/s
#: per worker with nothing to do. A sample's receive time does not depend on the wakes: it is taken from
#: the router's timestamp (`arrival`).
_INTAKE_WAKES_S = (0.003,)
#: The wakes while poses come on one key per robot (more than `_INTAKE_BUSY` samples in the last period):
#: mid-period, then every millisecond of the last 8 before a tick, so the tick finds them decoded as when it
#: polled.
_INTAKE_WAKES_BUSY_S = (0.008, 0.007, 0.006, 0.005, 0.004, 0.003, 0.002, 0.001)
_INTAKE_BUSY = 32
#: The sleep when the tick's schedule is unknown or behind (before the first tick, a stalled tick) [s].
_INTAKE_FALLBACK_S = 0.005
#: The C heap is trimmed this often [s] (glibc keeps freed memory, e.g. a flood's buffers, otherwise).
_TRIM_EVERY_S = 10.0
#: The intake thread sweeps the per-robot pose rings at most this often [s] (the tick sweeps them once more
#: at its start): an empty ring costs ~0.1 us to poll, a sweep of 500 about 50 us; at most one sweep per wake
#: (`_INTAKE_WAKES_BUSY_S`) while samples keep coming.
_SWEEP_S = 0.001
#: Per-robot pose subscribers undeclared per tick at most (an undeclaration costs ~0.1-0.2 ms at 500 held;
#: the rest wait, their samples unread, so a takeover tick is not held up by hundreds of them).
_UNDECLARES_PER_TICK = 64
#: Most keys whose validated id is cached (cleared beyond: a flood of distinct keys costs a re-check).
_KEY_CACHE = 16_384
#: kind -> (key prefix, decoder)
DECODERS: dict[str, tuple[str, Callable[[bytes], Any]]] = {
    "pose": (wire.POSE_PREFIX, wire.Pose.decode_fields),
    "poses": (wire.POSES_PREFIX, wire.BatchedPoses.decode),
    "tracks": (wire.TRACKS_PREFIX, wire.Tracks.decode),
    "goal": (wire.GOAL_PREFIX, wire.Goal.decode),
    "peers": (PEERS_PREFIX, decode_peers),  # other workers' robots (service.sharding)
}


class IntakeMixin:
    """Callbacks, the intake thread and decoding of `service.node.ControllerNode` (see the module)."""

    #: single poses take their arrival from the router's stamp (`arrival`): while the intake is not busy
    _stamp_poses = False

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
        key_ids = self._key_ids  # the validated ids, cached per key (_key_id): looked up inline first
        robots = self._robots
        goals = self._goals
        # batched poses and tracks: keys new to the node are capped per tick (known ones always pass)
        known = {"poses": self._fleets, "tracks": self._tracks}.get(kind)
        shelf = self._shard.shelf  # robots another worker owns: their poses are dropped unread

        # batches, tracks and peers (a few a tick) take their arrival from the router's stamp, single poses
        # while few come (`_stamp_poses`); goals need no receive time
        stamped = kind in ("poses", "tracks", "peers")
        if "_drain_start" not in self.__dict__:  # before the first pass: nothing came before the subscriber
            self._drain_start = self._drain_lo = mono()

        def on_sample(sample: zenoh.Sample) -> None:
            rx = mono()
            if stamped or self._stamp_poses:
                rx = arrival(sample, rx, self._drain_lo)
            key = str(sample.key_expr)
            ident = key_ids.get(key)
            if ident is None:
                try:
                    ident = key_id(key, prefix)
                except wire.ProtocolError as exc:
                    self._drop(kind, "bad_key", str(exc))
                    return
            if kind == "peers" and ident == self.node_id:
                return  # our own robots, echoed
            payload = sample.payload
            n = len(payload)
            if kind == "pose" and ident not in robots:  # no goal for it: checked and counted, never stored
                if ident in shelf:  # another worker's robot (a handover in flight): counted, not decoded
                    with lock:
                        self._foreign += 1
                else:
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
                try:  # noqa: SIM105 - if bad, the tick decodes it again and counts the drop (no `suppress`: a
                    data = (ident, decoder(data))  # context manager per sample costs ~0.5 us)
                except Exception:
                    pass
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

    @property
    def _in_tick(self) -> bool:
        """True while a tick runs (the tick loop sets it); the intake thread waits on ``_tick_over`` then."""
        return self._in_tick_flag

    @_in_tick.setter
    def _in_tick(self, value: bool) -> None:
        over = self.__dict__.get("_tick_over")
        if over is None:
            over = self.__dict__["_tick_over"] = threading.Event()
        self._in_tick_flag = bool(value)
        if value:
            over.clear()
        else:
            over.set()

    def _intake_loop(self) -> None:
        """Drain the subscribers' ring buffers into the inbox (one thread: see the module's Threads)."""
        stop = self._stop
        trimmed_at = time.monotonic()
        period = 1.0 / float(self.options.rate_hz)
        handled, busy, tick_at = 0, True, self._next_tick_at
        while not stop.is_set():
            if self._in_tick_flag:  # the tick has the interpreter to itself: samples wait in the rings
                self._tick_over.wait(0.05)  # woken when it ends (polling would take the GIL from the tick)
                continue
            got = self._drain_rings()
            if got < 0:  # undeclared while closing
                return
            handled += got
            if tick_at != self._next_tick_at:  # a tick ran: how busy was the period before it
                tick_at = self._next_tick_at
                busy, handled = handled > _INTAKE_BUSY, 0
                # a few poses on their own keys: one wake a period, each pose's time from its stamp; many:
                # the busy wakes keep the receive times close (~2 us a pose saved, 20 000 a second)
                self._stamp_poses = not busy
            if got:
                continue
            now = time.monotonic()
            if now - trimmed_at >= _TRIM_EVERY_S:  # idle, between ticks
                trimmed_at = now
                trim_heap()
            # a plain sleep: ~50 us of CPU a wake against ~95 us for ``Event.wait`` (which makes and takes a
            # lock each time); a stop is seen within one sleep (at most a period)
            time.sleep(intake_sleep(self._next_tick_at - time.monotonic(), period, busy))

    def _drain_rings(self, *, tick: bool = False) -> int:
        """One pass over every ring (up to `_INTAKE_BATCH` samples each) into the inbox; returns the samples
        handled, -1 once the subscribers are gone. ``tick``: the tick's pass at its start (every per-robot
        ring swept, `PoseSubscriptions.drain` ``force``). One pass at a time (the intake thread's and the
        tick's never interleave, so the newest sample of a key stays the newest)."""
        got = 0
        with self._drain_lock:
            start = time.monotonic()
            self._drain_lo = self._drain_start  # what is in a ring now arrived after the last pass began
            self._drain_start = start
            try:
                got = self._poses.drain(time.monotonic(), force=tick)
            except Exception as exc:  # never lose the thread, never cost the tick
                self._warn("intake", f"handling a pose failed: {exc!r}")
            for sub, on_sample in self._subs:
                for _ in range(_INTAKE_BATCH):  # a few hundred per kind in turn: no kind starves another
                    try:
                        sample = sub.try_recv()
                    except Exception:  # undeclared while closing
                        return -1
                    if sample is None:
                        break
                    got += 1
                    try:
                        on_sample(sample)
                    except Exception as exc:  # never lose the thread
                        self._warn("intake", f"handling a sample failed: {exc!r}")
        return got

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
        """The tick's inbox (newest sample per key) and the count of ignored poses; resets both.

        Drains every ring once more first (`_drain_rings`), so a sample that arrived since the intake
        thread's last wake makes this tick."""
        self._drain_rings(tick=True)
        with self._lock:
            taken, ignored = self._inbox, self._ignored
            self._inbox = {k: {} for k in KINDS}
            self._ignored = 0
            ignored += self._foreign
            self._foreign = 0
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
            # a batch's key is shared (lodestar/poses/{fleet}) or per owner (.../{fleet}/[{group}/]{worker})
            ident = (wire.fleet_from_poses_key(key) if prefix == wire.POSES_PREFIX
                     else wire.robot_from_key(key, prefix))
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


class PoseSubscriptions:
    """How one worker hears single-key poses ``lodestar/pose/{robot}``: by wildcard alone, per robot shared.

    - *Alone* in its group (the single node, or the last worker standing): one wildcard subscriber
      ``lodestar/pose/*`` into a ring of ``ring`` samples, drained by the intake thread in batches. Poses of
      robots without a goal are heard too (validated and counted, never stored), as a single node always did.
    - *Shared* (other workers alive): one subscriber per robot the worker holds a goal for (its own robots),
      each into a ring of one sample (the newest pose is all the tick wants), so Zenoh's routing delivers
      the other workers' robots' poses to them only and this worker never sees them. Subscribers are
      declared when a goal is accepted or a robot taken over and undeclared when it is forgotten or handed
      over (`add` / `remove`, tick thread); the intake thread sweeps the rings every `_SWEEP_S` and the tick
      once more at its start (`sweep`).

    Zenoh's declaration cost grows with the subscribers a session holds (measured with eclipse-zenoh 1.10:
    ~20 us each up to 100, ~50 us at 500, ~120 us at 1000, ~0.4 ms at 2000), which is why a worker alone keeps
    the one wildcard: a 2 -> 1 takeover then costs one declaration, not hundreds. Undeclarations are spread
    over ticks (`_UNDECLARES_PER_TICK`, `housekeep`).

    Parameters
    ----------
    ring : int
        Capacity of the wildcard subscriber's ring (samples).
    """

    def __init__(self, ring: int) -> None:
        self.ring = int(ring)
        self.shared = False
        self._session: Any = None
        self._on_sample: Callable[[Any], None] | None = None
        self._wild: Any = None
        self._own: dict[str, Any] = {}  # robot -> its subscriber (shared mode)
        self._quiet: set[str] = set()  # robots whose poses come batched: rings swept by the tick only
        self._snapshot: tuple[Any, ...] = ()  # the intake thread's copy of the loud robots' subscribers
        self._all: tuple[Any, ...] = ()  # and of every robot's (the tick's sweep)
        self._dirty = False
        self._lock = threading.Lock()
        self._retired: list[Any] = []  # subscribers waiting for their undeclaration (housekeep)
        self._swept_at = 0.0

    def open(self, session: Any, on_sample: Callable[[Any], None]) -> None:
        """Start alone: the wildcard subscriber (`start` of the node, before the first tick)."""
        self._session, self._on_sample = session, on_sample
        self.shared = False
        self._wild = session.declare_subscriber(wire.POSE_SUB, zenoh.handlers.RingChannel(self.ring))

    def __len__(self) -> int:
        """Per-robot subscribers held (0 while alone)."""
        return len(self._own)

    def share(self, shared: bool, robots: Any) -> None:
        """Switch to per-robot subscribers for ``robots`` (``shared``) or back to the wildcard (tick thread).

        Shared: declares the subscribers still missing for ``robots`` first, then drops the wildcard, so
        every robot's route exists before the old one goes. Alone: the wildcard first, then the per-robot
        subscribers are retired.
        """
        s = self._session
        if s is None:
            return
        if shared:
            self.shared = True
            for rid in robots:
                self.add(rid)
            wild, self._wild = self._wild, None
            if wild is not None:
                with contextlib.suppress(Exception):
                    wild.undeclare()
        elif self.shared or self._wild is None:
            if self._wild is None:
                self._wild = s.declare_subscriber(wire.POSE_SUB, zenoh.handlers.RingChannel(self.ring))
            self.shared = False
            with self._lock:
                self._retired.extend(self._own.values())
                self._own.clear()
                self._quiet.clear()
                self._dirty = True

    def add(self, rid: str) -> None:
        """Hear robot ``rid``'s poses (shared mode; a no-op alone or if already held). Tick thread."""
        if not self.shared or rid in self._own or self._session is None:
            return
        sub = self._session.declare_subscriber(wire.pose_key(rid), zenoh.handlers.RingChannel(1))
        with self._lock:
            self._own[rid] = sub
            self._dirty = True

    def quiet(self, rid: str, quiet: bool) -> None:
        """``rid``'s poses come batched (``quiet``) or on its own key again: a quiet robot's ring is swept
        only by the tick (once a tick, ~0.1 us), not every `_SWEEP_S` by the intake thread. Tick thread."""
        if quiet == (rid in self._quiet) or rid not in self._own:
            return
        with self._lock:
            if quiet:
                self._quiet.add(rid)
            else:
                self._quiet.discard(rid)
            self._dirty = True

    def remove(self, rid: str) -> None:
        """Stop hearing robot ``rid``'s poses (undeclared by a later `housekeep`). Tick thread."""
        if rid not in self._own:
            return
        with self._lock:
            self._quiet.discard(rid)
            sub = self._own.pop(rid, None)
            if sub is not None:
                self._retired.append(sub)
                self._dirty = True

    def housekeep(self) -> None:
        """Undeclare `_UNDECLARES_PER_TICK` retired subscribers (tick thread, once a tick); half the backlog
        when more than 4 x that wait (a goal flood of robots forgotten again must not pile them up)."""
        if not self._retired:
            return
        with self._lock:
            k = len(self._retired)
            k = _UNDECLARES_PER_TICK if k <= 4 * _UNDECLARES_PER_TICK else k // 2
            batch, self._retired = self._retired[:k], self._retired[k:]
        for sub in batch:
            with contextlib.suppress(Exception):  # already gone with the session
                sub.undeclare()

    def drain(self, now: float, *, force: bool = False, wildcard: bool = True) -> int:
        """Hand pending pose samples to the callback; returns how many (intake thread; the tick: ``force``;
        ``wildcard`` False: the per-robot rings only).

        The wildcard's ring is drained by up to `_INTAKE_BATCH` samples a call; the per-robot rings are swept
        once each, at most every `_SWEEP_S` unless ``force`` (those of `quiet` robots only when ``force``).
        """
        on_sample = self._on_sample
        if on_sample is None:
            return 0
        got = 0
        wild = self._wild
        if wild is not None and wildcard:
            for _ in range(_INTAKE_BATCH):
                try:
                    sample = wild.try_recv()
                except Exception:  # undeclared meanwhile
                    break
                if sample is None:
                    break
                got += 1
                on_sample(sample)
        if not self._own and not self._dirty:
            return got
        if not force and now - self._swept_at < _SWEEP_S:
            return got
        self._swept_at = now
        if self._dirty:
            with self._lock:
                quiet = self._quiet
                self._snapshot = tuple(sub for rid, sub in self._own.items() if rid not in quiet)
                self._all = tuple(self._own.values())
                self._dirty = False
        for sub in self._all if force else self._snapshot:
            try:
                sample = sub.try_recv()
            except Exception:  # undeclared meanwhile (retired, or the session closed)
                continue
            if sample is not None:
                got += 1
                on_sample(sample)
        return got

    def close(self) -> None:
        """Forget every subscriber (the session's close undeclares them)."""
        with self._lock:
            self._own.clear()
            self._quiet.clear()
            self._retired.clear()
            self._snapshot = self._all = ()
            self._dirty = False
        self._wild = None
        self._session = self._on_sample = None
        self.shared = False


def intake_sleep(to_tick: float, period: float, busy: bool = False) -> float:
    """How long the idle intake thread sleeps [s] when the next tick starts in ``to_tick`` [s] (``period``
    [s] apart): until the next of `_INTAKE_WAKES_S` before it, else that instant before the tick after it
    (at least 0.2 ms); ``busy``: until the middle of the period or the next of `_INTAKE_WAKES_BUSY_S`, then
    just after the tick's start (parked while it runs). `_INTAKE_FALLBACK_S` when the schedule is unknown or
    behind.

    >>> [round(intake_sleep(t, 0.05), 4) for t in (0.04, 0.02, 0.005, 0.0031, 0.0015, -1.0)]
    [0.037, 0.017, 0.002, 0.0501, 0.0485, 0.005]
    >>> [round(intake_sleep(t, 0.05, busy=True), 4) for t in (0.04, 0.0055, 0.0005)]
    [0.015, 0.0005, 0.0007]
    """
    if to_tick <= 0.0 or to_tick > 2.0 * period:
        return _INTAKE_FALLBACK_S
    befores = (0.5 * period, *_INTAKE_WAKES_BUSY_S) if busy else _INTAKE_WAKES_S
    for before in befores:
        if to_tick - before > 0.0002:
            return to_tick - before
    if not busy:  # woken for this tick already: the next wake is before the tick after it
        return to_tick + period - _INTAKE_WAKES_S[0]
    return to_tick + 0.0002  # just after the tick started: parked on ``_tick_over`` from then


def arrival(sample: Any, rx: float, lo: float) -> float:
    """A sample's arrival on the monotonic clock [s], found in a ring at ``rx`` after a pass over the rings
    that began at ``lo`` (so it arrived in ``(lo, rx]``).

    The router that routed it stamped it (Zenoh's routers add a timestamp to every sample without one, on
    their wall clock): ``rx`` minus the sample's age on this host's wall clock. A stamp that cannot be
    right (from the future, or from before ``lo``: that router's clock is off this host's) or none gives
    ``rx``, what the receive time was before. The router's stamp is taken before its hop to this worker (on
    one host tens of microseconds): the age it gives is that much longer, never shorter. A router whose
    clock is behind by less than the time since the pass makes the age that much longer too.

    >>> from types import SimpleNamespace as NS
    >>> from datetime import datetime, timezone
    >>> import time
    >>> ts = NS(get_time=lambda: datetime.fromtimestamp(time.time() - 0.004, timezone.utc))
    >>> round(10.0 - arrival(NS(timestamp=ts), 10.0, 9.99), 3)
    0.004
    >>> arrival(NS(timestamp=ts), 10.0, 9.998), arrival(NS(timestamp=None), 10.0, 9.9)
    (10.0, 10.0)
    """
    ts = sample.timestamp
    if ts is None:
        return rx
    try:
        age = time.time() - ts.get_time().timestamp()
    except (AttributeError, ValueError, OverflowError):  # not a Zenoh timestamp: the pass's time
        return rx
    if age <= 0.0 or rx - age < lo:  # the router's clock ahead of this host's, or behind by more than a pass
        return rx
    return rx - age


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

