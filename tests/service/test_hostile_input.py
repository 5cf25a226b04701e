"""Hostile input (issue 13, items 1-4): every shape answers a 4xx JSON error within 1 s, body <= 4 KiB.

Huge numbers (400-digit floats and ints, 5000-digit ints), deep nesting (JSON
100 000 deep, YAML 5000 deep), YAML alias bombs, wrong image formats behind
right names, and wrong types, sent to every endpoint that reads them, as a
careless or adversarial client would. The app is the real one, over httpx's
ASGI transport.
"""

from __future__ import annotations

import io
import json
import time

import pytest
from _svc import SMALL_MAP
from PIL import Image

pytestmark = pytest.mark.anyio

BIG_INT = "1" + "0" * 400  # a float() of it overflows
BIG_FLOAT = "1" + "0" * 400 + ".5"
HUGE_INT = "7" * 5000  # past Python's int-from-string limit (4300 digits)
DEEP_JSON = "[" * 100_000 + "]" * 100_000
MAX_BODY = 4096
#: CPU seconds (this process, all threads: the app runs in it over ASGITransport) for one answer. CPU
#: time, not wall time: a quadratic parse burns it however busy the machine, while a loaded machine
#: (load 14 measured: 1.67 s of wall for 0.3 s of work) only stretches the wall clock.
BUDGET_S = 1.0


def _yaml(**fields: str) -> str:
    meta = {"image": "m.pgm", "resolution": "0.05", "origin": "[0.0, 0.0, 0.0]", "negate": "0",
            "occupied_thresh": "0.65", "free_thresh": "0.196", **fields}
    return "".join(f"{k}: {v}\n" for k, v in meta.items())


