"""`lodestar scenario run` and `table3` argument handling, exit codes and output (issue 4)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from service.cli import main
from service.commands.scenario import table3_rows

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
    # section 7's keys stay; issue 9 adds collisions by kind, the path ratio and the layer's steps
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
        "collisions",
        "left_map",
        "planned_length",
        "path_ratio",
        "safety_steps",
    }
    assert r["collisions"] == {"wall": 0, "robot": 0, "obstacle": 0} and r["left_map"] is False
    assert r["planned_length"] == pytest.approx(12.0) and r["path_ratio"] >= 1.0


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


# -- the README's Table 3, pinned (issue 14) ------------------------------------------------------------

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
#: (file, mode) -> reached, collided, time_to_goal [s], min_separation [m], avoidance_distance [m],
#: response_time [s]: the paper's rows (safety layer off) from a run of the code on 2026-12-16.
TABLE3_PINNED = {
    ("table3-0.1-0.2", "apf"): (True, False, 391.5, 0.4699, 2.3210, 42.5),
    ("table3-0.1-0.4", "apf"): (True, False, 372.4, 0.0364, 2.2963, 25.5),
    ("table3-0.1-0.8", "apf"): (True, True, 365.0, -0.1040, 2.2508, 14.2),
    ("table3-0.125-1.25", "apf"): (True, True, 291.0, -0.1284, 2.2386, 9.3),
    ("table3-0.1-0.2", "guided"): (True, False, 391.5, 0.4699, 2.3210, 42.5),
    ("table3-0.1-0.4", "guided"): (True, False, 372.4, 0.0364, 2.2963, 25.5),
    ("table3-0.1-0.8", "guided"): (True, True, 365.0, -0.1040, 2.2508, 14.2),
    ("table3-0.125-1.25", "guided"): (True, True, 291.0, -0.1284, 2.2386, 9.3),
    ("table3-0.1-0.2", "elliptic"): (True, False, 374.9, 1.1422, 3.9976, 36.7),
    ("table3-0.1-0.4", "elliptic"): (True, False, 368.8, 0.6301, 4.7074, 20.6),
    ("table3-0.1-0.8", "elliptic"): (True, False, 364.3, 0.2815, 5.6473, 10.4),
    ("table3-0.125-1.25", "elliptic"): (True, False, 290.7, 0.2107, 6.2077, 6.4),
    ("table3-0.1-0.2", "predictive"): (True, False, 374.8, 1.1507, 3.9976, 36.7),
    ("table3-0.1-0.4", "predictive"): (True, False, 368.7, 0.7211, 6.4531, 17.1),
    ("table3-0.1-0.8", "predictive"): (True, False, 364.4, 0.4412, 11.2218, 4.2),
    ("table3-0.125-1.25", "predictive"): (True, False, 290.8, 0.4112, 15.0013, 0.0),
}
#: Tolerances: a few 0.1 s control steps for times, a centimetre for the closest approach, two for the
#: avoidance distance (the runs are deterministic: only a change of the control law moves them further).
TOL = {"time_to_goal": 0.3, "min_separation": 0.01, "avoidance_distance": 0.02, "response_time": 0.15}


def test_table3_paper_rows_are_pinned_with_the_layer_off():
    files = sorted({f"{f}.json" for f, _ in TABLE3_PINNED})
    rows = table3_rows(SCENARIOS, layer=False, files=files)
    got = {(r["scenario"], r["mode"]): r for r in rows}
    assert set(got) == set(TABLE3_PINNED) and not any(r["safety"] for r in rows)
    moved = []
    for key, (reached, collided, *values) in TABLE3_PINNED.items():
        r = got[key]
        if (r["reached"], r["collided"]) != (reached, collided):
            moved.append(f"{key}: reached/collided {r['reached']}/{r['collided']}, "
                         f"pinned {reached}/{collided}")
        names = ("time_to_goal", "min_separation", "avoidance_distance", "response_time")
        for name, want in zip(names, values, strict=True):
            if r[name] is None or abs(r[name] - want) > TOL[name]:
                moved.append(f"{key}: {name} {r[name]} pinned {want} +- {TOL[name]}")
    assert not moved, "the README's Table 3 moved:\n" + "\n".join(moved)


def test_table3_runs_each_mode_with_the_layer_off_and_beside_it_on():
    rows = table3_rows(SCENARIOS, files=["table3-0.1-0.8.json"], modes=("guided",))
    off, on = sorted(rows, key=lambda r: r["safety"])
    assert (off["safety"], on["safety"]) == (False, True)
    assert off["collided"] and off["safety_steps"] == 0  # the paper's traditional APF fails this pair
    assert on["safety_steps"] > 0 and on["min_separation"] > off["min_separation"]
    assert off["paper_avoidance"] == 1.8 and on["paper_avoidance"] is None  # paper figures: layer off only
