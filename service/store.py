"""The map store: content-addressed occupancy grids in an embedded SQLite database.

One file, ``maps.sqlite3`` in the data directory, in WAL mode: readers never
wait for a writer, several worker processes share it, and a committed upload
survives a crash or ``kill -9`` (synchronous=NORMAL in WAL mode loses at most
the last transactions on power loss, never on a process crash).

A map's id is the first `ID_HEX` hex characters of `OccupancyGrid.digest`
(sha256 of cells, unknown mask, resolution and origin), so uploading the same
map twice gives the same id and stores it once. Cells are stored bit-packed
(`numpy.packbits`), with the shape, resolution, origin and the unknown mask.

Decoded grids are kept in a bounded LRU; each grid keeps its own derived
data (inflation, distance field, components) in `OccupancyGrid.cached`, so
that work is done once per map and radius while the map stays in memory.
SQLite errors are translated into `StoreError` here, at the border.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planning.astar import prepare as prepare_grid
from planning.errors import InvalidMap, LodestarError, MapNotFound
from planning.grid import OccupancyGrid

log = logging.getLogger("lodestar.store")

__all__ = ["ID_HEX", "RECHECK_S", "MapInfo", "MapStore", "StoreError", "map_id_of"]

#: Hex characters of the sha256 digest kept as map id (96 bits).
ID_HEX = 24

#: A cached grid is checked against the database (deleted by another worker?) at most this often [s].
RECHECK_S = 1.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS maps (
    id          TEXT PRIMARY KEY,
    digest      TEXT NOT NULL,
    width       INTEGER NOT NULL,
    height      INTEGER NOT NULL,
    resolution  REAL NOT NULL,
    origin_x    REAL NOT NULL,
    origin_y    REAL NOT NULL,
    occupied    BLOB NOT NULL,
    unknown     BLOB,
    name        TEXT,
    created_at  REAL NOT NULL
)
"""
_INFO_COLUMNS = "id, width, height, resolution, origin_x, origin_y, unknown IS NOT NULL, name, created_at"


class StoreError(LodestarError):
    """The map database cannot be used (disk full, corrupt file, locked too long)."""

    code = "STORE_ERROR"


def map_id_of(grid: OccupancyGrid) -> str:
    """The content-addressed id of ``grid``: the first `ID_HEX` hex digits of its digest."""
    return grid.digest()[:ID_HEX]


@dataclass(frozen=True)
class MapInfo:
    """What the store knows about one map without decoding it.

    ``origin`` is the world (x, y) [m] of the lower-left corner of cell (0, 0);
    ``resolution`` is in m per cell; ``created_at`` in seconds since the epoch.
    """

    map_id: str
    width: int
    height: int
    resolution: float
    origin: tuple[float, float]
    has_unknown: bool
    name: str | None
    created_at: float

    @classmethod
    def _from_row(cls, row: tuple) -> MapInfo:
        mid, w, h, res, ox, oy, unk, name, created = row
        return cls(mid, int(w), int(h), float(res), (float(ox), float(oy)), bool(unk), name, float(created))


def _pack(mask: np.ndarray) -> bytes:
    return np.packbits(mask, axis=None).tobytes()


def _unpack(blob: bytes, shape: tuple[int, int]) -> np.ndarray:
    bits = np.unpackbits(np.frombuffer(blob, dtype=np.uint8), count=shape[0] * shape[1])
    return bits.reshape(shape).astype(bool)


