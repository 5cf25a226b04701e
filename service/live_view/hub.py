"""The live view's frame thread and its viewers: one snapshot per frame, latest-wins per viewer.

`LiveView` owns a Zenoh client session (joining the service's own router, or
the network it was told to connect to), a `LiveFeed` and a `FleetView`. One
thread runs a drift-free schedule at ``rate_hz`` (tick k at t0 + k / rate_hz,
late ticks skipped, never run in a burst): it drains the feed, builds the
frame and encodes it once (orjson) for every viewer, then wakes the viewers'
coroutines on their event loops (``call_soon_threadsafe``). Zenoh callbacks
never run Python (ring buffers, `service.live_view.feed`) and the thread never
waits for a viewer.

A viewer (`Viewer`, one per WebSocket) sends the newest frame when it is ready
for one: a viewer slower than the frame rate skips frames (counted in
``dropped``) instead of queueing them. Paths and plans go to each viewer once
per version (`Viewer.changes`), so a skipped frame never loses a path.

While nobody watches, the thread runs at `IDLE_HZ`, keeps only the low-rate
subscriptions (paths, plans, statuses, goals, tracks) and builds no frames.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import orjson
from prometheus_client import Counter, Gauge

from clients.zenoh_config import DEFAULT_ENDPOINT
from service.live_view.feed import LiveFeed
from service.live_view.state import FleetView, warm_up
from service.metrics import REGISTRY

__all__ = ["IDLE_HZ", "RATE_HZ", "LiveView", "Published", "Viewer", "connect_endpoints"]

log = logging.getLogger(__name__)

#: Frames per second sent to viewers (the issue asks for at least 10).
RATE_HZ = 20.0
#: Drain rate while nobody watches [Hz] (keeps the low-rate rings short).
IDLE_HZ = 2.0
#: Seconds the high-rate subscriptions stay after the last viewer left (a page reload keeps them).
LINGER_S = 10.0
#: Seconds between attempts to open the Zenoh session while it cannot be opened.
RETRY_S = 2.0

FRAMES = Counter("lodestar_liveview_frames_total", "Frames built by the live view", registry=REGISTRY)
VIEWERS = Gauge("lodestar_liveview_viewers", "Live view WebSocket clients connected", registry=REGISTRY)
SKIPPED = Counter("lodestar_liveview_skipped_frames_total",
                  "Frames a slow viewer skipped (it got a newer one instead)", registry=REGISTRY)


def connect_endpoints(listen: Sequence[str], connect: Sequence[str]) -> list[str]:
    """Where the view's client session connects: ``connect`` if given, else the service's own listeners.

    A listener on an unspecified address (0.0.0.0, [::]) is reached on loopback.

    >>> connect_endpoints(["tcp/0.0.0.0:7447"], [])
    ['tcp/127.0.0.1:7447']
    >>> connect_endpoints(["tcp/127.0.0.1:7447"], ["tcp/10.0.0.2:7447"])
    ['tcp/10.0.0.2:7447']
    """
    if connect:
        return list(connect)
    out = []
    for ep in listen:
        proto, _, rest = ep.partition("/")
        host, _, port = rest.rpartition(":")
        if host in ("0.0.0.0", "[::]", "::", ""):
            host = "127.0.0.1" if host != "[::]" else "[::1]"
        out.append(f"{proto}/{host}:{port}")
    return out


@dataclass(frozen=True)
class Published:
    """One frame as every viewer gets it (immutable: handed across threads)."""

    seq: int
    frame: str                                   # the frame's JSON
    versions: dict[str, int]                     # robot -> version of its path and plan
    statics: dict[str, str]                      # robot -> JSON of its path and plan (that version)
    trails: str | None                           # JSON of every trail, when a new viewer asked for it
    trails_gen: int


@dataclass(eq=False)
class Viewer:
    """One WebSocket viewer: what it has been sent, and the event that wakes it."""

    loop: asyncio.AbstractEventLoop
    event: asyncio.Event = field(default_factory=asyncio.Event)
    seq: int = 0
    sent: dict[str, int] = field(default_factory=dict)
    frames: int = 0
    dropped: int = 0
    trails_gen: int = 0

    def wake(self) -> None:
        self.event.set()

    def changes(self, pub: Published) -> dict[str, Any]:
        """The paths and plans this viewer lacks, and the robots it holds that are gone."""
        new = {rid: pub.statics[rid] for rid, ver in pub.versions.items()
               if self.sent.get(rid) != ver and rid in pub.statics}
        gone = [rid for rid in self.sent if rid not in pub.versions]
        for rid in gone:
            del self.sent[rid]
        for rid in new:
            self.sent[rid] = pub.versions[rid]
        return {"robots": new, "gone": gone}


class LiveView:
    """Zenoh to WebSocket: the live view of one service process.

    Parameters
    ----------
    settings : service.settings.Settings
        ``zenoh_listen``/``zenoh_connect``/``zenoh_config`` say where the Zenoh
        network is; ``controller_mode`` and ``safety`` the controller parameters
        (anchors and ranges are drawn as that controller computes them);
        ``robot_radius`` and ``track_ttl_s`` as the node.
    rate_hz : float
        Frames per second while someone watches.
    """

    def __init__(self, settings: Any, *, rate_hz: float = RATE_HZ) -> None:
        from planning.controller import ControllerParams

        self.settings = settings
        self.rate_hz = float(rate_hz)
        self.params = ControllerParams.from_dict(getattr(settings, "controller_mode", None),
                                                 safety=bool(getattr(settings, "safety", True)))
        self.view = FleetView(self.params, default_radius=float(getattr(settings, "robot_radius", 0.2)),
                              track_ttl_s=float(getattr(settings, "track_ttl_s", 1.0)),
                              forget_after_s=float(getattr(settings, "forget_after_s", 60.0)))
        # the service's own node without --listen (or a config file) listens on the default endpoint
        listen = list(settings.zenoh_listen or [])
        own_node = getattr(settings, "controller", False) and not getattr(settings, "zenoh_config", None)
        if not listen and own_node:
            listen = [DEFAULT_ENDPOINT]
        self.endpoints = connect_endpoints(listen, settings.zenoh_connect)
        self._lock = threading.Lock()
        self._viewers: set[Viewer] = set()
        self._latest: Published | None = None
        self._trails_wanted = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None            # why the session is not open, while it is not
        self.frames = 0
        self.late_frames = 0
        self.skipped = 0                         # frames slow viewers skipped (all viewers)
        self.build_ms_max = 0.0
        self._build_ms_sum = 0.0
        self.session: Any = None
        self.feed: LiveFeed | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> LiveView:
        """Start the frame thread (it opens the Zenoh session, retrying while the network is not there)."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="lodestar-liveview", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread (bounded join), undeclare, close the session. Safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._close_session()
        with self._lock:
            viewers = list(self._viewers)
        for v in viewers:
            v.loop.call_soon_threadsafe(v.wake)

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._stop.is_set()

    def _open_session(self) -> bool:
        import zenoh

        from clients.zenoh_config import make_config

        if not self.endpoints and self.settings.zenoh_config is None:
            self.error = "no Zenoh endpoint to join (the service has neither --listen nor --connect)"
            return False
        try:
            conf = make_config("client", connect=self.endpoints, config_file=self.settings.zenoh_config)
            self.session = zenoh.open(conf)
            self.feed = LiveFeed(self.session, self.view)
        except Exception as exc:
            msg = f"cannot open the live view's Zenoh session to {', '.join(self.endpoints)}: {exc}"
            if msg != self.error:
                log.warning("%s (retrying every %.0f s)", msg, RETRY_S)
            self.error = msg
            self._close_session()
            return False
        self.error = None
        log.info("live view subscribed through %s", ", ".join(self.endpoints))
        return True

    def _close_session(self) -> None:
        feed, self.feed = self.feed, None
        session, self.session = self.session, None
        if feed is not None:
            feed.close()
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # closing must never raise into a shutdown path
                log.warning("closing the live view's Zenoh session failed: %s", exc)

    # ------------------------------------------------------------------ viewers

    def attach(self) -> Viewer:
        """A new viewer on the running event loop; it is woken at every frame until `detach`."""
        v = Viewer(asyncio.get_running_loop())
        with self._lock:
            self._viewers.add(v)
            self._trails_wanted += 1
            v.trails_gen = self._trails_wanted
            VIEWERS.set(len(self._viewers))
        return v

    def detach(self, v: Viewer) -> None:
        with self._lock:
            self._viewers.discard(v)
            VIEWERS.set(len(self._viewers))

    @property
    def viewers(self) -> int:
        with self._lock:
            return len(self._viewers)

    def latest(self) -> Published | None:
        """The newest frame (None before the first)."""
        return self._latest

    def stats(self) -> dict[str, Any]:
        """Counters for ``GET /live/stats``: frames, rate, build time, viewers, the feed's drops.

        ``t`` is this process's monotonic clock [s], so that two reads give rates on the server's clock.
        """
        feed = self.feed
        return {"t": time.monotonic(), "rate_hz": self.rate_hz, "frames": self.frames,
                "late_frames": self.late_frames,
                "build_ms_mean": round(self._build_ms_sum / self.frames, 3) if self.frames else None,
                "build_ms_max": round(self.build_ms_max, 3), "viewers": self.viewers, "skipped": self.skipped,
                "connected": feed is not None, "error": self.error, "endpoints": self.endpoints,
                "mode": self.view.mode, "robots": len(self.view.robots),
                "received": dict(feed.received) if feed else {},
                "dropped": {f"{k}/{r}": n for (k, r), n in feed.dropped.items()} if feed else {}}

    # ------------------------------------------------------------------ the frame thread

    def _run(self) -> None:
        warm_up()   # the compiled anchor rule, before the first frame rather than inside it
        next_open = 0.0
        idle_since: float | None = None
        k, t0, period = 0, time.monotonic(), 1.0 / self.rate_hz
        while not self._stop.is_set():
            now = time.monotonic()
            if self.feed is None and now >= next_open and not self._open_session():
                next_open = now + RETRY_S
            watching = self.viewers > 0
            feed = self.feed
            if feed is not None:
                try:
                    idle_since = self._step(feed, watching, now, idle_since)
                except Exception as exc:  # never lose the thread; the next frame tries again
                    log.exception("live view frame failed: %s", exc)
            # drift-free schedule while watched; a slow idle poll otherwise
            if watching:
                k += 1
                due = t0 + k * period
                late = time.monotonic() - due
                if late > period:  # skip the missed ticks, never run them in a burst
                    self.late_frames += int(late / period)
                    k += int(late / period)
                    due = t0 + k * period
                self._stop.wait(max(0.0, due - time.monotonic()))
            else:
                self._stop.wait(1.0 / IDLE_HZ)
                k, t0 = 0, time.monotonic()

    def _step(self, feed: LiveFeed, watching: bool, now: float, idle_since: float | None) -> float | None:
        if watching:
            feed.watch(True)
            idle_since = None
        elif feed.watching:
            idle_since = now if idle_since is None else idle_since
            if now - idle_since >= LINGER_S:
                feed.watch(False)
        t_build = time.perf_counter()
        feed.drain(now)
        if not watching:
            self.view.expire(now)
            return idle_since
        view = self.view
        prev = self._latest
        seq = (prev.seq if prev else 0) + 1
        frame = orjson.dumps({**view.frame(now, time.time()), "seq": seq}).decode()
        versions = view.versions()
        statics = {}
        for rid, ver in versions.items():  # re-encode only what changed since the last frame
            if prev is not None and prev.versions.get(rid) == ver and rid in prev.statics:
                statics[rid] = prev.statics[rid]
            else:
                statics[rid] = orjson.dumps(view.static_payload(rid)).decode()
        with self._lock:
            wanted = self._trails_wanted
            viewers = list(self._viewers)
        trails = None
        if prev is None or prev.trails_gen < wanted:
            trails = orjson.dumps({"type": "trails", "trails": view.trails()}).decode()
        pub = Published(seq, frame, versions, statics,
                        trails if trails is not None else (prev.trails if prev else None),
                        wanted if trails is not None else (prev.trails_gen if prev else 0))
        self._latest = pub
        ms = (time.perf_counter() - t_build) * 1e3
        self.frames += 1
        self._build_ms_sum += ms
        self.build_ms_max = max(self.build_ms_max, ms)
        FRAMES.inc()
        for v in viewers:
            try:
                v.loop.call_soon_threadsafe(v.wake)
            except RuntimeError:  # its loop has closed: the viewer is gone
                self.detach(v)
        return idle_since


async def next_frame(view: LiveView, viewer: Viewer, timeout: float) -> Published | None:
    """Wait (bounded) for a frame newer than the viewer's last; None on timeout or when the view closed."""
    end = viewer.loop.time() + timeout
    while not view.closed:
        viewer.event.clear()  # before looking: a frame published after the look sets it again
        pub = view.latest()
        if pub is not None and pub.seq > viewer.seq:
            if viewer.seq:
                skipped = pub.seq - viewer.seq - 1
                viewer.dropped += skipped
                if skipped:
                    SKIPPED.inc(skipped)
                    view.skipped += skipped
            viewer.seq = pub.seq
            return pub
        left = end - viewer.loop.time()
        if left <= 0:
            return None
        try:
            await asyncio.wait_for(viewer.event.wait(), left)
        except TimeoutError:
            return None
    return None