def _alias_bomb(levels: int = 7) -> str:
    lines = ["l0: &l0 [x,x,x,x,x,x,x,x,x,x]"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [" + ",".join([f"*l{k - 1}"] * 10) + "]")
    return "\n".join(lines) + f"\n{_yaml(image=f'*l{levels - 1}')}"


def _image(fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    Image.new("L", (8, 8), 255).save(buf, fmt, **kw)
    return buf.getvalue()


_PGM = b"P5\n2 2\n255\n" + bytes([255, 0, 255, 255])
_EPS = b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 8 8\nshowpage\n"


def _json(body: str) -> dict:
    return {"content": body.encode(), "headers": {"content-type": "application/json"}}


def _plan(**fields: str) -> dict:
    base = {"map": json.dumps(SMALL_MAP), "start": "[0, 0]", "goal": "[3, 2]", **fields}
    return _json("{" + ",".join(f'"{k}": {v}' for k, v in base.items()) + "}")


def _map_json(resolution: str = "0.5", origin: str = "[0, 0]", rows: str = '["....", "...."]') -> str:
    return f'{{"resolution": {resolution}, "origin": {origin}, "rows": {rows}}}'


def _upload(name: str, data: bytes, **form: str) -> dict:
    return {"files": {"file": (name, data, "application/octet-stream")}, "data": form}


def _ros(yaml_text: str, image: bytes = _PGM, name: str = "m.pgm") -> dict:
    return {"files": {"file": (name, image, "image/x-portable-graymap"),
                      "yaml": ("m.yaml", yaml_text.encode(), "application/x-yaml")}}


# (name, method, path, request kwargs, expected code, a word the detail must hold)
CASES = [
    # 1. huge numbers and deep nesting: JSON map bodies
    ("json-map resolution 400 digits", "post", "/maps", _json(_map_json(resolution=BIG_INT)), "INVALID_MAP",
     "resolution"),
    ("json-map resolution 400-digit float", "post", "/maps", _json(_map_json(resolution=BIG_FLOAT)),
     "INVALID_MAP", "resolution"),
    ("json-map origin 400 digits", "post", "/maps", _json(_map_json(origin=f"[{BIG_INT}, 0]")),
     "INVALID_MAP", "origin"),
    ("json-map resolution 5000 digits", "post", "/maps", _json(_map_json(resolution=HUGE_INT)),
     "INVALID_REQUEST", "digits"),
    ("json-map NaN", "post", "/maps", _json(_map_json(resolution="NaN")), "INVALID_REQUEST", "NaN"),
    ("json body nested 100000 deep", "post", "/maps", _json(DEEP_JSON), "INVALID_REQUEST", "nested"),
    ("json-map rows nested 100000 deep", "post", "/maps", _json(_map_json(rows=DEEP_JSON)),
     "INVALID_REQUEST", "nested"),
    # ... the same as uploaded .json files
    (".json resolution 400 digits", "post", "/maps",
     _upload("m.json", _map_json(resolution=BIG_INT).encode()), "INVALID_MAP", "resolution"),
    (".json origin 400-digit float", "post", "/maps",
     _upload("m.json", _map_json(origin=f"[0, {BIG_FLOAT}]").encode()), "INVALID_MAP", "origin"),
    (".json 5000 digits", "post", "/maps", _upload("m.json", _map_json(resolution=HUGE_INT).encode()),
     "INVALID_MAP", "digits"),
    (".json nested 100000 deep", "post", "/maps", _upload("m.json", DEEP_JSON.encode()), "INVALID_MAP",
     "nested"),
    # ... multipart form overrides
    ("form resolution 400 digits", "post", "/maps", _upload("m.pgm", _PGM, resolution=BIG_INT),
     "INVALID_REQUEST", "resolution"),
    ("form origin 5000 digits", "post", "/maps", _upload("m.pgm", _PGM, origin=f"{HUGE_INT},0"),
     "INVALID_REQUEST", "origin"),
    # ... ROS YAML
    ("yaml resolution 400 digits", "post", "/maps", _ros(_yaml(resolution=BIG_INT)), "INVALID_MAP",
     "resolution"),
    ("yaml origin 400 digits", "post", "/maps", _ros(_yaml(origin=f"[{BIG_INT}, 0.0, 0.0]")), "INVALID_MAP",
     "origin"),
    ("yaml origin 400-digit float", "post", "/maps", _ros(_yaml(origin=f"[0.0, {BIG_FLOAT}, 0.0]")),
     "INVALID_MAP", "origin"),
    ("yaml resolution 5000 digits", "post", "/maps", _ros(_yaml(resolution=HUGE_INT)), "INVALID_MAP",
     "resolution"),
    ("yaml image nested 5000 deep", "post", "/maps", _ros(_yaml(image="[" * 5000 + "]" * 5000)),
     "INVALID_MAP", "nested"),
    ("yaml block nesting 250 deep", "post", "/maps",
     _ros(_yaml() + "deep:\n" + "".join(" " * (k + 1) + f"k{k}:\n" for k in range(250))),
     "INVALID_MAP", "nested"),
    ("yaml of 12 MB", "post", "/maps",
     _ros(_yaml() + "deep:\n" + "".join(" " * (k + 1) + f"k{k}:\n" for k in range(5000))),
     "INVALID_MAP", "limit"),
    # 2. alias expansion
    ("yaml alias bomb", "post", "/maps", _ros(_alias_bomb()), "INVALID_MAP", "alias"),
    ("yaml one anchor", "post", "/maps", _ros("r: &r 0.05\n" + _yaml(resolution="*r")), "INVALID_MAP",
     "alias"),
    ("yaml huge image value", "post", "/maps", _ros(_yaml(image="[" + ",".join(["xxxxxxxx"] * 5000) + "]")),
     "INVALID_MAP", "image"),
    # 3. wrong formats behind right names
    ("tiff named .png", "post", "/maps", _upload("m.png", _image("TIFF")), "INVALID_MAP", "TIFF"),
    ("eps named .png", "post", "/maps", _upload("m.png", _EPS), "INVALID_MAP", "EPS"),
    ("jpeg named .pgm", "post", "/maps", _upload("m.pgm", _image("JPEG")), "INVALID_MAP", "JPEG"),
    ("gif named .png", "post", "/maps", _upload("m.png", _image("GIF")), "INVALID_MAP", "GIF"),
    ("bmp named .png", "post", "/maps", _upload("m.png", _image("BMP")), "INVALID_MAP", "BMP"),
    ("text named .png", "post", "/maps", _upload("m.png", b"hello, not an image" * 100), "INVALID_MAP",
     "PNG"),
    ("tiff behind a yaml", "post", "/maps", _ros(_yaml(image="m.png"), _image("TIFF"), "m.png"),
     "INVALID_MAP", "TIFF"),
    ("eps behind a yaml .pgm", "post", "/maps", _ros(_yaml(), _EPS), "INVALID_MAP", "EPS"),
    # 4. wrong types
    ("robot_radius true", "post", "/plan", _plan(robot_radius="true"), "INVALID_REQUEST", "robot_radius"),
    ("start strings", "post", "/plan", _plan(start='["0", "0"]'), "INVALID_REQUEST", "start"),
    ("prune yes", "post", "/plan", _plan(prune='"yes"'), "INVALID_REQUEST", "prune"),
    ("allow_unknown 1", "post", "/plan", _plan(allow_unknown="1"), "INVALID_REQUEST", "allow_unknown"),
    ("timeout_ms string", "post", "/plan", _plan(timeout_ms='"100"'), "INVALID_REQUEST", "timeout_ms"),
    ("map_id number", "post", "/plan", _json('{"map_id": 12, "start": [0, 0], "goal": [1, 1]}'),
     "INVALID_REQUEST", "map_id"),
    ("inline resolution string", "post", "/plan",
     _plan(map=_map_json(resolution='"0.5"', rows='["....", ".@@.", "...."]')), "INVALID_REQUEST",
     "resolution"),
    ("map rows number", "post", "/maps", _json(_map_json(rows="[1234]")), "INVALID_MAP", "rows"),
    ("json-map resolution true", "post", "/maps", _json(_map_json(resolution="true")), "INVALID_MAP",
     "resolution"),
    ("prune path strings", "post", "/prune",
     _json(json.dumps({"map": SMALL_MAP, "path": [["0", "0"], ["1", "0"]]})), "INVALID_REQUEST", "path"),
    ("validate robot_radius true", "post", "/paths/validate",
     _json(json.dumps({"map": SMALL_MAP, "path": [[0, 0]], "robot_radius": True})), "INVALID_REQUEST",
     "robot_radius"),
    # 1 again, on the planning routes
    ("plan robot_radius 400 digits", "post", "/plan", _plan(robot_radius=BIG_INT), "INVALID_REQUEST",
     "robot_radius"),
    ("plan start 400-digit float", "post", "/plan", _plan(start=f"[{BIG_FLOAT}, 0]"), "INVALID_REQUEST",
     "start"),
    ("plan start 5000 digits", "post", "/plan", _plan(start=f"[{HUGE_INT}, 0]"), "INVALID_REQUEST",
     "digits"),
    ("plan nested 100000 deep", "post", "/plan", _json(DEEP_JSON), "INVALID_REQUEST", "nested"),
    ("plan start nested 100000 deep", "post", "/plan", _plan(start=DEEP_JSON), "INVALID_REQUEST", "nested"),
    ("prune nested 100000 deep", "post", "/prune", _json(DEEP_JSON), "INVALID_REQUEST", "nested"),
    ("validate 5000 digits", "post", "/paths/validate",
     _json('{"map_id": "ab", "path": [[' + HUGE_INT + ", 0]]}"), "INVALID_REQUEST", "digits"),
    ("plan unknown key of 1 MB", "post", "/plan", _plan(**{"k" * 1_000_000: "1"}), "INVALID_REQUEST",
     "Extra inputs"),
    ("render radius 400 digits", "get", "/maps/abc/render.png", {"params": {"robot_radius": BIG_INT}},
     "INVALID_REQUEST", "robot_radius"),
    ("render start 5000 digits", "get", "/maps/abc/render.png",
     {"params": {"start": f"{HUGE_INT},0", "goal": "0,0"}}, "INVALID_REQUEST", "start"),
]


@pytest.mark.parametrize("name, method, path, kwargs, code, needle", CASES, ids=[c[0] for c in CASES])
async def test_hostile_input_answers_a_small_4xx_json_error_fast(api, name, method, path, kwargs, code,
                                                                 needle):
    t0 = time.process_time()
    r = await api.request(method.upper(), path, **kwargs)
    elapsed = time.process_time() - t0
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:500])
    assert r.headers["content-type"] == "application/json"
    assert len(r.content) <= MAX_BODY, len(r.content)
    body = r.json()
    assert set(body) == {"error", "detail"} and body["error"] == code, body
    assert needle.lower() in body["detail"].lower(), body
    assert elapsed < BUDGET_S, f"{name}: {elapsed:.2f} CPU s"


