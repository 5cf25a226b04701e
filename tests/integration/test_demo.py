"""`lodestar demo`, small: the service, its router and controller, a lifelong fleet, an obstacle."""

from __future__ import annotations

import json
import subprocess

import pytest

from clients.procs import lodestar_command

pytestmark = pytest.mark.timeout(150)


def test_small_lifelong_demo_finishes_its_tasks_and_draws_its_picture(tmp_path):
    png = tmp_path / "demo.png"
    out = subprocess.run(
        lodestar_command("demo", "--robots", "3", "--obstacles", "1", "--duration", "20", "--finish", "40",
                         "--png", str(png), "--json", "--record", str(tmp_path / "demo.mcap")),
        capture_output=True, text=True, timeout=140, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    # with --json stdout holds only the JSON (issue 11); the table and summary lines go to stderr, and
    # the 5 s progress lines stay quiet
    doc = json.loads(out.stdout)
    lines = out.stderr.splitlines()
    assert not any(line.startswith("[") and "tasks done" in line for line in lines + out.stdout.splitlines())
    header = next(line for line in lines if line.startswith("robot "))
    for column in ("tasks", "reached", "task s", "path m", "min sep m", "clear m", "collided", "lat p50 ms"):
        assert column in header
    assert any(line.startswith("lodestar demo: picture") for line in lines)
    s = doc["summary"]
    assert [r["id"] for r in doc["robots"]] == ["robot1", "robot2", "robot3"]
    assert all(r["reached"] and not r["collided"] and r["tasks_done"] >= 1 for r in doc["robots"])
    assert s["ok"] is True and s["tasks"] == "lifelong"
    assert s["collisions"] == {"wall": 0, "robot": 0, "obstacle": 0}
    assert s["tasks_done"] == sum(r["tasks_done"] for r in doc["robots"])
    assert s["tasks_per_minute"] == pytest.approx(60.0 * s["tasks_done"] / s["duration_s"], abs=0.01)
    # lifelong: the run goes on past --duration only to finish the tasks robots have
    assert 20.0 <= s["duration_s"] <= 20.0 + 40.0
    assert s["tasks_done"] > len(doc["robots"])           # some robot got a second task
    summary = next(line for line in lines if line.startswith("lodestar demo: OK"))
    assert "per minute" in summary and "collisions: wall 0, robot 0, obstacle 0" in summary
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob("*.sqlite3")), "the demo's store belongs in its own data directory"
    # --record: the live run as MCAP, judged again by lodestar replay's rule (issue 11)
    from clients.recording import read_recording, summarize

    rec = summarize(read_recording(tmp_path / "demo.mcap"))
    assert rec["robots"] == ["robot1", "robot2", "robot3"] and rec["collisions"]["robots_collided"] == []
    assert rec["messages"]["/lodestar/map"] == 1 and rec["messages"]["/lodestar/tracks/demo"] > 10
    least = min(r["min_separation"] for r in doc["robots"] if r["min_separation"] is not None)
    # the fleet judges at 50 Hz; the replay samples the scene at 10 Hz and holds each obstacle's last
    # 20 Hz track: off by at most the closing speed (0.8 + 0.5 m/s) times those two periods
    assert rec["collisions"]["min_separation"] == pytest.approx(least, abs=(0.8 + 0.5) * (0.1 + 0.05))


@pytest.mark.parametrize(("argv", "message"), [
    (["--robots", "0"], "lodestar demo: INVALID_REQUEST: --robots must be >= 1, got 0"),
    (["--robots", "500"], "lodestar demo: INVALID_REQUEST: --robots 500: the map warehouse.yaml holds at "
                          "most"),
])
def test_demo_rejects_bad_arguments_in_one_line(argv, message):
    out = subprocess.run(lodestar_command("demo", *argv), capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), out.stderr
