"""Issue 13 items 5 and 6: the decoded-map cache is bounded by bytes; a full disk can be freed by DELETE."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from _svc import running

from planning import OccupancyGrid, plan
from service.settings import Settings
from service.store import DEFAULT_RESERVE_BYTES, MapStore, StoreError

pytestmark = pytest.mark.anyio


def _grid(seed: int, n: int = 120) -> OccupancyGrid:
    occ = np.random.default_rng(seed).random((n, n)) < 0.05
    occ[0, :] = occ[:, 0] = False
    return OccupancyGrid(occ, 0.1)


def test_cache_is_bounded_by_bytes_counting_derived_arrays(tmp_path):
    one = _grid(0)
    plan(one, (0, 0), (119, 0), robot_radius=0.1)
    per_map = one.memory_bytes()  # cells + inflation + distance field + planner arrays
    assert per_map > 10 * one.occupied.nbytes
    budget = int(2.5 * per_map)
    with MapStore(tmp_path / "m.sqlite3", cache_size=16, cache_bytes=budget) as store:
        ids = [store.put(_grid(s))[0].map_id for s in range(6)]
        for mid in ids:
            grid = store.get(mid)
            plan(grid, (0, 0), (119, 0), robot_radius=0.1)  # derived data grows after the fetch
            store.get(mid)
            assert store.cache_bytes() <= budget
        assert store.cached_ids() == ids[-2:]  # least recently used dropped first
        # a dropped map is decoded again, without its derived data
        assert store.get(ids[0]).memory_bytes() == _grid(0).memory_bytes()


def test_a_map_over_the_budget_is_kept_while_in_use(tmp_path):
    with MapStore(tmp_path / "m.sqlite3", cache_bytes=1) as store:
        a, b = (store.put(_grid(s))[0].map_id for s in (1, 2))
        assert store.cached_ids() == [b]
        assert store.get(a) is store.get(a)
        assert store.cached_ids() == [a]


async def test_cache_bytes_setting_reaches_the_store(tmp_path, monkeypatch):
    monkeypatch.setenv("LODESTAR_MAP_CACHE_BYTES", "123456")
    settings = Settings(data_dir=tmp_path, controller=False, access_log=False, api_token=None)
    assert settings.map_cache_bytes == 123456
    async with running(settings) as api:
        assert api.app.state.store._cache_bytes == 123456


# -- item 6: disk full, read-only filesystem ----------------------------------------------------------


@contextlib.contextmanager
def _mount(target: Path, *args: str):
    """``mount ARGS target`` for the block (a tmpfs, a read-only bind); skips where mounting is refused."""
    target.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", *args, str(target)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount here ({done.stderr.strip() or done.returncode}): needs root")
    try:
        yield target
    finally:
        subprocess.run(["umount", "-l", str(target)], capture_output=True)


def _fill(path: Path) -> None:
    """Write zeros into ``path`` until the filesystem is full, to the last block."""
    with open(path, "wb", buffering=0) as f:
        for size in (1 << 16, 1 << 12, 1):
            with contextlib.suppress(OSError):
                while True:
                    f.write(b"\0" * size)


def test_delete_frees_a_full_disk(tmp_path):
    with _mount(tmp_path / "small", "-t", "tmpfs", "-o", "size=3m", "tmpfs") as fs:
        store = MapStore(fs / "data" / "maps.sqlite3", reserve_bytes=256 << 10)
        try:
            ids = []
            with contextlib.suppress(StoreError):
                for seed in range(400):  # random 400 x 400 maps: 20 KB each, packed
                    ids.append(store.put(_grid(seed, 400))[0].map_id)
            assert 10 < len(ids) < 400
            _fill(fs / "filler")  # whatever room is left: the disk is now full to the byte
            assert os.statvfs(fs).f_bavail == 0
            with pytest.raises(StoreError, match="full"):
                store.put(_grid(1000, 400))
            for mid in ids[:5]:
                store.delete(mid)  # the API's DELETE /maps/{id}: works on the full disk
            assert store.count() == len(ids) - 5
            assert os.statvfs(fs).f_bavail > 0  # and gave room back
            store.put(_grid(1000, 400))  # a new map fits again
            store.delete(ids[5])
        finally:
            store.close()
        again = MapStore(fs / "data" / "maps.sqlite3")
        try:
            assert again.count() == len(ids) - 5
            assert again._execute("PRAGMA integrity_check") == [("ok",)]
        finally:
            again.close()


async def test_delete_through_the_api_frees_a_full_disk(tmp_path):
    with _mount(tmp_path / "disk", "-t", "tmpfs", "-o", "size=20m", "tmpfs") as fs:
        settings = Settings(data_dir=fs / "data", controller=False, access_log=False, api_token=None,
                            prepare_maps=False)
        async with running(settings) as api:
            store = api.app.state.store
            assert store.reserve_path.stat().st_size == DEFAULT_RESERVE_BYTES
            ids = []
            with contextlib.suppress(StoreError):
                for seed in range(200):  # 1000 x 1000 random maps: 125 KB each, packed
                    ids.append(store.put(_grid(seed, 1000))[0].map_id)
            _fill(fs / "filler")
            assert os.statvfs(fs).f_bavail == 0
            r = await api.post("/maps", json={"rows": ["." * 1000] * 1000, "origin": [0.0, 0.5]})
            assert r.status_code == 503 and r.json()["error"] == "STORE_ERROR", r.text
            for mid in ids[:3]:
                r = await api.delete(f"/maps/{mid}")
                assert r.status_code == 204, r.text
            r = await api.post("/maps", json={"rows": ["." * 1000] * 1000, "origin": [0.0, 0.5]})
            assert r.status_code == 201, r.text
            assert len((await api.get("/maps")).json()["maps"]) == len(ids) - 2


def test_serve_on_a_read_only_filesystem_exits_with_one_line(tmp_path):
    (tmp_path / "src").mkdir()
    with _mount(tmp_path / "ro", "--bind", "-o", "ro", str(tmp_path / "src")) as ro:
        data = ro / f"new-{uuid.uuid4().hex[:6]}"
        proc = subprocess.run([sys.executable, "-m", "service", "serve", "--no-controller", "--port", "0",
                               "--data-dir", str(data)], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "Read-only file system" in lines[0] and str(data) in lines[0]
