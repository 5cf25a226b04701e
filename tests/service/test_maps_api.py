"""``/maps``: JSON and multipart uploads, idempotency, listing, deletion, size limits."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
from _svc import DATA, SMALL_MAP, running
from PIL import Image

from planning import grid_from_json, parse_movingai
from service.app import create_app
from service.store import map_id_of

pytestmark = pytest.mark.anyio


async def test_json_upload_is_idempotent(api):
    first = await api.post("/maps", json=SMALL_MAP)
    second = await api.post("/maps", json=SMALL_MAP)
    assert (first.status_code, second.status_code) == (201, 200)
    body = first.json()
    assert body["map_id"] == second.json()["map_id"] == map_id_of(grid_from_json(SMALL_MAP))
    assert (body["width"], body["height"], body["resolution"], body["origin"]) == (4, 3, 0.5, [0.0, 0.0])
    listed = (await api.get("/maps")).json()["maps"]
    assert [m["map_id"] for m in listed] == [body["map_id"]]


async def test_get_with_grid_round_trips(api):
    mid = (await api.post("/maps", json={**SMALL_MAP, "rows": ["..?.", ".@@.", "...."]})).json()["map_id"]
    got = await api.get(f"/maps/{mid}", params={"include_grid": "true"})
    assert got.status_code == 200
    assert got.json()["has_unknown"] is True
    assert got.json()["map"]["rows"] == ["..?.", ".@@.", "...."]
    assert (await api.get(f"/maps/{mid}")).json()["map"] is None


async def test_delete_then_not_found(api):
    mid = (await api.post("/maps", json=SMALL_MAP)).json()["map_id"]
    assert (await api.delete(f"/maps/{mid}")).status_code == 204
    for r in (await api.get(f"/maps/{mid}"), await api.delete(f"/maps/{mid}"),
              await api.post("/plan", json={"map_id": mid, "start": [0, 0], "goal": [3, 2]})):
        assert r.status_code == 404 and r.json()["error"] == "MAP_NOT_FOUND"
        assert mid in r.json()["detail"]


async def test_multipart_movingai_map_plans_match_the_scenario_optimum(api):
    data = (DATA / "den312d.map").read_bytes()
    r = await api.post("/maps", files={"file": ("den312d.map", data, "text/plain")})
    assert r.status_code == 201, r.text
    info = r.json()
    assert (info["width"], info["height"], info["name"]) == (65, 81, "den312d.map")
    assert info["map_id"] == map_id_of(parse_movingai(data.decode()))
    rows = [ln.split("\t") for ln in (DATA / "den312d.map.scen").read_text().splitlines()[1:] if ln.strip()]
    sample = rows[:: max(1, len(rows) // 50)][:50]
    for row in sample:
        sx, sy, gx, gy = (int(v) for v in row[4:8])
        r = await api.post("/plan", json={"map_id": info["map_id"], "start": [sx, sy], "goal": [gx, gy],
                                          "prune": False})
        assert r.status_code == 200, r.text
        assert r.json()["length"] == pytest.approx(float(row[8]), abs=1e-6), row


def _png(occupied_top_down: np.ndarray) -> bytes:
    img = Image.fromarray(np.where(occupied_top_down, 0, 255).astype(np.uint8), mode="L")
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


async def test_multipart_png_is_flipped_and_takes_resolution_and_origin(api):
    top_down = np.zeros((2, 3), bool)
    top_down[0, 0] = True  # top-left pixel = highest row j = 1
    r = await api.post("/maps", files={"file": ("m.png", _png(top_down), "image/png")},
                       data={"resolution": "0.1", "origin": "1, -2", "name": "tiny"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert (body["resolution"], body["origin"], body["name"]) == (0.1, [1.0, -2.0], "tiny")
    grid = (await api.get(f"/maps/{body['map_id']}", params={"include_grid": True})).json()["map"]
    assert grid["rows"] == ["...", "@.."]


async def test_multipart_ros_yaml_with_image(api):
    top_down = np.zeros((4, 5), bool)
    top_down[:, 2] = True
    yaml_text = "image: maps/room.png\nresolution: 0.05\norigin: [-1.0, -0.5, 0.0]\nnegate: 0\n" \
                "occupied_thresh: 0.65\nfree_thresh: 0.25\n"
    r = await api.post("/maps", files={"file": ("room.png", _png(top_down), "image/png")},
                       data={"yaml": yaml_text})
    assert r.status_code == 201, r.text
    assert (r.json()["resolution"], r.json()["origin"], r.json()["width"]) == (0.05, [-1.0, -0.5], 5)
    wrong = await api.post("/maps", files={"file": ("other.png", _png(top_down), "image/png")},
                           data={"yaml": yaml_text})
    assert wrong.status_code == 400 and wrong.json()["error"] == "INVALID_MAP"
    assert "room.png" in wrong.json()["detail"]


async def test_multipart_npy(api):
    buf = io.BytesIO()
    np.save(buf, np.eye(3, dtype=bool))
    r = await api.post("/maps", files={"file": ("eye.npy", buf.getvalue(), "application/octet-stream")})
    assert r.status_code == 201, r.text
    assert (r.json()["width"], r.json()["height"]) == (3, 3)


@pytest.mark.parametrize("kwargs, code, needle", [
    ({"json": {"rows": ["..", "."]}}, "INVALID_MAP", "row 1"),
    ({"json": {"rows": [".x"]}}, "INVALID_MAP", "'x'"),
    ({"json": {"rows": [".."], "colour": "red"}}, "INVALID_MAP", "colour"),
    ({"content": b"{not json", "headers": {"content-type": "application/json"}}, "INVALID_REQUEST", "JSON"),
    ({"files": {"file": ("m.map", b"type octile\nheight 2\nwidth 2\nmap\n..\n", "text/plain")}},
     "INVALID_MAP", "height 2"),
    ({"files": {"file": ("m.png", b"not a png", "image/png")}}, "INVALID_MAP", "m.png"),
    ({"files": {"file": ("m.txt", b"...", "text/plain")}}, "INVALID_MAP", "m.txt"),
    ({"files": {"other": ("m.map", b"", "text/plain")}}, "INVALID_REQUEST", "'file'"),
    ({"files": {"file": ("m.map", (DATA / "den312d.map").read_bytes(), "text/plain")},
      "data": {"resolution": "-1"}}, "INVALID_REQUEST", "resolution"),
    ({"files": {"file": ("m.map", (DATA / "den312d.map").read_bytes(), "text/plain")},
      "data": {"origin": "1"}}, "INVALID_REQUEST", "origin"),
])
async def test_bad_uploads_name_the_problem(api, kwargs, code, needle):
    r = await api.post("/maps", **kwargs)
    assert r.status_code == 400, r.text
    assert r.json()["error"] == code
    assert needle in r.json()["detail"]


async def test_unsupported_content_type_is_415(api):
    r = await api.post("/maps", content=b"rows", headers={"content-type": "text/plain"})
    assert r.status_code == 415 and r.json()["error"] == "INVALID_REQUEST"


async def test_too_many_cells_and_too_large_bodies_are_413(settings):
    small = settings.model_copy(update={"max_cells": 100, "max_body_bytes": 4096})
    async with running(small) as api:
        r = await api.post("/maps", json={"rows": ["." * 20] * 20})
        assert r.status_code == 413 and r.json()["error"] == "MAP_TOO_LARGE" and "100" in r.json()["detail"]
        r = await api.post("/plan", json={"map": {"rows": ["." * 20] * 20}, "start": [0, 0], "goal": [1, 1]})
        assert r.status_code == 413 and r.json()["error"] == "MAP_TOO_LARGE"
        r = await api.post("/maps", files={"file": ("big.map", b"type octile\nheight 11\nwidth 10\nmap\n"
                                            + b"..........\n" * 11, "text/plain")})
        assert r.status_code == 413 and r.json()["error"] == "MAP_TOO_LARGE"
        r = await api.post("/maps", json={"rows": ["." * 5000]})  # declared Content-Length over the limit
        assert r.status_code == 413 and r.json()["error"] == "MAP_TOO_LARGE" and "4096" in r.json()["detail"]

        async def chunks():  # no Content-Length: cut off once past the limit
            for _ in range(10):
                yield b" " * 1000

        r = await api.post("/maps", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413 and r.json()["error"] == "MAP_TOO_LARGE"


async def test_an_unusable_store_is_503(api):
    api.app.state.store.close()
    r = await api.get("/maps")
    assert r.status_code == 503 and r.json()["error"] == "STORE_ERROR" and "closed" in r.json()["detail"]


async def test_a_bug_is_a_500_with_the_error_shape(settings):
    from service.dependencies import get_store

    async def broken_store():
        raise RuntimeError("boom")

    app = create_app(settings)
    app.dependency_overrides[get_store] = broken_store
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://lodestar.test") as client:
            r = await client.get("/maps")
    assert r.status_code == 500
    assert r.json()["error"] == "INTERNAL_ERROR" and "RuntimeError" in r.json()["detail"]
    assert "boom" not in r.json()["detail"]  # internals stay in the log
