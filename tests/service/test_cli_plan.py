"""``lodestar plan`` as a user runs it: a subprocess of the installed console script."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _oracle import (
    assert_legal,
    crosses_a_blocked_cell,
    inflated,
    is_subsequence,
    polyline_length,
    shortest_length,
    turns,
)
from PIL import Image

from planning import load_map, path_length, plan, prune
from service import data

LODESTAR = str(Path(sys.executable).with_name("lodestar"))
DEN = str(Path(__file__).resolve().parents[1] / "data" / "movingai" / "den312d.map")


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([LODESTAR, "plan", *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def den_query():
    """A den312d start/goal pair and the library's own answer for it."""
    g = load_map(DEN)
    start, goal = (61, 8), (52, 72)  # den312d.map.scen bucket 28, optimal 115.97
    res = plan(g, start, goal)
    assert res.length == pytest.approx(115.97056274, abs=1e-6)
    return start, goal, res, prune(g, res.path)


def test_text_report(den_query):
    start, goal, res, pruned = den_query
    r = run(DEN, "--start", f"{start[0]},{start[1]}", "--goal", f"{goal[0]},{goal[1]}")
    assert r.returncode == 0, r.stderr
    lines = dict(line.split(None, 1) for line in r.stdout.splitlines())
    assert lines["status"] == "OK"
    assert f"length {res.length:.3f} cells" in lines["raw"]
    assert f"length {path_length(pruned):.3f} cells" in lines["pruned"]
    assert f"{len(pruned)} waypoints" in lines["pruned"]


def test_json_on_the_bundled_map_in_world_frame():
    r = run("warehouse", "--start", "1.0,1.0", "--goal", "38.5,23.5", "--frame", "world", "--radius", "0.3",
            "--json", "--prune-method", "shortest")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    g = load_map(data.path("warehouse"))
    blocked = inflated(g.blocked(), 0.3, g.resolution)  # independent references only (tests/service/_oracle)
    assert out["status"] == "OK" and out["frame"] == "world"
    path = out["path"]
    assert path[0] == [10, 10] and path[-1] == [385, 235]
    assert_legal(blocked, path)
    ref = shortest_length(blocked, (10, 10), (385, 235)) * g.resolution
    assert out["length"] == pytest.approx(ref, abs=1e-9)
    assert polyline_length(path) * g.resolution == pytest.approx(ref, abs=1e-9)
    assert out["turns"] == turns(path)
    kept = out["pruned_path"]
    assert is_subsequence(kept, path) and kept[0] == path[0] and kept[-1] == path[-1]
    assert not any(crosses_a_blocked_cell(blocked, a, b) for a, b in zip(kept, kept[1:], strict=False))
    assert out["pruned_length"] == pytest.approx(polyline_length(kept) * g.resolution, abs=1e-9)
    assert out["pruned_length"] < out["length"] and out["pruned_turns"] == turns(kept) <= out["turns"]
    # cell (i, j)'s centre in metres: origin + (i + 0.5) * resolution
    assert out["pruned_path_world"][0] == pytest.approx([1.05, 1.05])


def test_png_draws_map_and_both_paths(tmp_path, den_query):
    start, goal, res, pruned = den_query
    out = tmp_path / "plan.png"
    r = run(DEN, "--start", f"{start[0]},{start[1]}", "--goal", f"{goal[0]},{goal[1]}", "--png", str(out))
    assert r.returncode == 0, r.stderr
    img = Image.open(io.BytesIO(out.read_bytes())).convert("RGB")
    g = load_map(DEN)
    scale = img.width // g.width
    assert img.size == (g.width * scale, g.height * scale)
    px = np.asarray(img)
    raw_blue = (np.abs(px.astype(int) - (31, 119, 180)).sum(axis=2) < 30).sum()
    pruned_red = (np.abs(px.astype(int) - (214, 39, 40)).sum(axis=2) < 30).sum()
    assert raw_blue > 0 and pruned_red > 0
    # an occupied cell is dark, north up: cell (i, j) is at image row (height - 1 - j)
    j, i = np.argwhere(g.occupied)[0]
    assert px[(g.height - 1 - j) * scale + scale // 2, i * scale + scale // 2].max() < 80


def one_error_line(r: subprocess.CompletedProcess, code: int, text: str) -> None:
    assert r.returncode == code
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert text in lines[0]
    assert "Traceback" not in r.stderr


def test_missing_map_file(tmp_path):
    one_error_line(run(str(tmp_path / "nope.map"), "--start", "0,0", "--goal", "1,1"), 2,
                   "INVALID_MAP: ")


def test_bad_start():
    one_error_line(run(DEN, "--start", "1,x", "--goal", "1,1"), 2,
                   "INVALID_REQUEST: --start must be two integers I,J (frame cell), got '1,x'")


def test_start_outside_the_map_is_a_planner_status():
    one_error_line(run(DEN, "--start", "61,8", "--goal", "500,3"), 1, "GOAL_OUTSIDE_MAP: ")
    r = run(DEN, "--start", "61,8", "--goal", "500,3", "--json")
    assert r.returncode == 1 and json.loads(r.stdout)["status"] == "GOAL_OUTSIDE_MAP"


def test_bad_map_file(tmp_path):
    p = tmp_path / "bad.map"
    p.write_text("type octile\nheight 2\nwidth 2\nmap\n..\n.\n")
    one_error_line(run(str(p), "--start", "0,0", "--goal", "1,1"), 2, "row 1 has 1 cells, expected 2")
