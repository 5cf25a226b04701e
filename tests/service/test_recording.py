"""MCAP recordings of `scenario run --record`, `lodestar replay`, --json purity (issue 11)."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from clients.recording import CHANNELS, SCHEMAS, Recorder, read_recording, record_result, summarize
from clients.recording.channels import grid_message, topic_for_key
from planning.scenario import load_scenario
from planning.simulate import run_scenario
from service.cli import main

LODESTAR = str(Path(sys.executable).with_name("lodestar"))
FAST = {
    "name": "fast head-on",
    "map": {"width": 14, "height": 6, "resolution": 0.5, "rects": [[6, 0, 7, 1.5]]},
    "dt": 0.05, "duration": 60, "controller": {"mode": "elliptic", "rate_hz": 20},
    "robots": [{"id": "r1", "start": [1, 3], "goal": [13, 3], "max_speed": 0.8, "radius": 0.2}],
    "obstacles": [{"id": "o1", "radius": 0.2, "velocity": [-1.0, 0], "trigger": {"robot": "r1", "x_ge": 2},
                   "spawn": {"relative_to": "r1", "offset": [8, 0.1]}}],
}
#: Two robots that start overlapping (0.4 m apart, radii 0.3 m): a robot contact from the first sample.
CLASH = {
    "name": "clash", "map": {"width": 10, "height": 4, "resolution": 0.5, "rects": []},
    "dt": 0.05, "duration": 20, "controller": {"mode": "apf", "rate_hz": 20, "params": {"safety": False}},
    "robots": [{"id": "a", "start": [4.8, 2], "goal": [9, 2], "max_speed": 1.0, "radius": 0.3},
               {"id": "b", "start": [5.2, 2], "goal": [1, 2], "max_speed": 1.0, "radius": 0.3}],
}


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    """The FAST scenario and its simulated result, run once for the module."""
    f = tmp_path_factory.mktemp("fast") / "fast.json"
    f.write_text(json.dumps(FAST))
    sc = load_scenario(f)
    return sc, run_scenario(sc)


@pytest.fixture
def fast(tmp_path: Path) -> Path:
    f = tmp_path / "fast.json"
    f.write_text(json.dumps(FAST))
    return f


def test_channel_table_is_the_one_mapping():
    topics = {c.topic for c in CHANNELS}
    assert "/lodestar/pose/{id}" in topics and "/lodestar/map" in topics
    assert all(c.schema in SCHEMAS for c in CHANNELS)
    assert topic_for_key("lodestar/pose/r1")[1] == "/lodestar/pose/r1"
    assert topic_for_key("lodestar/cmd/r7")[1] == "/lodestar/cmd/r7"
    assert topic_for_key("lodestar/alive/robot/r1") is None and topic_for_key("other/pose/r1") is None


def test_grid_cells_are_laid_out_from_the_origin_row_by_row():
    occ = np.zeros((2, 3), bool)
    occ[0, 2] = True            # lowest row (smallest y), last column
    m = grid_message(occ, 0.5, (1.0, 2.0))
    assert base64.b64decode(m["data"]) == bytes([0, 0, 100, 0, 0, 0])
    assert (m["column_count"], m["row_stride"], m["cell_stride"]) == (3, 3, 1)
    assert m["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 0.0} and m["frame_id"] == "map"


def test_scenario_run_record_writes_foxglove_schemas_in_simulated_time(fast, fast_run, tmp_path, capsys):
    out = tmp_path / "run.mcap"
    assert main(["scenario", "run", str(fast), "--record", str(out), "--json"]) == 0
    json.loads(capsys.readouterr().out)          # stdout is only the JSON
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        chans = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                           c.message_encoding) for c in summary.channels.values()}
        first = {}
        for _, ch, msg in reader.iter_messages(log_time_order=True):
            first.setdefault(ch.topic, (msg.log_time, json.loads(msg.data)))
    assert chans["/lodestar/map"] == ("foxglove.Grid", "jsonschema", "json")
    assert chans["/lodestar/pose/r1"][0] == "foxglove.PoseInFrame"
    assert chans["/lodestar/robots"][0] == "foxglove.SceneUpdate"
    assert chans["/lodestar/path/r1"][0] == "foxglove.PosesInFrame"
    assert chans["/lodestar/tracks/scenario"][0] == "foxglove.SceneUpdate"
    assert chans["/lodestar/cmd/r1"][0] == "lodestar.Command"
    assert chans["/lodestar/status/r1"][0] == "lodestar.Status"
    t, pose = first["/lodestar/pose/r1"]
    assert t == 0 and pose["pose"]["position"]["x"] == pytest.approx(1.0)   # simulated time from 0, start
    sc, res = fast_run
    assert summary.statistics.message_end_time == pytest.approx(res.log.t[-1] * 1e9, abs=1e6)
    grid = first["/lodestar/map"][1]
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.uint8).reshape(sc.grid.height, sc.grid.width)
    assert ((cells == 100) == sc.grid.occupied).all()


def test_replay_summary_agrees_with_the_simulation(fast_run, tmp_path, capsys):
    sc, res = fast_run
    out = tmp_path / "run.mcap"
    with Recorder(out) as rec:
        record_result(rec, sc, res)
    s = summarize(read_recording(out))
    assert s["robots"] == ["r1"]
    assert s["duration_s"] == pytest.approx(res.log.t[-1], abs=1e-6)
    assert s["messages"]["/lodestar/pose/r1"] == len(res.log.t)
    assert s["collisions"]["robots_collided"] == [] and s["result"] == res.to_json()
    # the scenes are sampled at 10 Hz, the simulation at 20 Hz: the least separation agrees to a few cm
    assert s["collisions"]["min_separation"] == pytest.approx(res.robots[0].min_separation, abs=0.05)
    png = tmp_path / "replay.png"
    assert main(["replay", str(out), "--png", str(png)]) == 0
    text = capsys.readouterr().out
    assert "1 robots (r1)" in text and "/lodestar/pose/r1" in text and "robots that collided: none" in text
    assert Image.open(png).size[0] > 400


def test_replay_counts_collisions_and_exits_1(tmp_path, capsys):
    f = tmp_path / "clash.json"
    f.write_text(json.dumps(CLASH))
    sc = load_scenario(f)
    res = run_scenario(sc)
    assert any(m.robot_collisions for m in res.robots)      # the premise: they do collide
    out = tmp_path / "clash.mcap"
    with Recorder(out) as rec:
        record_result(rec, sc, res)
    assert main(["replay", str(out), "--json"]) == 1
    s = json.loads(capsys.readouterr().out)
    assert s["collisions"]["robots_collided"] == ["a", "b"]
    assert s["collisions"]["per_robot"]["a"]["robot"] >= 1 and s["collisions"]["total"]["wall"] == 0


def test_replay_bad_files_are_one_line_and_exit_2(fast_run, tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    trunc = tmp_path / "trunc.mcap"
    with Recorder(trunc) as rec:
        record_result(rec, *fast_run)
    trunc.write_bytes(trunc.read_bytes()[:300])
    for f in (bad, trunc, tmp_path / "missing.mcap"):
        assert main(["replay", str(f)]) == 2
        cap = capsys.readouterr()
        assert len(cap.err.strip().splitlines()) == 1 and "lodestar replay" in cap.err and cap.out == ""


def test_record_to_a_missing_directory_is_exit_2(fast, tmp_path, capsys):
    assert main(["scenario", "run", str(fast), "--record", str(tmp_path / "no" / "x.mcap")]) == 2
    assert "--record" in capsys.readouterr().err


def _write(tmp_path: Path, doc: dict) -> Path:
    f = tmp_path / f"{doc['name'].replace(' ', '-')}.json"
    f.write_text(json.dumps(doc))
    return f


def test_json_stdout_stays_pure_and_no_bar_without_a_terminal(fast, tmp_path):
    """With --json nothing but the JSON reaches stdout, even with --png and --record; without a terminal
    (pipes here) no progress bar is drawn: stderr holds only the 'wrote' lines."""
    env = {k: v for k, v in os.environ.items() if k != "LODESTAR_PROGRESS"}
    p = subprocess.run([LODESTAR, "scenario", "run", str(fast), str(fast), "--json", "--png",
                        str(tmp_path / "p.png"), "--record", str(tmp_path / "r.mcap")],
                       capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    objs = json.loads(p.stdout)
    assert [o["name"] for o in objs] == ["fast head-on"] * 2
    assert all(line.startswith("wrote ") for line in p.stderr.splitlines()), p.stderr
    assert (tmp_path / "p-1.png").is_file() and (tmp_path / "r-1.mcap").is_file()


def test_progress_bar_goes_to_stderr_when_forced_but_never_with_json(fast, capsys, monkeypatch):
    monkeypatch.setenv("LODESTAR_PROGRESS", "1")
    assert main(["scenario", "run", str(fast), str(fast)]) == 0
    cap = capsys.readouterr()
    assert "scenario runs" in cap.err and "scenario runs" not in cap.out
    assert main(["scenario", "run", str(fast), str(fast), "--json"]) == 0
    cap = capsys.readouterr()
    assert "scenario runs" not in cap.err and len(json.loads(cap.out)) == 2
