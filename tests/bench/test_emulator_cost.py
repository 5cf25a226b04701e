"""`python -m bench.emulator_cost`: the fleet emulator's Python per round, in process (issue 12)."""

from __future__ import annotations

import json

import pytest

from bench.emulator_cost import main, run_rounds


def test_a_round_applies_every_command_and_sends_every_pose():
    got = run_rounds(12, rounds=3, repeats=2)
    assert got["heard"] == 12 and got["poses"] == 12 * 3 * 2
    assert got["round_ms"] > 0 and got["apply_ms"] > 0 and got["encode_ms"] > 0
    assert got["round_min_ms"] <= got["round_ms"]
    assert got["cpu_per_s_at_20hz"] == pytest.approx(20.0 * got["round_ms"] / 1e3)


def test_the_cli_writes_json_and_refuses_bad_counts(tmp_path):
    out = tmp_path / "emu.json"
    assert main(["--robots", "5", "--rounds", "2", "--repeats", "1", "--json", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    assert row["robots"] == 5 and row["rounds"] == 2
    with pytest.raises(SystemExit) as exc:
        main(["--robots", "0"])
    assert exc.value.code == 2
