"""A real `lodestar serve` process: HTTP over TCP, the token from the environment, kill -9 and restart."""

from __future__ import annotations

import httpx
from _svc import DATA


def test_serve_persists_maps_across_kill_9_and_restart(serve, tmp_path):
    token = "process-token-123"
    env = {"LODESTAR_API_TOKEN": token, "LODESTAR_MAX_CELLS": "1000000"}
    server = serve(data_dir=tmp_path / "d", env=env)
    auth = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=server.url, timeout=30, headers=auth) as c:
        data = (DATA / "den312d.map").read_bytes()
        up = c.post("/maps", files={"file": ("den312d.map", data, "text/plain")})
        assert up.status_code == 201, up.text
        mid = up.json()["map_id"]
        first = c.post("/plan", json={"map_id": mid, "start": [61, 72], "goal": [60, 72]}).json()
        assert first["length"] == 1.0
        anonymous = httpx.post(server.url + "/plan", json={"map_id": mid, "start": [0, 0], "goal": [1, 1]})
        assert anonymous.status_code == 401
    server.kill9()
    out = server.output()
    assert "max_cells=1000000" in out and "token=set" in out and token not in out

    again = serve(data_dir=tmp_path / "d", env=env)
    with httpx.Client(base_url=again.url, timeout=30, headers=auth) as c:
        assert [m["map_id"] for m in c.get("/maps").json()["maps"]] == [mid]
        assert c.get(f"/maps/{mid}").json()["name"] == "den312d.map"
        planned = c.post("/plan", json={"map_id": mid, "start": [61, 72], "goal": [60, 72]}).json()
        assert planned["path"] == first["path"]
        assert c.post("/maps", files={"file": ("den312d.map", data, "text/plain")}).status_code == 200
