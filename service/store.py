"""The map store: content-addressed occupancy grids in an embedded SQLite database.

One file, ``maps.sqlite3`` in the data directory, in WAL mode: readers never
wait for a writer, several worker processes share it, and a committed upload
survives a crash or ``kill -9`` (synchronous=NORMAL in WAL mode loses at most
the last transactions on power loss, never on a process crash).

A map's id is the first `ID_HEX` hex characters of `OccupancyGrid.digest`
(sha256 of cells, unknown mask, resolution and origin), so uploading the same
map twice gives the same id and stores it once. Cells are stored bit-packed
(`numpy.packbits`), with the shape, resolution, origin and the unknown mask.

Decoded grids are kept in an LRU bounded both by count (``cache_size``) and
by bytes (``cache_bytes``); each grid keeps its own derived data (inflation,
distance field, components, A* landmarks) in `OccupancyGrid.cached`, so that
work is done once per map and radius while the map stays in memory. The bytes
counted are `OccupancyGrid.memory_bytes`: the cells and every derived array.
They are counted again each time a map is fetched (derived data grows while a
map is used), and least recently used maps are dropped until the cache fits;
the map being fetched is never dropped, so one map larger than the budget is
held while it is in use.
SQLite errors are translated into `StoreError` here, at the border.

A full disk can be freed through the store: a delete on a full disk fails in
SQLite (the WAL needs room for the changed pages), so the store keeps a
reserve file (``maps.sqlite3.reserve``, `DEFAULT_RESERVE_BYTES`) beside the
database. When a delete meets SQLITE_FULL the reserve is removed and the
delete retried; the WAL is then checkpointed and truncated and, in databases
created with ``auto_vacuum=INCREMENTAL`` (every new one), the freed pages are
given back to the filesystem (``PRAGMA incremental_vacuum``). The reserve is
written again once there is room for it twice over. Deletes use
``secure_delete=FAST``: freed pages are not overwritten with zeros (which
would need as much WAL room as the map itself).
"""

from __future__ import annotations

import contextlib
import logging
import os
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

__all__ = ["DEFAULT_CACHE_BYTES", "ID_HEX", "RECHECK_S", "MapInfo", "MapStore", "StoreError", "map_id_of"]

