"""`lodestar scenario run` and `table3` argument handling, exit codes and output (issue 4)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from service.cli import main

LODESTAR = str(Path(sys.executable).with_name("lodestar"))
FAST = {
    "name": "fast head-on",
    "map": {"width": 14, "height": 6, "resolution": 0.5, "rects": []},
    "dt": 0.05,
    "duration": 60,
    "controller": {"mode": "elliptic", "rate_hz": 20},
    "robots": [{"id": "r1", "start": [1, 3], "goal": [13, 3], "max_speed": 0.8, "radius": 0.2}],
    "obstacles": [
        {
            "id": "o1",
            "radius": 0.2,
            "velocity": [-1.0, 0],
            "trigger": {"robot": "r1", "x_ge": 2},
            "spawn": {"relative_to": "r1", "offset": [8, 0.1]},
        }
    ],
}


@pytest.fixture
def fast(tmp_path):
    f = tmp_path / "fast.json"
    f.write_text(json.dumps(FAST))
    return f


def test_run_prints_design_7_json_and_exits_0(fast, capsys):
    assert main(["scenario", "run", str(fast), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["name"] == "fast head-on" and out["mode"] == "elliptic"
    (r,) = out["robots"]
    assert r["reached"] and not r["collided"] and r["response_time"] is not None
    assert set(r) == {
        "id",
        "reached",
        "collided",
        "time_to_goal",
        "path_length",
        "min_separation",
        "min_clearance",
        "response_time",
        "avoidance_distance",
    }


def test_run_is_deterministic_and_mode_overrides_the_file(fast, capsys):
    main(["scenario", "run", str(fast), "--json", "--mode", "apf"])
    a = capsys.readouterr().out
    main(["scenario", "run", str(fast), "--json", "--mode", "apf"])
    assert capsys.readouterr().out == a
    assert json.loads(a)["mode"] == "apf"


def test_run_exits_1_when_a_robot_collides(tmp_path, capsys):
    trap = json.loads(json.dumps(FAST))
    trap["obstacles"][0]["spawn"]["offset"] = [3, 0.0]
    trap["obstacles"][0]["velocity"] = [-3.0, 0]
    f = tmp_path / "trap.json"
    f.write_text(json.dumps(trap))
    assert main(["scenario", "run", str(f), "--mode", "guided"]) == 1
    assert "FAILED" in capsys.readouterr().out


def test_run_several_files_and_png(fast, tmp_path, capsys):
    out = tmp_path / "pic.png"
    assert main(["scenario", "run", str(fast), str(fast), "--json", "--png", str(out)]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 2
    for k in (0, 1):
        img = Image.open(tmp_path / f"pic-{k}.png")
        assert img.format == "PNG" and min(img.size) > 50


def test_invalid_file_is_one_line_and_exit_2(tmp_path):
    bad = json.loads(json.dumps(FAST))
    bad["obstacles"][0]["trigger"]["x_gee"] = 8
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(bad))
    p = subprocess.run([LODESTAR, "scenario", "run", str(f)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "lodestar scenario: INVALID_REQUEST: obstacles[0].trigger.x_gee: unknown key"
    ]


def test_missing_file_and_bad_mode_exit_2(tmp_path, capsys):
    assert main(["scenario", "run", str(tmp_path / "nope.json")]) == 2
    assert "cannot read scenario" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["scenario", "run", "x.json", "--mode", "teleport"])
    assert exc.value.code == 2


def test_table3_needs_its_scenarios(tmp_path, capsys):
    assert main(["scenario", "table3", "--dir", str(tmp_path)]) == 2
    assert "cannot read scenario" in capsys.readouterr().err
