"""The SQLite map store: content-addressed, idempotent, persistent, bounded cache, thread-safe."""

from __future__ import annotations

import sqlite3
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from planning import OccupancyGrid
from planning.errors import MapNotFound
from service.store import ID_HEX, MapStore, StoreError, map_id_of


def _grid(seed: int = 0, shape=(7, 9), unknown: bool = False) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    occ = rng.random(shape) < 0.3
    unk = (rng.random(shape) < 0.1) & ~occ if unknown else None
    return OccupancyGrid(occ, 0.25, (1.5, -2.0), unk)


def test_put_is_idempotent_and_ids_are_content_addressed(tmp_path):
    with MapStore(tmp_path / "m.sqlite3") as store:
        info, created = store.put(_grid(1), name="a")
        again, created_again = store.put(_grid(1), name="b")
        other, _ = store.put(_grid(2))
        assert created and not created_again
        assert info.map_id == again.map_id == map_id_of(_grid(1)) and len(info.map_id) == ID_HEX
        assert again.name == "a"  # the first name stays
        assert other.map_id != info.map_id
        assert store.count() == 2


def test_same_cells_other_origin_or_resolution_is_another_map(tmp_path):
    occ = np.zeros((3, 3), bool)
    with MapStore(tmp_path / "m.sqlite3") as store:
        variants = [(1, (0, 0)), (0.5, (0, 0)), (1, (1, 0))]
        ids = {store.put(OccupancyGrid(occ, r, o))[0].map_id for r, o in variants}
    assert len(ids) == 3


def test_round_trip_keeps_cells_unknown_resolution_origin(tmp_path):
    g = _grid(3, shape=(13, 5), unknown=True)
    with MapStore(tmp_path / "m.sqlite3") as store:
        mid = store.put(g)[0].map_id
    with MapStore(tmp_path / "m.sqlite3") as store:  # a fresh process sees the same bytes
        back = store.get(mid)
        info = store.info(mid)
    assert np.array_equal(back.occupied, g.occupied) and np.array_equal(back.unknown, g.unknown)
    assert (back.resolution, back.origin) == (0.25, (1.5, -2.0))
    assert (info.width, info.height, info.has_unknown) == (5, 13, True)
    assert back.digest() == g.digest()


def test_database_is_in_wal_mode(tmp_path):
    with MapStore(tmp_path / "m.sqlite3") as store:
        store.put(_grid())
    mode = sqlite3.connect(tmp_path / "m.sqlite3").execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_missing_and_deleted_maps_raise_map_not_found(tmp_path):
    with MapStore(tmp_path / "m.sqlite3") as store:
        mid = store.put(_grid())[0].map_id
        store.delete(mid)
        for call in (store.get, store.info, store.delete):
            with pytest.raises(MapNotFound):
                call(mid)
        assert store.list() == []


def test_cache_is_bounded_and_counts_hits(tmp_path):
    events: list[str] = []
    with MapStore(tmp_path / "m.sqlite3", cache_size=2, on_cache=events.append) as store:
        ids = [store.put(_grid(s))[0].map_id for s in range(3)]  # the first is evicted by the third
        first = store.get(ids[2])
        assert store.get(ids[2]) is first  # one object per map: its derived data is shared
        store.get(ids[0])
    assert events == ["hit", "hit", "miss"]


def test_concurrent_gets_share_one_grid(tmp_path):
    with MapStore(tmp_path / "m.sqlite3", cache_size=1) as store:
        mid = store.put(_grid(5))[0].map_id
        store.put(_grid(6))  # evicts mid: every thread below decodes or waits
        with ThreadPoolExecutor(8) as pool:
            grids = list(pool.map(lambda _: store.get(mid), range(32)))
    assert all(np.array_equal(g.occupied, _grid(5).occupied) for g in grids)


def test_unusable_database_is_a_store_error(tmp_path):
    bad = tmp_path / "not-a-db.sqlite3"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="not-a-db"):
        MapStore(bad)
    store = MapStore(tmp_path / "m.sqlite3")
    store.close()
    with pytest.raises(StoreError, match="closed"):
        store.count()


def test_a_delete_by_another_process_is_seen_through_the_cache(tmp_path, monkeypatch):
    import service.store

    monkeypatch.setattr(service.store, "RECHECK_S", 0.0)  # check on every hit
    with MapStore(tmp_path / "m.sqlite3") as a, MapStore(tmp_path / "m.sqlite3") as b:
        mid = a.put(_grid(7))[0].map_id
        b.get(mid)  # cached in b
        a.delete(mid)
        with pytest.raises(MapNotFound):
            b.get(mid)


def test_prepared_store_plans_the_same_path_with_fewer_expansions(tmp_path):
    """A store that prepares its maps (landmarks, in the background) keeps plans exact and cheaper."""
    from planning import load_map, plan
    from planning.movingai import load_scenarios

    data = Path(__file__).parents[1] / "data" / "movingai"
    scen = max(load_scenarios(data / "den312d.map.scen"), key=lambda s: s.optimal)
    cold = plan(load_map(data / "den312d.map"), scen.start, scen.goal)
    with MapStore(tmp_path / "maps.sqlite3", prepare=True) as store:
        info, _ = store.put(load_map(data / "den312d.map"))
        assert store.wait_prepared(timeout=60)
        warm = plan(store.get(info.map_id), scen.start, scen.goal)
    assert abs(warm.length - scen.optimal) < 1e-6 and abs(cold.length - scen.optimal) < 1e-6
    assert warm.expansions < cold.expansions
