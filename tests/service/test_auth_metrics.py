"""The optional API token, /healthz, /metrics, and the per-request log line."""

from __future__ import annotations

import json
import logging

import pytest
from _svc import SMALL_MAP, running
from pydantic import SecretStr

pytestmark = pytest.mark.anyio

TOKEN = "s3cret-token"


@pytest.fixture
async def guarded(settings):
    async with running(settings.model_copy(update={"api_token": SecretStr(TOKEN)})) as client:
        yield client


@pytest.mark.parametrize("method, path, body", [
    ("POST", "/maps", SMALL_MAP),
    ("GET", "/maps", None),
    ("GET", "/maps/0123456789abcdef01234567", None),
    ("DELETE", "/maps/0123456789abcdef01234567", None),
    ("POST", "/plan", {"map": SMALL_MAP, "start": [0, 0], "goal": [3, 2]}),
    ("POST", "/prune", {"map": SMALL_MAP, "path": [[0, 0], [3, 0]]}),
    ("POST", "/paths/validate", {"map": SMALL_MAP, "path": [[0, 0], [3, 0]]}),
    ("GET", "/maps/0123456789abcdef01234567/render.png", None),
])
@pytest.mark.parametrize("header", [None, "Bearer wrong", f"Basic {TOKEN}", f"Bearer {TOKEN}x", "Bearer"])
async def test_protected_endpoints_need_the_token(guarded, method, path, body, header):
    headers = {} if header is None else {"Authorization": header}
    r = await guarded.request(method, path, json=body, headers=headers)
    assert r.status_code == 401, r.text
    assert r.json()["error"] == "UNAUTHORIZED" and r.headers["www-authenticate"] == "Bearer"
    assert TOKEN not in r.text


async def test_right_token_passes_and_health_metrics_stay_open(guarded, caplog):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with caplog.at_level(logging.DEBUG):
        r = await guarded.post("/plan", json={"map": SMALL_MAP, "start": [0, 0], "goal": [3, 2]},
                               headers=auth)
    assert r.status_code == 200
    assert TOKEN not in caplog.text
    assert (await guarded.get("/healthz")).status_code == 200
    assert (await guarded.get("/metrics")).status_code == 200
    assert (await guarded.get("/openapi.json")).status_code == 200


async def test_healthz(api):
    body = (await api.get("/healthz")).json()
    assert body["status"] == "ok" and body["controller"] is False and body["uptime_s"] >= 0


async def test_metrics_count_requests_plans_and_cache(api):
    mid = (await api.post("/maps", json=SMALL_MAP)).json()["map_id"]
    for _ in range(3):
        r = await api.post("/plan", json={"map_id": mid, "start": [0, 0], "goal": [3, 2]})
        assert r.status_code == 200
    await api.post("/plan", json={"map_id": mid, "start": [1, 1], "goal": [3, 2]})
    text = (await api.get("/metrics")).text
    lines = {ln.split(" ")[0]: float(ln.split(" ")[1]) for ln in text.splitlines() if ln and ln[0] != "#"}
    assert lines['lodestar_http_requests_total{endpoint="/plan",method="POST",status="200"}'] >= 3
    assert lines['lodestar_http_requests_total{endpoint="/plan",method="POST",status="400"}'] >= 1
    assert lines['lodestar_plans_total{status="START_OCCUPIED"}'] >= 1
    assert lines['lodestar_map_cache_total{result="hit"}'] >= 4
    assert lines["lodestar_maps_stored"] == 1
    assert lines['lodestar_http_request_duration_seconds_count{endpoint="/plan"}'] >= 4
    assert lines["lodestar_planning_time_seconds_count"] >= 4
    assert lines["lodestar_plan_expansions_count"] >= 3


async def test_one_json_log_line_per_request(settings, caplog):
    small = settings.model_copy(update={"access_log": True, "max_body_bytes": 2048})
    async with running(small) as api:
        with caplog.at_level(logging.INFO, logger="lodestar.access"):
            await api.post("/plan", json={"map": SMALL_MAP, "start": [1, 1], "goal": [3, 2]})
            await api.post("/maps", json={"rows": ["." * 4000]})
    records = [json.loads(r.getMessage()) for r in caplog.records if r.name == "lodestar.access"]
    assert len(records) == 2
    refused = records[1]  # refused before routing: no endpoint
    assert (refused["status"], refused["error"], refused["endpoint"]) == (413, "MAP_TOO_LARGE", "unmatched")
    rec = records[0]
    assert (rec["method"], rec["endpoint"], rec["status"]) == ("POST", "/plan", 400)
    assert rec["error"] == "START_OCCUPIED"
    assert rec["ms"] > 0


async def test_openapi_documents_the_token_only_when_there_is_one(guarded, api):
    with_token = (await guarded.get("/openapi.json")).json()
    assert "HTTPBearer" in with_token["components"]["securitySchemes"]
    assert with_token["paths"]["/plan"]["post"]["security"] == [{"HTTPBearer": []}]
    assert "401" in with_token["paths"]["/plan"]["post"]["responses"]
    without = (await api.get("/openapi.json")).json()
    assert "securitySchemes" not in without.get("components", {})
    assert "security" not in without["paths"]["/plan"]["post"]
    assert "401" not in without["paths"]["/plan"]["post"]["responses"]
    assert "security" not in with_token["paths"]["/healthz"]["get"]