class MapStore:
    """SQLite-backed, thread-safe store of occupancy grids.

    Parameters
    ----------
    path : path-like
        The database file; its directory is created if missing.
    cache_size : int
        Decoded grids kept in memory (least recently used evicted first).
    on_cache : callable, optional
        Called with ``"hit"`` or ``"miss"`` on every `get` (metrics hook).
    prepare : bool
        When a grid enters the in-memory cache, run `planning.prepare` on it
        (robot radius 0) in one background thread, so later plans on the map
        use its landmarks (several times fewer expansions). Plans stay exact
        and valid while it runs; it only makes them faster once done.

    Notes
    -----
    One connection guarded by a lock serves all threads of a process; SQLite
    work here is short (one row), and the decoded-grid LRU answers repeated
    reads without touching the database.
    """

    def __init__(self, path: str | Path, *, cache_size: int = 16,
                 on_cache: Callable[[str], None] | None = None, prepare: bool = False) -> None:
        self.path = Path(path)
        self._preparer = (ThreadPoolExecutor(1, thread_name_prefix="lodestar-prepare") if prepare else None)
        self._prepared: list[Future] = []
        self._lock = threading.RLock()
        self._grids: OrderedDict[str, OccupancyGrid] = OrderedDict()
        self._checked: dict[str, float] = {}
        self._cache_size = int(cache_size)
        self._on_cache = on_cache
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, check_same_thread=False, timeout=10.0,
                                       isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute(_SCHEMA)
        except (sqlite3.Error, OSError) as exc:
            raise StoreError(f"cannot open the map store {self.path}: {exc}") from exc

    # -- lifetime ----------------------------------------------------------------

    def close(self) -> None:
        """Close the database (idempotent)."""
        preparer, self._preparer = getattr(self, "_preparer", None), None
        if preparer is not None:
            preparer.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            db, self._db = getattr(self, "_db", None), None
            if db is not None:
                db.close()

    def wait_prepared(self, timeout: float | None = None) -> bool:
        """Wait until background preparation of the cached maps is done; False on time-out [s]."""
        with self._lock:
            pending = list(self._prepared)
        return not wait(pending, timeout=timeout).not_done

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _execute(self, sql: str, params: tuple = ()) -> list[tuple]:
        with self._lock:
            if self._db is None:
                raise StoreError("the map store is closed")
            try:
                return self._db.execute(sql, params).fetchall()
            except sqlite3.Error as exc:
                raise StoreError(f"map store {self.path}: {exc}") from exc

    # -- maps --------------------------------------------------------------------

    def put(self, grid: OccupancyGrid, *, name: str | None = None) -> tuple[MapInfo, bool]:
        """Store ``grid`` (idempotent); return its info and whether it was new.

        A map already stored keeps its first name.
        """
        digest = grid.digest()
        mid = digest[:ID_HEX]
        unknown = None if grid.unknown is None else _pack(grid.unknown)
        with self._lock:
            rows = self._execute("SELECT digest FROM maps WHERE id = ?", (mid,))
            if rows and rows[0][0] != digest:  # pragma: no cover - 96-bit collision
                raise StoreError(f"map id {mid} collides with a different stored map")
            created = not rows
            if created:
                self._execute(
                    "INSERT OR IGNORE INTO maps VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (mid, digest, grid.width, grid.height, grid.resolution, grid.origin[0], grid.origin[1],
                     _pack(grid.occupied), unknown, name, time.time()),
                )
            self._remember(mid, grid)
        return self.info(mid), created

    def info(self, map_id: str) -> MapInfo:
        """Metadata of one map; raises `MapNotFound`."""
        rows = self._execute(f"SELECT {_INFO_COLUMNS} FROM maps WHERE id = ?", (map_id,))
        if not rows:
            raise MapNotFound(f"no map with id {map_id!r}")
        return MapInfo._from_row(rows[0])

    def list(self) -> list[MapInfo]:
        """All maps, oldest first."""
        rows = self._execute(f"SELECT {_INFO_COLUMNS} FROM maps ORDER BY created_at, id")
        return [MapInfo._from_row(r) for r in rows]

    def count(self) -> int:
        """Number of stored maps."""
        return int(self._execute("SELECT COUNT(*) FROM maps")[0][0])

    def get(self, map_id: str) -> OccupancyGrid:
        """The grid with id ``map_id`` (from the LRU, else decoded); raises `MapNotFound`.

        The same grid object is returned while it stays cached, so its derived
        data (`OccupancyGrid.cached`) is shared by every request on the map.
        """
        now = time.monotonic()
        with self._lock:
            grid = self._grids.get(map_id)
            if grid is not None:
                self._grids.move_to_end(map_id)
                stale = now - self._checked.get(map_id, 0.0) > RECHECK_S
        if grid is not None and stale:
            # another worker process may have deleted it; looked up at most every RECHECK_S per map,
            # not on every request (the lookup would serialise the planning threads on the lock)
            if not self._execute("SELECT 1 FROM maps WHERE id = ?", (map_id,)):
                with self._lock:
                    self._grids.pop(map_id, None)
                raise MapNotFound(f"no map with id {map_id!r}")
            self._checked[map_id] = now
        if grid is not None:
            if self._on_cache:
                self._on_cache("hit")
            return grid
        if self._on_cache:
            self._on_cache("miss")
        rows = self._execute(
            "SELECT width, height, resolution, origin_x, origin_y, occupied, unknown FROM maps WHERE id = ?",
            (map_id,))
        if not rows:
            raise MapNotFound(f"no map with id {map_id!r}")
        w, h, res, ox, oy, occ, unk = rows[0]
        try:
            grid = OccupancyGrid(_unpack(occ, (h, w)), res, (ox, oy),
                                 None if unk is None else _unpack(unk, (h, w)))
        except (ValueError, InvalidMap) as exc:
            raise StoreError(f"stored map {map_id} is corrupt: {exc}") from exc
        with self._lock:
            # another thread may have decoded it meanwhile: keep one object per map
            grid = self._grids.setdefault(map_id, grid)
            self._remember(map_id, grid)
        return grid

    def delete(self, map_id: str) -> None:
        """Remove a map; raises `MapNotFound` if there is none with that id."""
        with self._lock:
            self._grids.pop(map_id, None)
            self._checked.pop(map_id, None)
            rows = self._execute("DELETE FROM maps WHERE id = ? RETURNING id", (map_id,))
        if not rows:
            raise MapNotFound(f"no map with id {map_id!r}")

    def _remember(self, map_id: str, grid: OccupancyGrid) -> None:
        with self._lock:
            if self._preparer is not None and self._grids.get(map_id) is not grid:
                self._prepared.append(self._preparer.submit(_prepare_quietly, map_id, grid))
                self._prepared = [f for f in self._prepared if not f.done()]
            self._grids[map_id] = grid
            self._grids.move_to_end(map_id)
            self._checked[map_id] = time.monotonic()
            while len(self._grids) > self._cache_size:
                old, _ = self._grids.popitem(last=False)
                self._checked.pop(old, None)


def _prepare_quietly(map_id: str, grid: OccupancyGrid) -> None:
    """Background `planning.prepare`; a failure only costs speed, so it is logged, never raised."""
    try:
        seconds = prepare_grid(grid, 0.0)
        log.info("prepared map %s (%d x %d) in %.2f s", map_id, grid.width, grid.height, seconds)
    except Exception:  # noqa: BLE001 - any failure here must not reach a request
        log.exception("preparing map %s failed; plans on it run unprepared", map_id)
