"""``GET /maps/{id}/render.png``: a PNG of the map's aspect ratio, with the plan when asked."""

from __future__ import annotations

import io

import pytest
from _svc import DATA
from PIL import Image

pytestmark = pytest.mark.anyio


async def _den312d(api) -> str:
    data = (DATA / "den312d.map").read_bytes()
    return (await api.post("/maps", files={"file": ("den312d.map", data, "text/plain")})).json()["map_id"]


async def test_render_png_has_the_map_aspect_ratio(api):
    mid = await _den312d(api)  # 65 x 81 cells
    plain = await api.get(f"/maps/{mid}/render.png")
    planned = await api.get(f"/maps/{mid}/render.png", params={"start": "61,72", "goal": "17,21"})
    for r in (plain, planned):
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        img = Image.open(io.BytesIO(r.content))
        assert img.format == "PNG"
        w, h = img.size
        assert abs(w / h - 65 / 81) < 0.02
    assert planned.content != plain.content  # the path is drawn


@pytest.mark.parametrize("params, status, code", [
    ({"start": "61,72"}, 400, "INVALID_REQUEST"),
    ({"start": "0,0", "goal": "17,21"}, 400, "START_OCCUPIED"),
    ({"start": "61,72", "goal": "900,21"}, 400, "GOAL_OUTSIDE_MAP"),
    ({"start": "a,b", "goal": "17,21"}, 400, "INVALID_REQUEST"),
])
async def test_render_errors(api, params, status, code):
    mid = await _den312d(api)
    r = await api.get(f"/maps/{mid}/render.png", params=params)
    assert r.status_code == status and r.json()["error"] == code, r.text


async def test_render_unknown_map(api):
    r = await api.get("/maps/0123456789abcdef01234567/render.png")
    assert r.status_code == 404 and r.json()["error"] == "MAP_NOT_FOUND"
