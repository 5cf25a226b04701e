"""`lodestar demo`, small: the service, its router and controller, a fleet and an obstacle, as processes."""

from __future__ import annotations

import json
import subprocess

import pytest

from clients.procs import lodestar_command

pytestmark = pytest.mark.timeout(150)


def test_small_demo_arrives_and_draws_its_picture(tmp_path):
    png = tmp_path / "demo.png"
    out = subprocess.run(
        lodestar_command("demo", "--robots", "2", "--obstacles", "1", "--duration", "40", "--png", str(png),
                         "--json"),
        capture_output=True, text=True, timeout=140, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    lines = out.stdout.splitlines()
    assert any(line.startswith("[") and "reached" in line for line in lines), "no progress line"
    header = next(line for line in lines if line.startswith("robot "))
    for column in ("reached", "time s", "path m", "min sep m", "collided", "lat p50 ms"):
        assert column in header
    doc = json.loads(lines[-2] if lines[-1].startswith("lodestar demo: picture") else lines[-1])
    assert [r["id"] for r in doc["robots"]] == ["robot1", "robot2"]
    assert all(r["reached"] and not r["collided"] for r in doc["robots"])
    assert doc["summary"]["ok"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob("*.sqlite3")), "the demo's store belongs in its own data directory"


def test_demo_rejects_bad_arguments_in_one_line():
    out = subprocess.run(lodestar_command("demo", "--robots", "0"), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == ["lodestar demo: INVALID_REQUEST: --robots must be >= 1, got 0"]
