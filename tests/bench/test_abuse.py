"""`lodestar bench abuse` at a tiny size: it runs end to end and reports every figure (no timing asserts)."""

from __future__ import annotations

import json

import pytest

from bench import abuse

pytestmark = pytest.mark.timeout(120)


def test_abuse_bench_runs_and_reports(tmp_path):
    out = tmp_path / "abuse.json"
    assert abuse.main(["--goals", "300", "--fakes", "60", "--fake-seconds", "0.5", "--garbage-seconds", "0.5",
                       "--speed", "1.0", "--route-scale", "0.15", "--pause", "0.5",
                       "--no-pose-timeout", "0.5", "--forget-after", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert [p["phase"] for p in res["phases"]] == ["goals", "fakes", "garbage", "whole run"]
    assert res["phases"][0]["sent"] == 300
    assert res["real_robots"] == 4 and 0 <= res["arrived"] <= 4
    for key in ("max_cmd_gap_s", "rss_before_mib", "rss_peak_mib", "rss_after_mib", "tick_errors",
                "goals_met"):
        assert key in res, key
    assert res["tick_errors"] == 0
    assert res["settled"]  # every flooded robot was forgotten
    assert sum(n for k, n in res["dropped"].items() if k.startswith("goal/")) > 0  # garbage was counted
    assert res["forgotten"].get("no_pose", 0) + res["forgotten"].get("evicted", 0) >= 300