#: Default bound on the decoded-map cache [bytes] (1 GiB).
DEFAULT_CACHE_BYTES = 1 << 30
#: Default size of the reserve file that lets a delete run on a full disk [bytes]: twice the
#: packed cells and unknown mask of the largest default map (16 M cells), plus room for the WAL.
DEFAULT_RESERVE_BYTES = 8 << 20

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
    cache_bytes : int
        Bound on the bytes those grids hold with their derived arrays
        (`OccupancyGrid.memory_bytes`); the grid being fetched is always kept.
    on_cache : callable, optional
        Called with ``"hit"`` or ``"miss"`` on every `get` (metrics hook).
    reserve_bytes : int
        Size of the reserve file kept beside the database so that a delete
        can run on a full disk (0: none).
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

    def __init__(self, path: str | Path, *, cache_size: int = 16, cache_bytes: int = DEFAULT_CACHE_BYTES,
                 on_cache: Callable[[str], None] | None = None, prepare: bool = False,
                 reserve_bytes: int = DEFAULT_RESERVE_BYTES) -> None:
        self.path = Path(path)
        self.reserve_path = self.path.with_name(self.path.name + ".reserve")
        self._reserve_bytes = int(reserve_bytes)
        self._preparer = (ThreadPoolExecutor(1, thread_name_prefix="lodestar-prepare") if prepare else None)
        self._prepared: list[Future] = []
        self._lock = threading.RLock()
        self._grids: OrderedDict[str, OccupancyGrid] = OrderedDict()
        self._checked: dict[str, float] = {}
        self._cache_size = int(cache_size)
        self._cache_bytes = int(cache_bytes)
        self._sizes: dict[str, int] = {}  # memory_bytes of each cached grid, measured when last fetched
        self._on_cache = on_cache
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, check_same_thread=False, timeout=10.0,
                                       isolation_level=None)
            # auto_vacuum takes effect only on a new database (before its first table)
            self._db.execute("PRAGMA auto_vacuum=INCREMENTAL")
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA secure_delete=FAST")
            # a WAL reset after a checkpoint keeps at most this much of its file, to be overwritten
            self._db.execute(f"PRAGMA journal_size_limit={max(0, int(reserve_bytes))}")
            self._db.execute(_SCHEMA)
        except (sqlite3.Error, OSError) as exc:
            detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise StoreError(f"cannot open the map store {self.path}: {detail}") from exc
        self._restore_reserve()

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
                # copy the new pages into the database now, so the WAL never holds much that a
                # checkpoint on a full disk would have to grow the database file for
                self._checkpoint("PASSIVE")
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
            with self._lock:
                self._trim(keep=map_id)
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
        """Remove a map, on a full disk too; raises `MapNotFound` if there is none with that id.

        On SQLITE_FULL the reserve file is given up and the delete retried;
        the space is then handed back (see the module notes).
        """
        sql = "DELETE FROM maps WHERE id = ? RETURNING id"
        with self._lock:
            self._grids.pop(map_id, None)
            self._checked.pop(map_id, None)
            try:
                rows = self._execute(sql, (map_id,))
            except StoreError as exc:
                if not _is_full(exc) or not self._release_reserve():
                    raise
                log.warning("map store %s: disk full; used the reserve to delete map %s", self.path, map_id)
                rows = self._execute(sql, (map_id,))
            if rows:
                self._give_back_space()
                self._restore_reserve()
        if not rows:
            raise MapNotFound(f"no map with id {map_id!r}")

    # -- disk space ----------------------------------------------------------------

    def _release_reserve(self) -> bool:
        try:
            self.reserve_path.unlink()
        except FileNotFoundError:
            return False
        except OSError as exc:
            log.warning("map store: cannot remove the reserve %s: %s", self.reserve_path, exc)
            return False
        return True

    def _checkpoint(self, mode: str) -> None:
        try:
            self._execute(f"PRAGMA wal_checkpoint({mode})")
        except StoreError as exc:
            log.warning("map store %s: checkpoint failed: %s", self.path, exc)

    def _give_back_space(self) -> None:
        """Return freed pages to the filesystem and truncate the WAL (best effort)."""
        try:  # executescript steps the pragma to its end (execute() frees one page per step)
            with self._lock:
                if self._db is not None:
                    self._db.executescript("PRAGMA incremental_vacuum;")
        except sqlite3.Error as exc:
            log.warning("map store %s: incremental vacuum failed: %s", self.path, exc)
        self._checkpoint("TRUNCATE")

    def _restore_reserve(self) -> None:
        """Write the reserve file when it is missing and there is room for it twice over (best effort)."""
        if self._reserve_bytes <= 0 or self.reserve_path.exists():
            return
        try:
            st = os.statvfs(self.reserve_path.parent)
            if st.f_bavail * st.f_frsize < 2 * self._reserve_bytes:
                return
            tmp = self.reserve_path.with_name(self.reserve_path.name + ".tmp")
            with open(tmp, "wb") as f:
                f.write(b"\0" * self._reserve_bytes)  # written, not sparse: the blocks are really held
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.reserve_path)
        except OSError as exc:  # read-only or full: the store works without it
            log.warning("map store: no reserve file %s (%s)", self.reserve_path, exc.strerror or exc)
            with contextlib.suppress(OSError):
                self.reserve_path.with_name(self.reserve_path.name + ".tmp").unlink()

    def _remember(self, map_id: str, grid: OccupancyGrid) -> None:
        with self._lock:
            if self._preparer is not None and self._grids.get(map_id) is not grid:
                self._prepared.append(self._preparer.submit(_prepare_quietly, map_id, grid))
                self._prepared = [f for f in self._prepared if not f.done()]
            self._grids[map_id] = grid
            self._grids.move_to_end(map_id)
            self._checked[map_id] = time.monotonic()
            self._trim(keep=map_id)

    def cache_bytes(self) -> int:
        """Bytes held by the cached grids and their derived arrays."""
        with self._lock:
            grids = list(self._grids.values())
        return sum(g.memory_bytes() for g in grids)

    def cached_ids(self) -> list[str]:
        """Ids of the grids held decoded, least recently used first."""
        with self._lock:
            return list(self._grids)

    def _trim(self, keep: str) -> None:
        """Drop least recently used grids (never ``keep``) until count and bytes are within bounds.

        Only ``keep`` is measured again (its derived data may have grown since); the others count with
        their size when they were last fetched, so a fetch costs one grid's measure, not the cache's.
        """
        self._sizes[keep] = self._grids[keep].memory_bytes()
        for gone in self._sizes.keys() - self._grids.keys():
            del self._sizes[gone]
        while len(self._grids) > 1:
            if len(self._grids) <= self._cache_size and sum(self._sizes.values()) <= self._cache_bytes:
                return
            old = next(k for k in self._grids if k != keep)
            del self._grids[old]
            self._checked.pop(old, None)
            log.debug("map cache: dropped %s (%d bytes)", old, self._sizes.pop(old, 0))


def _is_full(exc: StoreError) -> bool:
    cause = exc.__cause__
    return isinstance(cause, sqlite3.Error) and (
        getattr(cause, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL or "full" in str(cause))


def _prepare_quietly(map_id: str, grid: OccupancyGrid) -> None:
    """Background `planning.prepare`; a failure only costs speed, so it is logged, never raised."""
    try:
        seconds = prepare_grid(grid, 0.0)
        log.info("prepared map %s (%d x %d) in %.2f s", map_id, grid.width, grid.height, seconds)
    except Exception:  # noqa: BLE001 - any failure here must not reach a request
        log.exception("preparing map %s failed; plans on it run unprepared", map_id)
