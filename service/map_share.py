"""Maps over Zenoh: the service answers ``lodestar/map/{id}``, workers fetch and cache maps by id.

A controller worker on another machine needs no shared disk: when a goal names a map it holds neither
preloaded nor in a local store, it queries ``lodestar/map/{map_id}`` and keeps the answer in memory
(`MapCache`), so it goes on serving robots on that map while the service restarts.

`MapServer` is declared by every controller node that has a map store (``lodestar serve``'s node holds
the service's store; ``lodestar controller --data-dir`` the store of that directory): it answers with the
map's JSON form (``planning.maps.grid_to_json``: resolution [m / cell], origin [m], rows of ``.``/``@``/``?``;
the map id is its content digest, so the answer is the same whoever gives it) and stays silent for maps it
does not hold. Queries are answered on the server's own thread, never on Zenoh's callback thread (a slow
store read would stall the session); encoded answers are cached per map id.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import queue
import re
import threading
from typing import Any

import zenoh

from planning.errors import LodestarError, MapNotFound

__all__ = ["MAP_PREFIX", "MAP_SUB", "MapCache", "MapServer", "fetch_map", "map_key"]

log = logging.getLogger("service.node")

#: ``lodestar/map/{map_id}``: the JSON form of a stored map (addition to the keys of `clients.protocol`).
MAP_PREFIX = "lodestar/map"
MAP_SUB = MAP_PREFIX + "/*"
#: Encoded answers kept by a server, and fetched grids kept by a worker.
_ENCODED_CACHE = 4
_FETCHED_CACHE = 16
_MAP_ID_RE = re.compile(r"[A-Za-z0-9_.:-]{1,128}")  # as the map_id of clients.protocol.Goal


def map_key(map_id: str) -> str:
    """``lodestar/map/{map_id}`` (map ids: 1-128 characters of ``[A-Za-z0-9_.:-]``)."""
    if not isinstance(map_id, str) or _MAP_ID_RE.fullmatch(map_id) is None:
        raise MapNotFound(f"map id {str(map_id)[:80]!r} is not a valid map id")
    return f"{MAP_PREFIX}/{map_id}"


class MapServer:
    """Answer ``lodestar/map/{id}`` from ``store`` (``get(map_id) -> OccupancyGrid``) on a thread."""

    def __init__(self, session: zenoh.Session, store: Any) -> None:
        self.store = store
        self.answered = 0
        self._encoded: collections.OrderedDict[str, bytes] = collections.OrderedDict()
        self._queue: queue.Queue[Any] = queue.Queue(64)
        self._stop = threading.Event()
        self._queryable = session.declare_queryable(MAP_SUB, self._on_query)
        self._thread = threading.Thread(target=self._run, name="lodestar-map-server", daemon=True)
        self._thread.start()

    def _payload(self, map_id: str) -> bytes | None:
        got = self._encoded.get(map_id)
        if got is not None:
            self._encoded.move_to_end(map_id)
            return got
        from planning.maps import grid_to_json

        try:
            grid = self.store.get(map_id)
        except LodestarError:
            return None
        got = json.dumps(grid_to_json(grid), separators=(",", ":")).encode()
        self._encoded[map_id] = got
        while len(self._encoded) > _ENCODED_CACHE:
            self._encoded.popitem(last=False)
        return got

    def _on_query(self, query: Any) -> None:
        """Zenoh's thread: hand the query to the server's thread (a full queue drops it: no answer)."""
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait(query)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                key = str(query.key_expr)
                map_id = key[len(MAP_PREFIX) + 1:]
                payload = self._payload(map_id) if "/" not in map_id else None
                if payload is not None:
                    query.reply(key, payload)
                    self.answered += 1
            except Exception as exc:  # one bad query never ends the thread
                log.warning("answering a map query failed: %r", exc)
            finally:
                with contextlib.suppress(Exception):
                    query.drop()

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(Exception):
            self._queryable.undeclare()
        self._thread.join(2.0)


def fetch_map(session: zenoh.Session, map_id: str, timeout: float = 5.0) -> Any:
    """The grid of ``map_id`` from whoever answers ``lodestar/map/{map_id}``; raises `MapNotFound`."""
    from planning.maps import grid_from_json

    key = map_key(map_id)
    try:
        for reply in session.get(key, timeout=timeout):
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            try:
                return grid_from_json(json.loads(ok.payload.to_bytes()), source=key)
            except (LodestarError, ValueError) as exc:
                log.warning("bad answer on %s: %s", key, exc)
    except MapNotFound:
        raise
    except Exception as exc:
        raise MapNotFound(f"map {map_id!r}: the query on {key} failed: {exc}") from None
    raise MapNotFound(f"map {map_id!r} not found: no store holds it and no one answered on {key} "
                      f"within {timeout:g} s")


class MapCache:
    """Grids fetched over Zenoh, by map id (a bounded LRU; a map id names its content, so never stale)."""

    def __init__(self, size: int = _FETCHED_CACHE) -> None:
        self.size = size
        self._grids: collections.OrderedDict[str, Any] = collections.OrderedDict()
        self._lock = threading.Lock()
        self.fetched = 0

    def get(self, map_id: str) -> Any | None:
        with self._lock:
            g = self._grids.get(map_id)
            if g is not None:
                self._grids.move_to_end(map_id)
            return g

    def fetch(self, session: zenoh.Session, map_id: str, timeout: float = 5.0) -> Any:
        g = self.get(map_id)
        if g is not None:
            return g
        g = fetch_map(session, map_id, timeout)
        with self._lock:
            self._grids[map_id] = g
            self.fetched += 1
            while len(self._grids) > self.size:
                self._grids.popitem(last=False)
        return g
