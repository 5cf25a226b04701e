"""The one schema of scenario and fleet task files: published form, key-path errors, bundled files."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from planning.errors import InvalidRequest
from planning.scenario import load_scenario
from planning.scenario_schema import DOC_MARKERS, ScenarioFile, TaskFile, decode, json_schema, schema_block

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "scenario-format.md"


@pytest.mark.parametrize("kind", [ScenarioFile, TaskFile], ids=lambda k: k.__name__)
def test_the_published_schema_is_the_code_s(kind):
    text = DOC.read_text()
    assert schema_block(kind) in text, f"docs/scenario-format.md: regenerate the {kind.__name__} block"
    start = text.index(DOC_MARKERS[kind])
    body = text[start:].split("```json\n", 1)[1].split("\n```", 1)[0]
    assert json.loads(body) == json.loads(json.dumps(json_schema(kind)))  # tuples are lists in JSON


BASE = {"name": "s", "map": {"width": 10, "height": 4, "resolution": 0.5},
        "robots": [{"id": "r1", "start": [1, 2], "goal": [9, 2]},
                   {"id": "r2", "start": [1, 1], "goal": [9, 1]},
                   {"id": "r3", "start": [1, 3], "goal": [9, 3]}]}


def _with(path: str, value):
    doc = json.loads(json.dumps(BASE))
    node = doc
    keys = [int(k) if k.isdigit() else k for k in re.findall(r"[^.\[\]]+", path)]
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return doc


@pytest.mark.parametrize(("path", "value", "message"), [
    ("robots[2].goal", [1, 2, 3], "robots[2].goal: must be [x, y] (two finite numbers), got [1, 2, 3]"),
    ("robots[2].goal", "there", 'robots[2].goal: must be [x, y] (two finite numbers), got "there"'),
    ("robots[1].start", [1, True], "robots[1].start[1]: must be a finite number, got true"),
    ("robots[0].radius", math.nan, "robots[0].radius: must be a finite number, got NaN"),
    ("robots[0].radius", 10**400, "robots[0].radius: must be a finite number, got 1000"),
    ("robots[0].max_speed", "fast", 'robots[0].max_speed: must be a finite number, got "fast"'),
    ("dt", -1, "dt: must be > 0, got -1"),
    ("map.origin", [0, math.inf], "map.origin[1]: must be a finite number, got Infinity"),
    ("map.rects", [[1, 2, 3]], "map.rects[0]: must be [x0, y0, x1, y1] (four finite numbers), got [1, 2, 3]"),
    ("robots[0].id", "", "robots[0].id: must be a non-empty string"),
    ("robots", [], "robots: must be a non-empty list, got []"),
    ("robots[0].kinematics", "tank", "robots[0].kinematics: 'tank' is not one of holonomic, diff-drive"),
    ("robots[0].planner", "rrt", "robots[0].planner: unknown planner 'rrt' (known: astar, anyangle"),
    ("robots[1].id", "r1", "robots[1].id: duplicate id 'r1'"),
    ("map", [1], "map: must be an object, got [1]"),
    ("obstacles", [{"id": "o", "radius": 0.1, "start": [2, 2], "velocity": [1, 0], "loop": 1}],
     "obstacles[0].loop: must be true or false, got 1"),
    ("obstacles", [{"id": "o", "radius": 0.1, "start": [2, 2], "waypoints": [[3, 3]]}],
     "obstacles[0].speed: missing required key (needed by waypoints)"),
])
def test_errors_name_the_key_path(path, value, message):
    with pytest.raises(InvalidRequest) as info:
        load_scenario(_with(path, value))
    assert info.value.detail.startswith(message), info.value.detail


def test_a_scenario_file_that_is_not_an_object_or_not_json(tmp_path):
    f = tmp_path / "list.json"
    f.write_text("[1, 2]")
    with pytest.raises(InvalidRequest, match=r"^scenario: must be an object, got \[1, 2\]"):
        load_scenario(f)
    f.write_text('{"name": NaN}')
    with pytest.raises(InvalidRequest, match="list.json: not valid JSON: NaN is not a JSON number"):
        load_scenario(f)


def test_task_files_share_the_schema_and_its_defaults():
    tasks = decode(b'{"robots": [{"start": [1, 1], "goal": [2, 2], "kinematics": "diff-drive"}]}', TaskFile)
    (r,) = tasks.robots
    assert (r.id, r.yaw, r.kinematics, r.max_speed, r.radius, r.goal) == (None, 0.0, "diff-drive", 0.5, 0.2,
                                                                           (2.0, 2.0))
    with pytest.raises(InvalidRequest, match=r"^robots\[0\]\.yaw: must be a finite number, got true"):
        decode({"robots": [{"start": [1, 1], "goal": [2, 2], "yaw": True}]}, TaskFile)