async def test_the_service_still_works_after_the_barrage(api):
    for _, method, path, kwargs, _, _ in CASES[:12]:
        await api.request(method.upper(), path, **kwargs)
    r = await api.post("/maps", json=SMALL_MAP)
    assert r.status_code == 201
    r = await api.post("/plan", json={"map_id": r.json()["map_id"], "start": [0, 0], "goal": [3, 2]})
    assert r.status_code == 200 and r.json()["length"] > 0


@pytest.mark.parametrize("detail", ["x" * 100_000, "\x00" * 100_000, "é" * 100_000, "\U0001f916" * 5000])
def test_error_bodies_are_bounded_whatever_the_detail(detail):
    from service.errors import MAX_ERROR_BYTES, error_body

    body = error_body("INVALID_MAP", detail)
    assert len(body) <= MAX_ERROR_BYTES
    parsed = json.loads(body)
    assert parsed["error"] == "INVALID_MAP" and parsed["detail"].endswith("more characters)")


def test_shown_bounds_any_value():
    from planning.errors import shown

    t0 = time.process_time()
    nested: list = []
    for _ in range(500):
        nested = [nested, "y" * 1000]
    values = (10 ** 4000, "x" * 10 ** 6, [[[[list(range(10 ** 5))]]]], {str(k): k for k in range(10 ** 5)},
              nested, b"\xff" * 10 ** 6)
    for value in values:
        assert len(shown(value)) <= 200
    assert shown(10 ** 4000) == "<an integer of 4001 digits>"
    assert time.process_time() - t0 < BUDGET_S
